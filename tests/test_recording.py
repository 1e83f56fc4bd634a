"""The .fmcap recording format: round trip, cuts, corruption, not-a-recording, a real kill."""

from __future__ import annotations

import subprocess
import sys
import time
import warnings

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from facemocap.protocol.frame import Frame, Pose
from facemocap.protocol.recording import (
    MAGIC, MAX_RECORD_BYTES, RECORD_HEADER, NotARecordingError, RecordingDecoder, RecordingEncoder,
    RecordingError, RecordingHeader, RecordingTruncatedWarning, RecordingWriter, open_recording,
    read_recording)

NAMES = ["eyeBlinkLeft", "eyeBlinkRight", "jawOpen", "leftEyeWid"]
STAGES = ["detect", "landmarks", "pose"]


def frame(i: int) -> Frame:
    rng = np.random.default_rng(i)
    face = i % 5 != 4  # every fifth frame has no face
    if not face:
        return Frame(frame_id=i, t_capture_ns=1_000_000_000 + i * 16_666_667, face=False, image_size=(640, 480))
    return Frame(
        frame_id=i, t_capture_ns=1_000_000_000 + i * 16_666_667, t_processed_ns=1_000_000_000 + i * 16_666_667 + 3_000_000,
        t_published_ns=1_000_000_000 + i * 16_666_667 + 3_100_000, face=True, image_size=(640, 480),
        box=(100.0, 80.0, 300.0, 320.0), face_confidence=0.9,
        landmarks=(rng.random((68, 2)) * 400).astype(np.float32), confidence=rng.random(68).astype(np.float32),
        pose=Pose(np.array([3.0, 0.1, 0.05]), (0.05, 0.99, 0.02, 0.01), (float(i), -2.0, 1.5),
                  np.array([10.0, -5.0, 2200.0]), 1.25),
        features={n: float(rng.random()) for n in NAMES}, events=["blink"] if i % 7 == 0 else [],
        timings_ms={"detect": 0.5, "landmarks": 1.5, "pose": 0.2})


def header() -> RecordingHeader:
    return RecordingHeader(NAMES, STAGES, clock_monotonic_ns=1_000_000_000, clock_unix_ns=1_765_000_000_000_000_000,
                           source={"name": "test"})


def write(path, n: int, close: bool = True) -> None:
    w = RecordingWriter(path, header())
    for i in range(n):
        w.write(frame(i))
    if close:
        w.close()


def assert_same(a: Frame, b: Frame) -> None:
    assert (a.frame_id, a.t_capture_ns, a.t_processed_ns, a.face, a.events) == \
        (b.frame_id, b.t_capture_ns, b.t_processed_ns, b.face, b.events)
    if a.face:
        np.testing.assert_array_equal(a.landmarks, b.landmarks)
        assert a.pose.euler_deg == b.pose.euler_deg and a.pose.quaternion == b.pose.quaternion
        f32 = lambda d: {k: float(np.float32(v)) for k, v in d.items()}     # their width on the wire
        assert f32(a.features) == f32(b.features) and f32(a.timings_ms) == f32(b.timings_ms)
    else:
        assert b.landmarks is None and b.pose is None


def test_round_trip_keeps_frames_and_header(tmp_path):
    path = tmp_path / "take.fmcap"
    write(path, 30)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a clean file gives no warning
        with open_recording(path) as rec:
            frames = list(rec)
            assert rec.complete and not rec.truncated and rec.end.frames == 30
            assert rec.end.info["first_t_capture_ns"] == frames[0].t_capture_ns
    assert rec.header.feature_names == NAMES and rec.header.stage_names == STAGES
    assert rec.header.source == {"name": "test"}
    assert rec.header.unix_ns(1_000_000_000) == 1_765_000_000_000_000_000
    assert len(frames) == 30
    for i, f in enumerate(frames):
        assert_same(frame(i), f)


def test_file_starts_with_magic_and_header_record(tmp_path):
    path = tmp_path / "take.fmcap"
    write(path, 1)
    data = path.read_bytes()
    assert data.startswith(MAGIC)
    length, kind, _ = RECORD_HEADER.unpack_from(data, len(MAGIC))
    assert kind == 1 and 0 < length < 4096


def test_every_cut_inside_the_last_frame_keeps_the_others_and_warns(tmp_path):
    full = tmp_path / "full.fmcap"
    write(full, 5, close=False)  # as if the recorder was killed: no end record
    data = full.read_bytes()
    four = tmp_path / "four.fmcap"
    write(four, 4, close=False)
    boundary = len(four.read_bytes())  # where the 5th frame's record starts
    for cut in range(boundary + 1, len(data)):
        path = tmp_path / "cut.fmcap"
        path.write_bytes(data[:cut])
        with pytest.warns(RecordingTruncatedWarning, match=r"incomplete frame dropped.*read 4 complete frames"):
            with open_recording(path) as rec:
                frames = list(rec)
        assert [f.frame_id for f in frames] == [0, 1, 2, 3] and rec.truncated


def test_file_without_end_record_reads_all_frames_with_a_warning(tmp_path):
    path = tmp_path / "killed.fmcap"
    write(path, 6, close=False)
    with pytest.warns(RecordingTruncatedWarning, match="has no end record.*read 6 complete frames"):
        _, frames = read_recording(path)
    assert [f.frame_id for f in frames] == list(range(6))


@pytest.mark.parametrize("content", [b"", b"frame_id,yaw\n1,2\n", b"\x89PNG\r\n\x1a\n" + bytes(64), b"\x89FM"])
def test_a_file_that_is_not_a_recording_gets_a_clear_error(tmp_path, content):
    path = tmp_path / "not.fmcap"
    path.write_bytes(content)
    with pytest.raises(RecordingError, match=r"not\.fmcap.*(not a facemocap recording|before its header)"):
        open_recording(path)


def test_not_a_recording_error_is_the_specific_type(tmp_path):
    path = tmp_path / "notes.txt"
    path.write_text("hello")
    with pytest.raises(NotARecordingError):
        open_recording(path)


def test_corrupt_record_is_reported_with_its_position(tmp_path):
    path = tmp_path / "take.fmcap"
    write(path, 3)
    data = bytearray(path.read_bytes())
    data[-40] ^= 0xFF  # flip a byte inside the last records
    path.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match="CRC"):
        read_recording(path)


def test_oversized_length_is_rejected_before_buffering():
    dec = RecordingDecoder()
    enc = RecordingEncoder(header())
    dec.feed(enc.start())
    with pytest.raises(RecordingError, match="claims"):
        dec.feed(RECORD_HEADER.pack(MAX_RECORD_BYTES + 1, 2, 0))
    assert dec.truncated_bytes <= RECORD_HEADER.size


def test_first_record_must_be_a_header():
    enc = RecordingEncoder(header())
    data = MAGIC + enc.frame(frame(0))
    with pytest.raises(RecordingError, match="header"):
        RecordingDecoder().feed(data)


def test_newer_format_version_is_a_clear_error():
    wire = header().to_wire() | {"version": 99}
    with pytest.raises(RecordingError, match="newer"):
        RecordingHeader.from_wire(wire)


def test_unknown_record_kinds_are_skipped():
    from facemocap.protocol.recording import _record
    enc = RecordingEncoder(header())
    data = enc.start() + enc.frame(frame(0)) + _record(42, b"\x90") + enc.frame(frame(1)) + enc.end()
    events = RecordingDecoder().feed(data)
    assert [e.frame_id for e in events if isinstance(e, Frame)] == [0, 1]


@settings(max_examples=30, deadline=None)
@given(st.lists(st.integers(1, 200), min_size=1, max_size=40))
def test_feeding_in_any_chunks_gives_the_same_events(sizes):
    enc = RecordingEncoder(header())
    data = enc.start() + b"".join(enc.frame(frame(i)) for i in range(4)) + enc.end()
    dec = RecordingDecoder()
    events, pos, k = [], 0, 0
    while pos < len(data):
        n = sizes[k % len(sizes)]
        events += dec.feed(data[pos:pos + n])
        pos, k = pos + n, k + 1
    ids = [e.frame_id for e in events if isinstance(e, Frame)]
    assert ids == [0, 1, 2, 3] and dec.ended is not None and dec.truncated_bytes == 0


WRITER_SCRIPT = """
import sys, time
import numpy as np
from facemocap.protocol.frame import Frame
from facemocap.protocol.recording import RecordingHeader, RecordingWriter
w = RecordingWriter(sys.argv[1], RecordingHeader(["jawOpen"], []))
i = 0
while True:
    w.write(Frame(frame_id=i, t_capture_ns=i, face=True, landmarks=np.full((68, 2), i, np.float32),
                  features={"jawOpen": i / 1000}))
    if i == 50:
        print("ready", flush=True)
    i += 1
    time.sleep(0.0005)
"""


def test_a_recorder_killed_mid_stream_leaves_a_readable_file(tmp_path):
    path = tmp_path / "killed.fmcap"
    proc = subprocess.Popen([sys.executable, "-c", WRITER_SCRIPT, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(0.1)
    finally:
        proc.kill()  # SIGKILL on POSIX, TerminateProcess on Windows: no cleanup runs
        proc.wait()
    with pytest.warns(RecordingTruncatedWarning):
        _, frames = read_recording(path)
    assert len(frames) > 50
    assert [f.frame_id for f in frames] == list(range(len(frames)))
    last = frames[-1]
    assert last.features["jawOpen"] == pytest.approx(last.frame_id / 1000)
    np.testing.assert_array_equal(last.landmarks, np.full((68, 2), last.frame_id, np.float32))
