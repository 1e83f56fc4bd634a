"""The VMC bridge and our OSC encoder, decoded by an independent decoder (python-osc)."""

from __future__ import annotations

import socket

import cv2
import numpy as np
import pytest

pytest.importorskip("pythonosc", reason="python-osc (the independent OSC decoder) is in the test extra")
from pythonosc.osc_bundle import OscBundle  # noqa: E402
from pythonosc.osc_message import OscMessage  # noqa: E402

from facemocap.client import osc  # noqa: E402
from facemocap.client.vmc import (  # noqa: E402
    ARKIT_52, VRM_PRESETS, VmcEncoder, VmcOptions, VmcSender, run_vmc_bridge, unity_head, vrm_presets,
)
from facemocap.protocol.frame import Frame, Pose  # noqa: E402
from facemocap.server.pose import quaternion_from_rvec, rotation_from_euler  # noqa: E402


# --- the OSC encoder -----------------------------------------------------------------------------

@pytest.mark.parametrize("text", ["", "a", "abc", "abcd", "abcde", "Blink_L", "mouthSmileLeft"])
def test_osc_message_decodes_with_python_osc(text):
    m = OscMessage(osc.message("/VMC/Ext/Blend/Val", text, 0.25, -7, 3.5e-3))
    assert m.address == "/VMC/Ext/Blend/Val"
    assert m.params[0] == text and m.params[2] == -7
    assert m.params[1] == pytest.approx(0.25) and m.params[3] == pytest.approx(3.5e-3)


def test_osc_message_without_arguments():
    raw = osc.message("/VMC/Ext/Blend/Apply")
    assert len(raw) % 4 == 0
    m = OscMessage(raw)
    assert m.address == "/VMC/Ext/Blend/Apply" and m.params == []


def test_osc_bundle_decodes_with_python_osc():
    raw = osc.bundle([osc.message("/a", 1), osc.message("/bb", "x", 2.0), osc.message("/ccc")])
    assert OscBundle.dgram_is_bundle(raw)
    b = OscBundle(raw)
    assert [m.address for m in b] == ["/a", "/bb", "/ccc"]
    assert b.content(1).params == ["x", 2.0]


@pytest.mark.parametrize("bad, error", [(("/a", True), TypeError), (("/a", 2 ** 31), ValueError),
                                        (("/a", "é"), ValueError), (("/a", "a\0b"), ValueError),
                                        (("/a", 1e39), ValueError), (("/a", [1]), TypeError),
                                        (("a", 1), ValueError)])
def test_osc_refuses_what_it_cannot_encode(bad, error):
    with pytest.raises(error):
        osc.message(*bad)


# --- frames --------------------------------------------------------------------------------------

FEATURES = {"eyeBlinkLeft": 0.9, "eyeBlinkRight": 0.1, "jawOpen": 0.6, "mouthSmileLeft": 0.5,
            "mouthSmileRight": 0.3, "mouthPucker": 0.0, "mouthFunnel": 0.2, "browInnerUp": 1.4,
            "leftEyeWid": 0.21, "earLeft": 0.3, "mouthWid": 0.1}


def frame_at(yaw=0.0, pitch=0.0, roll=0.0, t=(30.0, -20.0, 600.0), features=FEATURES, face=True) -> Frame:
    rvec, _ = cv2.Rodrigues(rotation_from_euler(yaw, pitch, roll))
    rvec = rvec.reshape(3)
    pose = Pose(rvec=rvec, quaternion=quaternion_from_rvec(rvec), euler_deg=(yaw, pitch, roll),
                translation=np.asarray(t, np.float64), reprojection_error=0.5)
    return Frame(frame_id=1, t_capture_ns=0, face=face, image_size=(640, 480), pose=pose if face else None,
                 features=dict(features) if face else {})


def decode(datagram: bytes) -> list[OscMessage]:
    assert OscBundle.dgram_is_bundle(datagram)
    return list(OscBundle(datagram))


def test_one_bundle_per_frame_in_vmc_order():
    msgs = decode(VmcEncoder().encode(frame_at()))
    addresses = [m.address for m in msgs]
    n_blend = addresses.count("/VMC/Ext/Blend/Val")
    assert addresses == ["/VMC/Ext/Blend/Val"] * n_blend + [
        "/VMC/Ext/Blend/Apply", "/VMC/Ext/Bone/Pos", "/VMC/Ext/OK", "/VMC/Ext/T"]
    blends = {m.params[0]: m.params[1] for m in msgs if m.address == "/VMC/Ext/Blend/Val"}
    for m in msgs[:n_blend]:
        assert len(m.params) == 2 and isinstance(m.params[0], str) and isinstance(m.params[1], float)
    assert set(blends) == {n for n in FEATURES if n in ARKIT_52} | set(VRM_PRESETS)
    assert "leftEyeWid" not in blends and "earLeft" not in blends      # not ARKit names
    assert all(0.0 <= v <= 1.0 for v in blends.values())
    assert blends["browInnerUp"] == 1.0                                  # clamped
    assert blends["eyeBlinkLeft"] == pytest.approx(0.9) and blends["Blink_L"] == pytest.approx(0.9)
    assert blends["Blink_R"] == pytest.approx(0.1)
    head = msgs[n_blend + 1]
    assert head.params[0] == "Head" and len(head.params) == 8
    assert all(isinstance(v, float) for v in head.params[1:])
    assert np.linalg.norm(head.params[4:8]) == pytest.approx(1.0, abs=1e-6)
    assert msgs[-2].params == [1]
    assert isinstance(msgs[-1].params[0], float) and msgs[-1].params[0] >= 0


def test_no_face_sends_nothing():
    assert VmcEncoder().encode(frame_at(face=False)) is None


def test_face_without_pose_sends_blendshapes_but_no_head():
    f = frame_at()
    f.pose = None
    addresses = [m.address for m in decode(VmcEncoder().encode(f))]
    assert "/VMC/Ext/Bone/Pos" not in addresses and "/VMC/Ext/Blend/Apply" in addresses


def test_non_finite_features_are_not_sent():
    f = frame_at(features={"jawOpen": float("nan"), "eyeBlinkLeft": 0.5})
    blends = {m.params[0]: m.params[1] for m in decode(VmcEncoder().encode(f)) if m.address.endswith("Val")}
    assert "jawOpen" not in blends and blends["A"] == 0.0
    assert all(np.isfinite(v) for v in blends.values())


def test_options_select_what_is_sent():
    only_vrm = VmcEncoder(VmcOptions(arkit=False)).blendshapes(frame_at())
    assert set(only_vrm) == set(VRM_PRESETS)
    only_arkit = VmcEncoder(VmcOptions(vrm=False)).blendshapes(frame_at())
    assert not set(only_arkit) & set(VRM_PRESETS)
    with pytest.raises(ValueError):
        VmcOptions(head_position="world")


# --- axes: OpenCV camera -> Unity left-handed, anatomical --------------------------------------

def rotate(q_xyzw, v):
    x, y, z, w = q_xyzw
    u = np.array([x, y, z])
    v = np.asarray(v, float)
    return v + 2 * np.cross(u, np.cross(u, v) + w * v)   # same formula in Unity (it is just algebra)


def head_q(**ypr):
    f = frame_at(**ypr)
    return unity_head(f.pose.rvec, f.pose.translation)[1]


def test_frontal_face_is_the_identity_in_unity():
    assert np.abs(head_q()) == pytest.approx([0, 0, 0, 1], abs=1e-9)


def test_turning_to_the_users_left_turns_the_avatar_to_its_left():
    # pose.py: yaw > 0 = face turns towards the image's right = the user's own left.
    # Unity avatar: x = its right, so its forward (0, 0, 1) must swing to -x.
    fwd = rotate(head_q(yaw=30), [0, 0, 1])
    assert fwd[0] == pytest.approx(-np.sin(np.radians(30)), abs=1e-6)


def test_looking_up_raises_the_forward_vector():
    fwd = rotate(head_q(pitch=20), [0, 0, 1])
    assert fwd[1] == pytest.approx(np.sin(np.radians(20)), abs=1e-6)


def test_roll_tilts_towards_the_matching_shoulder():
    # roll > 0: the eye line turns clockwise in the (unmirrored) image, the top of the head moves to
    # the image's right = the user's left: the avatar's up vector leans to its left (-x).
    up = rotate(head_q(roll=15), [0, 1, 0])
    assert up[0] == pytest.approx(-np.sin(np.radians(15)), abs=1e-6)


def test_head_position_modes():
    f = frame_at(t=(30.0, -20.0, 600.0))
    pos = lambda opts: decode(VmcEncoder(opts).encode(f))[-3].params[1:4]  # noqa: E731
    assert pos(VmcOptions()) == [0.0, 0.0, 0.0]
    # camera: metres, Unity axes: x = user's right = image left, y up, z forward (towards the camera)
    assert pos(VmcOptions(head_position="camera")) == pytest.approx([-0.03, 0.02, -0.6], abs=1e-6)


# --- VRM presets -----------------------------------------------------------------------------------

def test_vrm_vowels_partition_the_mouth_opening():
    rng = np.random.default_rng(1)
    names = ("jawOpen", "mouthPucker", "mouthFunnel", "mouthSmileLeft", "mouthSmileRight",
             "mouthStretchLeft", "mouthStretchRight", "eyeBlinkLeft", "eyeBlinkRight")
    for _ in range(200):
        arkit = dict(zip(names, rng.uniform(-0.2, 1.2, len(names))))
        v = vrm_presets(arkit)
        assert all(0.0 <= x <= 1.0 for x in v.values())
        jaw = min(max(arkit["jawOpen"], 0), 1)
        assert v["A"] + v["E"] + v["O"] == pytest.approx(jaw)
        assert v["I"] + v["U"] <= 1 - jaw + 1e-9


def test_vrm_vowels_of_typical_shapes():
    assert vrm_presets({}) == {k: 0.0 for k in VRM_PRESETS}                   # neutral: nothing
    assert vrm_presets({"jawOpen": 1.0})["A"] == 1.0
    assert vrm_presets({"mouthPucker": 1.0})["U"] == 1.0
    assert vrm_presets({"jawOpen": 1.0, "mouthFunnel": 1.0})["O"] == 1.0
    assert vrm_presets({"mouthSmileLeft": 1.0, "mouthSmileRight": 1.0})["I"] == 1.0


# --- over UDP --------------------------------------------------------------------------------------

def test_bridge_sends_one_datagram_per_face_frame_over_udp():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5)
    frames = [frame_at(yaw=i) for i in range(5)] + [frame_at(face=False)] + [frame_at(yaw=9)]
    stats = run_vmc_bridge("unused", 0, VmcOptions(port=rx.getsockname()[1]), frames=frames)
    assert stats.sent == 6 and stats.send_errors == 0
    for _ in range(6):
        msgs = decode(rx.recv(65536))
        assert msgs[-2].address == "/VMC/Ext/OK"
    rx.settimeout(0.2)
    with pytest.raises(socket.timeout):
        rx.recv(65536)
    rx.close()


def test_sending_to_a_missing_receiver_never_raises():
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()                                   # nobody listens there now
    sender = VmcSender(VmcOptions(port=port))
    datagram = VmcEncoder().encode(frame_at())
    results = [sender.send(datagram) for _ in range(20)]
    assert results[0] and sender.stats.sent + sender.stats.send_errors == 20
    sender.close()


def test_daemon_to_vmc_bridge_end_to_end():
    import threading

    from facemocap.protocol.frame import FrameCodec
    from facemocap.server.transport import DUMMY_FEATURES, DUMMY_STAGES, DummyPublisher, FrameServer, ServerOptions

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5)
    server = FrameServer(ServerOptions(port=0), codec=FrameCodec(DUMMY_FEATURES, DUMMY_STAGES)).start()
    stop = threading.Event()
    bridge = threading.Thread(target=run_vmc_bridge, daemon=True,
                              args=("127.0.0.1", server.port, VmcOptions(port=rx.getsockname()[1]), stop))
    try:
        with DummyPublisher(server, fps=60):
            bridge.start()
            bundles = [decode(rx.recv(65536)) for _ in range(30)]
            stop.set()            # honoured at the next frame, so while frames still flow
            bridge.join(10)
    finally:
        stop.set()
        server.close()
        rx.close()
    assert not bridge.is_alive()
    for msgs in bundles:
        blends = {m.params[0]: m.params[1] for m in msgs if m.address == "/VMC/Ext/Blend/Val"}
        assert set(DUMMY_FEATURES) <= set(blends) and set(VRM_PRESETS) <= set(blends)
        assert all(0.0 <= v <= 1.0 for v in blends.values())
        head = next(m for m in msgs if m.address == "/VMC/Ext/Bone/Pos")
        assert np.linalg.norm(head.params[4:8]) == pytest.approx(1.0, abs=1e-6)
        assert [m.address for m in msgs][-2:] == ["/VMC/Ext/OK", "/VMC/Ext/T"]
