"""Per-frame cost of the engine bridges: Unity message (seed PnP + measures + text), VMC bundle, and one
Unity send on loopback. Benchmarks, not timed tests (``make bench``); each checks its output."""

from __future__ import annotations

import socket
import threading

import numpy as np

from facemocap.client.unity import UnityEncoder, UnityLink, UnityOptions
from facemocap.client.vmc import VmcEncoder
from facemocap.protocol.frame import Frame
from facemocap.server.features import FeatureExtractor
from facemocap.server.pose import PoseEstimator

IMAGE_SIZE = (640, 480)


def frame(points: np.ndarray, pose=None, features=None) -> Frame:
    return Frame(frame_id=0, t_capture_ns=0, face=True, image_size=IMAGE_SIZE, landmarks=points, pose=pose,
                 features=features or {})


def test_bench_unity_encode_seed_pose(benchmark, next_points):
    enc = UnityEncoder()
    msg = benchmark(lambda: enc.encode(frame(next_points())))
    assert msg is not None and msg.count(b":") == 10


def test_bench_vmc_encode_bundle(benchmark, landmark_sequence, next_points):
    fx, pe = FeatureExtractor(), PoseEstimator()
    frames = []
    for p in landmark_sequence:
        frames.append(frame(p, pe.estimate(p, IMAGE_SIZE), fx.update(p).values))
    it = iter(range(10 ** 9))
    enc = VmcEncoder()
    datagram = benchmark(lambda: enc.encode(frames[next(it) % len(frames)]))
    assert datagram.startswith(b"#bundle\0") and b"/VMC/Ext/Bone/Pos" in datagram


def test_bench_unity_send_loopback(benchmark):
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    stop = threading.Event()

    def drain():
        conn, _ = listener.accept()
        conn.settimeout(0.1)
        while not stop.is_set():
            try:
                if not conn.recv(65536):
                    break
            except socket.timeout:
                continue
        conn.close()

    t = threading.Thread(target=drain, daemon=True)
    t.start()
    link = UnityLink(UnityOptions(port=listener.getsockname()[1], max_rate_hz=1e9))
    msg = b"-40.194677:25.145774:2311.494930:0.0428:0.9979:0.0266:-0.0408:0.202562:0.218690:0.059727:0.274178"
    assert link.send(msg)
    benchmark(lambda: link.send(msg))
    assert link.stats.sent >= 2 and link.stats.disconnects == 0
    link.close()
    stop.set()
    t.join(2)
    listener.close()


def test_bench_daemon_to_unity_round(benchmark):
    """One frame from FrameServer.publish to the Unity side's read, through the client library
    (latest-wins) and the bridge: the latency the bridge path adds (the frame's pose carries its id)."""
    from facemocap.client.unity import SEED_UNITS_PER_MM, run_unity_bridge
    from facemocap.protocol.frame import FrameCodec, Pose
    from facemocap.server.transport import FrameServer, ServerOptions

    from facemocap.server.features import OPENVHEAD_NAMES

    server = FrameServer(ServerOptions(port=0), codec=FrameCodec(list(OPENVHEAD_NAMES), [])).start()
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    got = threading.Condition()
    last = [-1]

    def unity():
        conn, _ = listener.accept()
        while data := conn.recv(1024):                # one read = one message, as SocketServer.cs
            with got:
                last[0] = round(float(data.split(b":")[0]) / SEED_UNITS_PER_MM)
                got.notify_all()
        conn.close()

    threading.Thread(target=unity, daemon=True).start()
    stop = threading.Event()
    bridge = threading.Thread(target=run_unity_bridge, daemon=True, args=(
        "127.0.0.1", server.port, UnityOptions(port=listener.getsockname()[1], pose="filtered", max_rate_hz=1e6),
        stop))
    bridge.start()
    points = np.zeros((68, 2), np.float32)
    ids = iter(range(10 ** 9))

    def frame_with_id(i: int) -> Frame:
        pose = Pose(np.array([np.pi, 0, 0]), (0.0, 1.0, 0.0, 0.0), (0, 0, 0), np.array([float(i), 0, 500.0]), 0.0)
        return Frame(frame_id=i, t_capture_ns=i, face=True, image_size=IMAGE_SIZE, landmarks=points, pose=pose,
                     features={"leftEyeWid": 0.2, "rightEyeWid": 0.2, "mouthWid": 0.05, "mouthLen": 0.3})

    def one_round():
        i = next(ids)
        with got:
            server.publish(frame_with_id(i))
            assert got.wait_for(lambda: last[0] >= i, timeout=10), "frame never reached Unity"

    with got:                                          # until the bridge has subscribed and connected
        for _ in range(1000):
            server.publish(frame_with_id(0))
            if got.wait_for(lambda: last[0] >= 0, timeout=0.01):
                break
    next(ids)
    try:
        benchmark.pedantic(one_round, rounds=300, warmup_rounds=20)
    finally:
        stop.set()
        server.publish(frame_with_id(-1))             # the bridge checks stop at its next frame
        bridge.join(5)
        server.close()
        listener.close()
    assert not bridge.is_alive()
