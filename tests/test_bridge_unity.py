"""The OpenVHead Unity bridge against a fake Unity that reads exactly as SocketServer.cs does."""

from __future__ import annotations

import locale
import re
import socket
import threading
import time

import cv2
import numpy as np
import pytest

from facemocap.client.unity import (
    SEED_UNITS_PER_MM, UNITY_RECEIVE_BUFFER, MassFilter, MassParams, UnityEncoder, UnityLink, UnityOptions,
    format_message, run_unity_bridge,
)
from facemocap.protocol.frame import Frame, Pose
from facemocap.server.features import openvhead_measures
from facemocap.server.pose import (
    SEED_MODEL_POINTS, PoseEstimator, camera_matrix, quaternion_from_rvec, rotation_from_euler, seed_pose,
)

SIZE = (640, 480)


# --- hand-made faces: a 3D face in the seed model's units, projected like a camera would -----------

def face3d(eye_open: float = 1.0, mouth_gap: float = 0.0) -> np.ndarray:
    """68 points (seed units: x image-right, y up, z towards the camera, nose tip at 0) with the seed
    model's six points exactly where the seed's PnP expects them."""
    p = np.zeros((68, 3))
    u = np.linspace(-np.pi / 2, np.pi / 2, 17)
    p[0:17] = np.c_[360 * np.sin(u), 150 - 480 * np.cos(u) ** 2, -320 + 255 * np.cos(u)]
    p[17:22] = np.c_[np.linspace(-280, -60, 5), np.full(5, 250), np.full(5, -110)]
    p[22:27] = np.c_[np.linspace(60, 280, 5), np.full(5, 250), np.full(5, -110)]
    p[27:31] = np.c_[np.zeros(4), np.linspace(170, 0, 4), np.linspace(-60, 0, 4)]
    p[31:36] = np.c_[np.linspace(-70, 70, 5), np.full(5, -40), np.full(5, -40)]
    h = 17.0 * eye_open
    for start, sign in ((36, -1), (42, 1)):
        xs = sign * np.array([225, 185, 135, 95, 135, 185]) if sign < 0 else \
            np.array([95, 135, 185, 225, 185, 135])
        p[start:start + 6] = np.c_[xs, 170 + np.array([0, h, h, 0, -h, -h]), np.full(6, -130)]
    p[48], p[54] = (-100, -150, -80), (100, -150, -80)
    p[49:54] = np.c_[np.linspace(-60, 60, 5), [-130, -122, -120, -122, -130], np.full(5, -55)]
    p[55:60] = np.c_[np.linspace(60, -60, 5), [-175, -185, -190, -185, -175], np.full(5, -60)]
    p[60], p[64] = (-85, -150, -75), (85, -150, -75)
    p[61:64] = np.c_[np.linspace(-40, 40, 3), np.full(3, -150 + mouth_gap / 2), np.full(3, -60)]
    p[65:68] = np.c_[np.linspace(40, -40, 3), np.full(3, -150 - mouth_gap / 2), np.full(3, -60)]
    for i, point in zip((30, 8, 36, 45, 1, 15), SEED_MODEL_POINTS):
        p[i] = point
    return p


def project(points3d: np.ndarray, rotation: np.ndarray, tvec, size=SIZE) -> np.ndarray:
    rvec, _ = cv2.Rodrigues(rotation)
    img, _ = cv2.projectPoints(points3d, rvec, np.asarray(tvec, np.float64), camera_matrix(size), np.zeros(4))
    return img.reshape(68, 2).astype(np.float32)


def make_frame(i: int = 0, yaw=0.0, pitch=0.0, roll=0.0, t=(-40.0, 25.0, 2300.0), eye_open=1.0,
               face=True, features=None, with_pose=False) -> Frame:
    r = rotation_from_euler(yaw, pitch, roll)
    lm = project(face3d(eye_open), r, t)
    pose = None
    if with_pose:
        pose = PoseEstimator().estimate(lm, SIZE)
    return Frame(frame_id=i, t_capture_ns=i, face=face, image_size=SIZE, landmarks=lm if face else None,
                 pose=pose, features=dict(features or {}))


def moving_frames(n: int):
    for i in range(n):
        a = i / 10.0
        yield make_frame(i, yaw=15 * np.sin(a), pitch=8 * np.cos(a), roll=5 * np.sin(2 * a),
                         eye_open=0.2 if i % 25 == 0 else 1.0)


# --- a fake Unity: SocketServer.cs's receive loop ----------------------------------------------------

FLOAT = re.compile(r"^-?\d+(\.\d+)?$")  # what our sender must produce (C#'s float parse accepts more)


def parse_like_unity(read: bytes) -> list[float]:
    """ParameterServer.cs: ASCII, Split(':'), Convert.ToSingle on fields 0..10. Raises like C# would."""
    text = read.decode("ascii")
    fields = text.split(":")
    if len(fields) != 11:
        raise ValueError(f"{len(fields)} fields in one read: {text!r}")
    if not all(FLOAT.match(f) for f in fields):
        raise ValueError(f"unparsable field in {text!r}")
    return [float(f) for f in fields]


# One message exactly as our sender formats it (6, 4 and 6 decimals), to split coalesced reads.
MESSAGE = re.compile(rb"(?:-?\d+\.\d{6}:){3}(?:-?\d+\.\d{4}:){4}(?:-?\d+\.\d{6}:){3}-?\d+\.\d{6}")


def whole_messages(data: bytes, tail_allowed: bool = False) -> list[bytes]:
    """The messages ``data`` holds, back to back; fails if it holds a piece of one (a split message),
    except, with ``tail_allowed``, a last one still arriving."""
    found, pos = [], 0
    while m := MESSAGE.match(data, pos):
        found.append(m.group())
        pos = m.end()
    rest = data[pos:]
    assert not rest or (tail_allowed and len(rest) < 128), f"not whole messages: {data!r}"
    return found


class FakeUnity:
    """Listen(10) on 127.0.0.1, Accept one client at a time, Receive(1024) in a loop (each read is one
    message), Sleep(1) between reads, back to Accept on EOF. ``reading=False``: accept but never read."""

    def __init__(self, port: int = 0, reading: bool = True, rcvbuf: int | None = None):
        self.reads: list[bytes] = []
        self.gaps: list[float] = []   # seconds since this connection's previous read returned (inf: first)
        self.connections = 0
        self.reading = threading.Event()
        if reading:
            self.reading.set()
        self._stop = threading.Event()
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if rcvbuf:  # inherited by accepted sockets: a stalled reader's backlog fills sooner
            self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.listener.bind(("127.0.0.1", port))
        self.listener.listen(10)
        self.listener.settimeout(0.05)
        self.port = self.listener.getsockname()[1]
        self._conn: socket.socket | None = None
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                conn, _ = self.listener.accept()
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                return
            self._conn = conn
            self.connections += 1
            conn.settimeout(0.05)
            previous = None
            while not self._stop.is_set():
                if not self.reading.is_set():
                    time.sleep(0.01)
                    continue
                try:
                    data = conn.recv(UNITY_RECEIVE_BUFFER)
                except (TimeoutError, socket.timeout):
                    continue
                except OSError:
                    break
                if not data:
                    break
                now = time.monotonic()
                self.gaps.append(float("inf") if previous is None else now - previous)
                previous = now
                self.reads.append(data)
                time.sleep(0.001)  # SocketServer.cs: Thread.Sleep(1)
            conn.close()

    def messages(self) -> list[bytes]:
        return [m for r in list(self.reads) for m in whole_messages(r)]

    def stream(self) -> list[bytes]:
        """The messages of the byte stream, however the reads cut it (its integrity, not its framing)."""
        return whole_messages(b"".join(list(self.reads)), tail_allowed=True)

    def wait_messages(self, n: int, timeout: float = 10.0) -> None:
        end = time.monotonic() + timeout
        while len(self.messages()) < n and time.monotonic() < end:
            time.sleep(0.01)

    def assert_one_message_per_read(self, rate_hz: float, start: int = 0) -> None:
        """What SocketServer.cs needs. A read may hold k > 1 messages only if this reader itself was
        away for about k send intervals (a starved test process); a sender that wrote two messages
        closer than 1/rate would show k > 1 after a short gap and fail here."""
        for read, gap in list(zip(self.reads, self.gaps))[start:]:
            k = len(whole_messages(read))
            if k > 1:
                assert gap >= (k - 0.5) / rate_hz, f"{k} messages in one read after {gap * 1e3:.1f} ms"

    def stop(self):
        self._stop.set()
        self._thread.join(5)
        if self._conn is not None:
            self._conn.close()
        self.listener.close()


@pytest.fixture
def unity():
    servers: list[FakeUnity] = []

    def start(**kw) -> FakeUnity:
        s = FakeUnity(**kw)
        servers.append(s)
        return s

    yield start
    for s in servers:
        s.stop()


def free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def assert_plausible(values: list[float]) -> None:
    tx, ty, tz, w, x, y, z, le, re_, mw, ml = values
    assert abs(tx) < 1000 and abs(ty) < 1000 and 500 < tz < 10000        # seed units, face in front
    assert np.sqrt(w * w + x * x + y * y + z * z) == pytest.approx(1.0, abs=2e-4)  # 4-decimal rounding
    assert -0.2 < le < 0.6 and -0.2 < re_ < 0.6                          # eyes: ~0.2 open, <0.05 closed
    assert -0.3 < mw < 1.0 and 0.0 < ml < 1.0


# --- message format ------------------------------------------------------------------------------

def test_message_is_eleven_dot_decimal_fields_without_terminator():
    msg = format_message([-40.19467740820104, 25.145773627123653, 2311.494930430926],
                         [0.04281, 0.99789, 0.02664, -0.04081],
                         [0.20256198971623526, 0.218690089202047, 0.05972686346980936, 0.2741776912588])
    assert msg == (b"-40.194677:25.145774:2311.494930:0.0428:0.9979:0.0266:-0.0408:"
                   b"0.202562:0.218690:0.059727:0.274178")
    assert parse_like_unity(msg)[3:7] == [0.0428, 0.9979, 0.0266, -0.0408]


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), 1e12])
def test_message_refuses_values_unity_cannot_parse(bad):
    with pytest.raises(ValueError):
        format_message([0, 0, bad], [1, 0, 0, 0], [0.2, 0.2, 0.1, 0.3])
    with pytest.raises(ValueError):
        format_message([0, 0], [1, 0, 0, 0], [0.2, 0.2, 0.1, 0.3])


def test_message_uses_dot_decimals_under_a_comma_locale():
    previous = locale.setlocale(locale.LC_NUMERIC)
    for name in ("de_DE.UTF-8", "de_DE.utf8", "fr_FR.UTF-8", "fr_FR.utf8"):
        try:
            locale.setlocale(locale.LC_NUMERIC, name)
            break
        except locale.Error:
            continue
    else:
        pytest.skip("no comma-decimal locale installed (de_DE/fr_FR)")
    assert locale.localeconv()["decimal_point"] == ","
    try:
        msg = format_message([1234.5, -0.25, 2000.125], [0.5, 0.5, 0.5, 0.5], [0.2, 0.21, 0.05, 0.27])
    finally:
        locale.setlocale(locale.LC_NUMERIC, previous)
    assert b"," not in msg
    parse_like_unity(msg)


def test_largest_possible_message_fits_unitys_read_buffer():
    big = 1e9 - 1
    msg = format_message([-big] * 3, [-1.0] * 4, [-big] * 4)
    assert len(msg) <= UNITY_RECEIVE_BUFFER


# --- encoder -------------------------------------------------------------------------------------

def test_seed_pose_and_measures_are_the_originals():
    frame = make_frame(yaw=10, pitch=-5, roll=3)
    values = parse_like_unity(UnityEncoder().encode(frame))
    rvec, tvec = seed_pose(frame.landmarks, SIZE)
    assert values[0:3] == pytest.approx(tvec, abs=1e-6)
    assert values[3:7] == pytest.approx(quaternion_from_rvec(rvec), abs=5e-5)
    m = openvhead_measures(frame.landmarks)
    assert values[7:11] == pytest.approx([m["leftEyeWid"], m["rightEyeWid"], m["mouthWid"], m["mouthLen"]],
                                         abs=1e-6)
    assert values[0:3] == pytest.approx([-40, 25, 2300], rel=0.02, abs=2)   # the pose we projected
    assert_plausible(values)


def test_frontal_face_is_pi_about_x_like_the_seed():
    w, x, y, z = parse_like_unity(UnityEncoder().encode(make_frame()))[3:7]
    assert abs(w) < 0.01 and abs(abs(x) - 1) < 0.01
    # and measures of open eyes fall in the seed's typical range
    le, re_ = parse_like_unity(UnityEncoder().encode(make_frame()))[7:9]
    assert 0.15 < le < 0.3 and 0.15 < re_ < 0.3


def test_seed_quaternion_flips_through_level_gaze_unless_kept_continuous():
    def stream(options):
        enc = UnityEncoder(options)
        return np.array([parse_like_unity(enc.encode(make_frame(pitch=p, yaw=3)))[3:7]
                         for p in np.linspace(-6, 6, 13)])
    seed = stream(UnityOptions())
    dots = np.sum(seed[1:] * seed[:-1], axis=1)
    assert (dots < 0).sum() == 1                   # the original's q jumps to -q at pitch 0
    kept = stream(UnityOptions(continuous_quaternion=True))
    assert np.all(np.sum(kept[1:] * kept[:-1], axis=1) > 0.99)
    np.testing.assert_allclose(np.abs(kept), np.abs(seed))   # same rotations, only the sign differs


def test_no_face_sends_nothing():
    assert UnityEncoder().encode(make_frame(face=False)) is None


def test_daemon_measures_are_used_when_sent():
    frame = make_frame(features={"leftEyeWid": 0.11, "rightEyeWid": 0.12, "mouthWid": 0.13, "mouthLen": 0.14})
    assert parse_like_unity(UnityEncoder().encode(frame))[7:11] == [0.11, 0.12, 0.13, 0.14]


def test_filtered_pose_agrees_with_the_seed_in_units_and_axes():
    for yaw, pitch in ((0, 0), (20, 0), (0, 15), (-25, -10)):
        frame = make_frame(yaw=yaw, pitch=pitch, with_pose=True)
        seed = parse_like_unity(UnityEncoder().encode(frame))
        filt = parse_like_unity(UnityEncoder(UnityOptions(pose="filtered")).encode(frame))
        np.testing.assert_allclose(filt[0:3], np.asarray(frame.pose.translation) * SEED_UNITS_PER_MM, atol=1e-5)
        assert filt[2] == pytest.approx(seed[2], rel=0.15)   # different 3D models, same scale
        # same rotation up to the sign of q and the two 3D models' shape difference (which fits this
        # hand-made face worse); a different axis convention would be 90 or 180 degrees off
        assert abs(np.dot(seed[3:7], filt[3:7])) > np.cos(np.radians(20) / 2)


def test_filtered_pose_without_pose_is_skipped_not_sent():
    assert UnityEncoder(UnityOptions(pose="filtered")).encode(make_frame()) is None


def test_face_without_landmarks_is_skipped_and_said_once(caplog):
    enc = UnityEncoder()
    frame = make_frame()
    frame.landmarks = None                       # e.g. a daemon without its landmark model
    with caplog.at_level("WARNING", logger="facemocap.bridge.unity"):
        assert enc.encode(frame) is None and enc.encode(frame) is None
    assert len(caplog.records) == 1 and "no landmarks" in caplog.records[0].getMessage()
    # the filtered pose with the daemon's measures needs no landmarks
    frame = make_frame(with_pose=True, features={"leftEyeWid": 0.2, "rightEyeWid": 0.2, "mouthWid": 0.1,
                                                 "mouthLen": 0.3})
    frame.landmarks = None
    assert parse_like_unity(UnityEncoder(UnityOptions(pose="filtered")).encode(frame))[7:] == [0.2, 0.2, 0.1, 0.3]


def test_options_are_validated():
    with pytest.raises(ValueError):
        UnityOptions(pose="kalman")
    with pytest.raises(ValueError):
        UnityOptions(max_rate_hz=0)
    with pytest.raises(ValueError):
        MassParams(ALPHA=1.0)


# --- the seed's mass smoothing and blink dead-zone ------------------------------------------------

def test_mass_filter_settles_on_a_step_without_overshoot():
    f = MassFilter(MassParams())        # KD^2 = 1 > 4*M*KP = 0.16: overdamped, as the seed requires
    f(0.2)
    out = np.array([f(0.3) for _ in range(400)])
    # The seed's discrete system with its lagged D term overshoots a little (~4% of the step).
    assert out.max() - 0.3 < 0.05 * 0.1
    assert out[0] == pytest.approx(0.20304)    # first step of the seed's law: D kick (1-ALPHA)*KD*e/T
    assert np.all(np.diff(out[:10]) > 0)       # rises without ringing at first
    assert out[-1] == pytest.approx(0.3, abs=1e-3)


def test_mass_filter_smooths_noise():
    rng = np.random.default_rng(0)
    raw = 0.2 + rng.normal(0, 0.02, 500)
    f = MassFilter(MassParams(ALPHA=0.8))
    out = np.array([f(v) for v in raw])
    assert np.std(out[100:]) < 0.5 * np.std(raw[100:])
    assert np.mean(out[100:]) == pytest.approx(0.2, abs=0.01)


def test_blink_dead_zone_closes_and_reopens_smoothly():
    opts = UnityOptions(smoothing=MassParams(), blink_threshold=0.05)
    enc = UnityEncoder(opts)
    open_, closed = make_frame(eye_open=1.0), make_frame(eye_open=0.0)
    for _ in range(50):
        before = parse_like_unity(enc.encode(open_))[7]
    shut = parse_like_unity(enc.encode(closed))[7:9]
    assert shut == [0.01, 0.01]
    reopened = parse_like_unity(enc.encode(open_))[7]
    assert 0.01 <= reopened < before      # rises from closed, no jump back


def test_dead_zone_alone_without_smoothing():
    enc = UnityEncoder(UnityOptions(blink_threshold=0.05))
    assert parse_like_unity(enc.encode(make_frame(eye_open=0.0)))[7:9] == [0.01, 0.01]
    raw = openvhead_measures(make_frame().landmarks)["leftEyeWid"]
    assert parse_like_unity(enc.encode(make_frame()))[7] == pytest.approx(raw, abs=1e-6)


# --- the link: framing, rate cap, waiting, reconnecting, stalls ------------------------------------

def test_rate_cap_spaces_messages_by_one_interval():
    now = [100.0]
    sleeps = []

    def sleep(s):
        sleeps.append(s)
        now[0] += s

    server = FakeUnity()
    try:
        link = UnityLink(UnityOptions(port=server.port, max_rate_hz=50), clock=lambda: now[0], sleep=sleep)
        for _ in range(3):
            assert link.send(b"1:2:3:0:1:0:0:0.2:0.2:0.1:0.3")
        assert sleeps == pytest.approx([0.02, 0.02])
        now[0] += 1.0                                  # a slow producer is never delayed
        assert link.send(b"1:2:3:0:1:0:0:0.2:0.2:0.1:0.3")
        assert len(sleeps) == 2
        link.close()
    finally:
        server.stop()


def test_every_read_is_exactly_one_message_at_the_configured_rate(unity):
    server = unity()
    stats = run_unity_bridge("unused", 0, UnityOptions(port=server.port, max_rate_hz=60),
                             frames=moving_frames(90))
    server.wait_messages(stats.sent)
    assert stats.sent == 90 and stats.dropped_stalled == 0
    assert len(server.messages()) == 90                # nothing lost, no read holds part of a message
    server.assert_one_message_per_read(60)             # no coalescing unless the reader was starved
    for read in server.reads:
        if len(whole_messages(read)) == 1:
            assert_plausible(parse_like_unity(read))   # and SocketServer.cs's parse accepts it
    for m in server.messages():
        assert_plausible(parse_like_unity(m))


def test_bridge_started_before_unity_connects_once_it_is_up(unity, caplog):
    port = free_port()
    link = UnityLink(UnityOptions(port=port, max_rate_hz=100, backoff_s=(0.05, 0.2)))
    msg = UnityEncoder().encode(make_frame())
    with caplog.at_level("INFO", logger="facemocap.bridge.unity"):
        for _ in range(5):
            assert not link.send(msg)
            time.sleep(0.06)
        server = unity(port=port)
        end = time.monotonic() + 5
        while not link.send(msg) and time.monotonic() < end:
            time.sleep(0.01)
        for _ in range(5):
            link.send(msg)
    server.wait_messages(6)
    assert link.connected and link.stats.connects == 1
    assert len(server.messages()) >= 6 and all(parse_like_unity(m) for m in server.messages())
    waiting = [r for r in caplog.records if "waiting for Unity" in r.getMessage()]
    assert len(waiting) == 1                           # said once, not per retry
    link.close()


def test_reconnects_when_unity_restarts_mid_stream(unity):
    server = unity()
    port = server.port
    link = UnityLink(UnityOptions(port=port, max_rate_hz=100, backoff_s=(0.05, 0.2)))
    enc = UnityEncoder()
    frames = moving_frames(1000)
    for _ in range(20):
        assert link.send(enc.encode(next(frames)))
    server.wait_messages(20)
    first = server.messages()
    server.stop()                                      # Unity stopped (Play released)
    time.sleep(0.1)
    for _ in range(10):
        link.send(enc.encode(next(frames)))
        time.sleep(0.01)
    assert not link.connected
    server2 = unity(port=port)                         # Play pressed again
    end = time.monotonic() + 5
    while len(server2.messages()) < 20 and time.monotonic() < end:
        link.send(enc.encode(next(frames)))
        time.sleep(0.01)
    assert link.stats.connects == 2 and link.stats.disconnects == 1
    assert len(first) == 20 and len(server2.messages()) >= 20
    for m in first + server2.messages():
        assert_plausible(parse_like_unity(m))
    link.close()


def test_unity_that_never_reads_never_blocks_the_bridge_and_memory_stays_bounded(unity):
    server = unity(reading=False)
    link = UnityLink(UnityOptions(port=server.port, max_rate_hz=100000))
    msg = UnityEncoder().encode(make_frame())
    done = threading.Event()

    def pump():
        for _ in range(20000):
            link.send(msg)
            assert len(link._pending) < len(msg)        # at most one message's tail is ever kept
        done.set()

    t = threading.Thread(target=pump, daemon=True)
    t.start()
    t.join(60)
    assert done.is_set(), "send blocked on a receiver that does not read"
    assert link.stats.dropped_stalled > 0
    assert link.stats.sent * len(msg) < 20000 * len(msg) / 2   # most frames were dropped, not queued
    # Unity reads again: after the stale backlog drains, every read is one message again.
    server.reading.set()
    link.options.max_rate_hz = 60
    time.sleep(0.5)
    before = len(server.stream())
    for _ in range(30):
        link.send(msg)
    end = time.monotonic() + 10
    while len(server.stream()) < before + 30 and time.monotonic() < end:
        time.sleep(0.01)
    assert len(server.stream()) == before + 30         # the stream itself was never corrupted
    # the first new reads may carry the tail of a message cut by the backlog; then framing is back
    server.assert_one_message_per_read(60, start=len(server.reads) - 20)
    link.close()


# --- end to end: daemon transport -> bridge -> fake Unity ---------------------------------------

class Daemon:
    """The daemon's transport (FrameServer) publishing hand-made moving faces at ``fps``."""

    def __init__(self, port: int = 0, fps: float = 60.0):
        from facemocap.protocol.frame import FrameCodec
        from facemocap.server.features import OPENVHEAD_NAMES
        from facemocap.server.transport import FrameServer, ServerOptions

        self.server = FrameServer(ServerOptions(port=port), codec=FrameCodec(list(OPENVHEAD_NAMES), [])).start()
        self.server.set_health("SERVING")
        self.port = self.server.port
        self.frames = [make_frame(i, yaw=15 * np.sin(i / 10), with_pose=True) for i in range(60)]
        self.frames[7].face = False                 # some frames without a face
        self.frames[7].landmarks = self.frames[7].pose = None
        self.published = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(fps,), daemon=True)
        self._thread.start()

    def _run(self, fps):
        next_t = time.monotonic()
        while not self._stop.is_set():
            f = self.frames[self.published % len(self.frames)]
            f.frame_id, f.t_capture_ns = self.published, time.monotonic_ns()
            self.server.publish(f)
            self.published += 1
            next_t += 1 / fps
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def close(self):
        self._stop.set()
        self._thread.join(5)
        self.server.close()


@pytest.fixture
def daemon():
    started: list[Daemon] = []

    def start(**kw) -> Daemon:
        d = Daemon(**kw)
        started.append(d)
        return d

    yield start
    for d in started:
        d.close()


def start_bridge(daemon_port: int, options: UnityOptions):
    stop = threading.Event()
    result = {}
    t = threading.Thread(target=lambda: result.update(stats=run_unity_bridge("127.0.0.1", daemon_port, options,
                                                                              stop=stop)), daemon=True)
    t.start()

    def finish():
        stop.set()
        t.join(10)
        assert not t.is_alive(), "bridge did not stop"
        return result["stats"]
    return finish


def test_daemon_to_bridge_to_unity_with_several_bridges_at_once(daemon, unity):
    from facemocap.client.vmc import VmcOptions, run_vmc_bridge

    d = daemon()
    seed_unity, filtered_unity = unity(), unity()
    stop_a = start_bridge(d.port, UnityOptions(port=seed_unity.port))
    stop_b = start_bridge(d.port, UnityOptions(port=filtered_unity.port, pose="filtered", smoothing=MassParams()))
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)           # and a VMC bridge beside them
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5)
    stop_vmc = threading.Event()
    vmc = threading.Thread(target=run_vmc_bridge, daemon=True,
                           args=("127.0.0.1", d.port, VmcOptions(port=rx.getsockname()[1]), stop_vmc))
    vmc.start()
    datagrams = [rx.recv(65536) for _ in range(30)]
    seed_unity.wait_messages(60)
    filtered_unity.wait_messages(60)
    stop_vmc.set()
    vmc.join(10)
    rx.close()
    a, b = stop_a(), stop_b()
    assert not vmc.is_alive() and all(g.startswith(b"#bundle\0") for g in datagrams)
    for server, stats in ((seed_unity, a), (filtered_unity, b)):
        server.wait_messages(stats.sent, timeout=5)     # the last message may still be in flight
        time.sleep(0.05)
        assert len(server.messages()) >= 60 and len(server.messages()) == stats.sent
        server.assert_one_message_per_read(60)
        for m in server.messages():
            assert_plausible(parse_like_unity(m))


def test_bridge_survives_the_daemon_restarting(daemon, unity, caplog):
    caplog.set_level("INFO", logger="facemocap.bridge")
    d = daemon()
    port = d.port
    server = unity()
    finish = start_bridge(port, UnityOptions(port=server.port))
    server.wait_messages(20)
    d.close()                                           # daemon stops...
    time.sleep(0.5)
    n_down = len(server.messages())
    daemon(port=port)                                   # ...and comes back on the same port
    server.wait_messages(n_down + 20)
    stats = finish()
    assert len(server.messages()) >= n_down + 20
    assert stats.connects == 1                          # Unity's connection was kept throughout
    assert all(parse_like_unity(m) for m in server.messages())
    said = [r.getMessage() for r in caplog.records if r.name == "facemocap.bridge"]
    assert sum("subscribed to the daemon" in m for m in said) == 2
    assert sum("unavailable" in m for m in said) == 1  # once, however many retries


def test_stuck_unity_never_slows_the_daemon_or_other_subscribers(daemon, unity):
    from facemocap.client import Client

    d = daemon(fps=120)
    stuck = unity(reading=False, rcvbuf=4096)
    finish = start_bridge(d.port, UnityOptions(port=stuck.port, max_rate_hz=1000))
    lags = []
    with Client("127.0.0.1", d.port) as c:
        for i, frame in enumerate(c.subscribe(policy="latest")):
            if i > 20:
                lags.append(d.published - frame.frame_id)   # frames behind the newest published
            if i == 400:
                break
    stats = finish()
    assert stats.dropped_stalled > 0                       # the bridge dropped for the stuck engine
    assert np.median(lags) <= 3                            # the other subscriber stayed fresh


# --- on the synthetic face's true landmarks (a realistic face, not a hand-made one) -----------

def test_both_bridges_follow_the_synthetic_faces_true_pose_and_eyes():
    from facemocap.client.vmc import unity_head
    from facemocap.server.pose import euler_from_rotation
    from facemocap.synth.animation import SyntheticFace

    face = SyntheticFace(fps=4)                          # 24 frames over the 6 s loop
    for i in (1, 4, 9, 13, 19, 22):
        _, truth = face.frame(i)
        lm = truth["landmarks"]
        frame = Frame(frame_id=i, t_capture_ns=0, face=True, image_size=SIZE, landmarks=lm,
                      pose=PoseEstimator().estimate(lm, SIZE))
        v = parse_like_unity(UnityEncoder().encode(frame))
        assert_plausible(v)
        # Unity message: the seed's quaternion, relative to frontal, turns the way the face turned
        w, x, y, z = v[3:7]
        r = cv2.Rodrigues(np.array([x, y, z]) * 2 * np.arccos(np.clip(w, -1, 1)) / max(np.sqrt(1 - w * w), 1e-9))[0]
        yaw, pitch, _ = euler_from_rotation(r)
        assert yaw == pytest.approx(truth["yaw"], abs=8)
        if abs(truth["pitch"]) >= 5:   # the seed's six-point model is rough in pitch (~8 deg off here)
            assert np.sign(pitch) == np.sign(truth["pitch"])
        # VMC: turning towards the image's right (yaw > 0, the user's left) swings the avatar's forward to -x
        _, (qx, qy, qz, qw) = unity_head(frame.pose.rvec, frame.pose.translation)
        u = np.array([qx, qy, qz])
        fwd = np.array([0, 0, 1.0]) + 2 * np.cross(u, np.cross(u, [0, 0, 1.0]) + qw * np.array([0, 0, 1.0]))
        assert np.sign(fwd[0]) == -np.sign(truth["yaw"]) and np.sign(fwd[1]) == np.sign(truth["pitch"])
        # eyes: leftEyeWid is the eye on the image's left (the renderer's "left" too)
        for value, opened in ((v[7], truth["eye_open_left"]), (v[8], truth["eye_open_right"])):
            assert (value < 0.05) if opened < 0.1 else (value > 0.15)


@pytest.mark.slow
def test_the_real_daemon_pipeline_to_unity_and_vmc(tmp_path, unity):
    """The capture daemon (detect, track, PLACEHOLDER landmark model, pose, features) on rendered
    synthetic faces -> both bridges. Plumbing, not accuracy: the placeholder answers a mean face."""
    from facemocap.client.vmc import VmcOptions, run_vmc_bridge
    from facemocap.server.daemon import Daemon, DaemonOptions
    from facemocap.server.landmarks import LandmarkModel
    from facemocap.server.pipeline import Pipeline, PipelineOptions
    from facemocap.server.placeholder import write_placeholder_model
    from facemocap.server.sources import Captured, Source
    from facemocap.synth.animation import SyntheticFace

    face = SyntheticFace(fps=4)
    images = [face.frame(i)[0] for i in (0, 2, 12, 14)]

    class Rendered(Source):
        kind = "test"

        def __init__(self):
            self.i = 0

        def read(self):
            time.sleep(1 / 30)
            self.i += 1
            return Captured(images[self.i % len(images)], time.monotonic_ns(), self.i)

    model = LandmarkModel.load(write_placeholder_model(tmp_path / "placeholder.onnx"))
    # the placeholder's confidence only reflects brightness: accept its faces (as tests/test_daemon.py)
    pipeline = Pipeline(PipelineOptions(track_threshold=0.05, acquire_threshold=0.05), model=model)
    d = Daemon(DaemonOptions(port=0), source=Rendered(), pipeline=pipeline).start()
    server = unity()
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(30)
    stop = threading.Event()
    threads = [threading.Thread(target=run_unity_bridge, daemon=True,
                                args=("127.0.0.1", d.port, UnityOptions(port=server.port), stop)),
               threading.Thread(target=run_vmc_bridge, daemon=True,
                                args=("127.0.0.1", d.port, VmcOptions(port=rx.getsockname()[1]), stop))]
    try:
        for t in threads:
            t.start()
        datagrams = [rx.recv(65536) for _ in range(10)]
        server.wait_messages(10, timeout=30)
        stop.set()
        for t in threads:
            t.join(10)
    finally:
        stop.set()
        d.stop()
        rx.close()
    assert not any(t.is_alive() for t in threads)
    assert len(server.messages()) >= 10
    server.assert_one_message_per_read(60)
    for m in server.messages():
        assert_plausible(parse_like_unity(m))
    assert all(g.startswith(b"#bundle\0") and b"/VMC/Ext/Bone/Pos" in g for g in datagrams)
