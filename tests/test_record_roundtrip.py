"""facemocap record against a real loopback server, then export: frame ids and values survive."""

from __future__ import annotations

import csv
import io
import json
import math
import threading
import time

import numpy as np
import pytest

from facemocap.cli import main
from facemocap.client.export import LLF_COLUMNS, export
from facemocap.client.viewers import record
from facemocap.protocol.frame import Frame, FrameCodec, Pose
from facemocap.protocol.recording import open_recording
from facemocap.server.transport import FrameServer, ServerOptions

NAMES = ["eyeBlinkLeft", "eyeBlinkRight", "jawOpen", "mouthSmileLeft", "leftEyeWid"]
STAGES = ["detect", "landmarks"]
T0 = 5_000_000_000


def frame(i: int) -> Frame:
    """Frame i: every value derived from i, so any frame can be checked on its own."""
    face = i % 6 != 5
    t = T0 + i * 16_666_667
    if not face:
        return Frame(frame_id=i, t_capture_ns=t, t_processed_ns=t + 1000, t_published_ns=t + 2000,
                     image_size=(640, 480))
    yaw, pitch, roll = (i % 40) - 20.0, -(i % 10) * 1.5, (i % 7) * 0.5
    return Frame(frame_id=i, t_capture_ns=t, t_processed_ns=t + 1000, t_published_ns=t + 2000, face=True,
                 image_size=(640, 480), face_confidence=0.9,
                 landmarks=np.full((68, 2), i % 500, np.float32), confidence=np.ones(68, np.float32),
                 pose=Pose(np.array([3.1, 0.0, 0.0]), (0.03, 0.99, 0.01, 0.0), (yaw, pitch, roll),
                           np.array([1.0, 2.0, 600.0 + i]), 0.75),
                 features={n: ((i * (k + 3)) % 100) / 100 for k, n in enumerate(NAMES)},
                 events=["blink"] if i % 9 == 0 else [], timings_ms={"detect": 0.5, "landmarks": 1.25})


@pytest.fixture
def server():
    s = FrameServer(ServerOptions(port=0), codec=FrameCodec(NAMES, STAGES)).start()
    stop = threading.Event()

    def publish():
        i = 0
        while not stop.is_set():
            s.publish(frame(i))
            i += 1
            time.sleep(0.004)

    t = threading.Thread(target=publish, daemon=True)
    t.start()
    yield s
    stop.set()
    t.join()
    s.close()


def check_frame(got: Frame) -> None:
    want = frame(got.frame_id)
    assert (got.t_capture_ns, got.face, got.events) == (want.t_capture_ns, want.face, want.events)
    if want.face:
        # features travel as float32 (docs/protocol.md), the pose as float64: both exact at that width
        assert got.features == {k: float(np.float32(v)) for k, v in want.features.items()}
        assert got.pose.euler_deg == want.pose.euler_deg
        np.testing.assert_array_equal(got.landmarks, want.landmarks)


def test_record_then_read_every_frame_in_order(server, tmp_path):
    path = tmp_path / "take.fmcap"
    summary = record("127.0.0.1", server.port, path, max_frames=60)
    assert summary.frames == 60 and summary.gaps == 0 and summary.stopped_by == "60 frames"
    assert "recorded 60 frames" in summary.text()
    with open_recording(path) as rec:
        frames = list(rec)
        assert rec.complete
    assert rec.header.feature_names == NAMES and rec.header.stage_names == STAGES
    assert rec.header.clock_unix_ns is not None     # the handshake's wall-clock anchor
    ids = [f.frame_id for f in frames]
    assert ids == list(range(ids[0], ids[0] + 60))   # lossless: no gaps
    for f in frames:
        check_frame(f)


def test_record_cli_prints_a_summary(server, tmp_path, capsys):
    path = tmp_path / "take.fmcap"
    assert main(["record", "--port", str(server.port), "--out", str(path), "--frames", "25"]) == 0
    err = capsys.readouterr().err
    assert "recorded 25 frames" in err and "0 missing ids" in err and str(path) in err


def test_record_cli_keeps_an_existing_take(server, tmp_path, capsys):
    path = tmp_path / "take.fmcap"
    path.write_bytes(b"yesterday's take")
    assert main(["record", "--port", str(server.port), "--out", str(path), "--frames", "3"]) == 1
    assert "--overwrite" in capsys.readouterr().err and path.read_bytes() == b"yesterday's take"
    assert main(["record", "--port", str(server.port), "--out", str(path), "--frames", "3", "--overwrite"]) == 0


def test_record_cli_reports_a_missing_daemon(tmp_path, capsys):
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]     # nothing listens here
    assert main(["record", "--port", str(port), "--out", str(tmp_path / "x.fmcap")]) == 3
    assert "UNAVAILABLE" in capsys.readouterr().err


def test_record_then_export_reproduces_ids_and_values(server, tmp_path):
    path = tmp_path / "take.fmcap"
    record("127.0.0.1", server.port, path, max_frames=40)
    with open_recording(path) as rec:
        header, frames = rec.header, list(rec)

    # plain CSV: one row per frame, features by name
    out = io.StringIO()
    export(header, frames, out, "csv")
    rows = list(csv.DictReader(io.StringIO(out.getvalue())))
    assert [int(r["frame_id"]) for r in rows] == [f.frame_id for f in frames]
    for r in rows:
        want = frame(int(r["frame_id"]))
        assert r["face"] == str(int(want.face))
        if want.face:
            assert float(r["yaw_deg"]) == pytest.approx(want.pose.euler_deg[0])
            assert float(r["tz_mm"]) == pytest.approx(want.pose.translation[2])
            for n in NAMES:
                assert float(r[n]) == pytest.approx(want.features[n], abs=1e-6)
            assert r["events"] == " ".join(want.events)
        else:
            assert r["yaw_deg"] == "" and r["jawOpen"] == ""

    # JSONL: the same object as `facemocap subscribe --json`, minus the receive fields
    out = io.StringIO()
    export(header, frames, out, "jsonl")
    objs = [json.loads(line) for line in out.getvalue().splitlines()]
    assert [o["frame_id"] for o in objs] == [f.frame_id for f in frames]
    for o in objs:
        want = frame(o["frame_id"])
        assert o["t_capture_ns"] == want.t_capture_ns and "latency_ms" not in o
        if want.face:
            assert o["features"] == pytest.approx(want.features) and o["landmarks"][0] == [want.landmarks[0, 0]] * 2


def test_livelinkface_layout_and_values_by_name(server, tmp_path):
    path = tmp_path / "take.fmcap"
    record("127.0.0.1", server.port, path, max_frames=30)
    with open_recording(path) as rec:
        header, frames = rec.header, list(rec)
    out = io.StringIO()
    export(header, frames, out, "livelinkface")
    lines = out.getvalue().splitlines()
    head = lines[0].split(",")
    assert head[:2] == ["Timecode", "BlendShapeCount"] and head[2] == "EyeBlinkLeft"
    assert head[2:] == list(LLF_COLUMNS) and len(LLF_COLUMNS) == 61
    assert head.index("HeadYaw") == 2 + 52 and head[-1] == "RightEyeRoll"
    with_face = [f for f in frames if f.face]
    assert len(lines) - 1 == len(with_face)            # frames without a face are not written
    for line, f in zip(lines[1:], with_face):
        row = dict(zip(head, line.split(",")))
        assert len(line.split(",")) == len(head)       # Unreal's importer rejects ragged lines
        assert row["BlendShapeCount"] == "61"
        hh, mm, ss, ff = row["Timecode"].split(":")
        assert 0 <= int(hh) < 24 and 0 <= int(mm) < 60 and 0 <= float(ff) < 60
        for ours, theirs in (("eyeBlinkLeft", "EyeBlinkLeft"), ("jawOpen", "JawOpen"),
                             ("mouthSmileLeft", "MouthSmileLeft")):
            assert float(row[theirs]) == pytest.approx(f.features[ours], abs=1e-6)
        assert float(row["MouthPucker"]) == 0.0        # not produced: neutral
        assert float(row["HeadYaw"]) == pytest.approx(math.radians(f.pose.euler_deg[0]), abs=1e-6)
        assert float(row["HeadPitch"]) == pytest.approx(math.radians(f.pose.euler_deg[1]), abs=1e-6)


def test_a_recorder_that_falls_behind_keeps_a_clean_file_and_says_why(server, tmp_path, capsys):
    from facemocap.protocol.status import StatusCode
    path = tmp_path / "slow.fmcap"
    summary = record("127.0.0.1", server.port, path, queue_size=4, max_frames=500,
                     on_frame=lambda f: time.sleep(0.05))          # 20 fps against ~250 published
    assert summary.error is not None and summary.error.code == StatusCode.RESOURCE_EXHAUSTED
    assert 0 < summary.frames < 500 and "RESOURCE_EXHAUSTED" in summary.stopped_by
    with open_recording(path) as rec:
        frames = list(rec)
        assert rec.complete                                        # closed cleanly, end record written
    ids = [f.frame_id for f in frames]
    assert len(frames) == summary.frames and ids == list(range(ids[0], ids[0] + len(ids)))
