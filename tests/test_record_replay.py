"""Round trip through the real daemon: a take → `--source recording:` replay → record again → export."""

from __future__ import annotations

import csv
import io

import numpy as np
import pytest

from facemocap.client.export import export
from facemocap.client.viewers import record
from facemocap.protocol.frame import Frame, Pose
from facemocap.protocol.recording import RecordingHeader, RecordingWriter, open_recording

from facemocap.server.daemon import Daemon, DaemonOptions
from facemocap.server.pipeline import Pipeline
from facemocap.server.sources import SourceOptions

N = 90
PERIOD_NS = 10_000_000     # a 100 fps take: a loop of the replay lasts 0.9 s


def take_frame(i: int, names: list[str]) -> Frame:
    face = i % 10 != 9
    if not face:
        return Frame(frame_id=i, t_capture_ns=10**9 + i * PERIOD_NS, image_size=(640, 480))
    return Frame(frame_id=i, t_capture_ns=10**9 + i * PERIOD_NS, face=True, image_size=(640, 480),
                 face_confidence=0.8, landmarks=np.full((68, 2), float(i), np.float32),
                 confidence=np.ones(68, np.float32),
                 pose=Pose(np.array([3.1, 0.0, 0.01 * i]), (0.0, 1.0, 0.0, 0.005 * i), (i / 3, -1.0, 0.5),
                           np.array([0.0, 0.0, 500.0 + i]), 0.6),
                 features={n: round(((i + 7 * k) % 50) / 50, 4) for k, n in enumerate(names)},
                 events=["blink"] if i % 15 == 0 else [])


def test_record_replay_record_export_keeps_ids_values_and_pacing(tmp_path):
    pipeline = Pipeline()
    names, stages = pipeline.feature_names, pipeline.stage_names
    original = tmp_path / "take.fmcap"
    with RecordingWriter(original, RecordingHeader(names, stages)) as w:
        for i in range(N):
            w.write(take_frame(i, names))

    options = DaemonOptions(source=f"recording:{original}", port=0,
                                       source_options=SourceOptions(loop=True))
    with Daemon(options, pipeline=pipeline) as daemon:
        again = tmp_path / "again.fmcap"
        summary = record("127.0.0.1", daemon.port, again, max_frames=120)
    assert summary.frames == 120

    with open_recording(again) as rec:
        header, replayed = rec.header, list(rec)
    assert header.feature_names == names
    # ids: the take's own, in order, wrapping around at the loop
    ids = [f.frame_id for f in replayed]
    assert all(b == (a + 1) % N for a, b in zip(ids, ids[1:]))
    for f in replayed:
        want = take_frame(f.frame_id, names)
        assert (f.face, f.events) == (want.face, want.events)
        if want.face:
            assert f.features == pytest.approx(want.features)
            np.testing.assert_array_equal(f.landmarks, want.landmarks)
            assert f.pose.euler_deg == pytest.approx(want.pose.euler_deg)
    # pacing: a replay is never faster than the take (it can be later under load, not earlier)
    run = [f for f in replayed if f.frame_id >= replayed[0].frame_id][: N - replayed[0].frame_id]
    if len(run) > 20:
        span = run[-1].t_capture_ns - run[0].t_capture_ns
        assert span >= 0.9 * (run[-1].frame_id - run[0].frame_id) * PERIOD_NS

    out = io.StringIO()
    export(header, replayed, out, "csv")
    rows = list(csv.DictReader(io.StringIO(out.getvalue())))
    assert [int(r["frame_id"]) for r in rows] == ids
    for r in rows:
        want = take_frame(int(r["frame_id"]), names)
        if want.face:
            assert [float(r[n]) for n in names] == pytest.approx([want.features[n] for n in names])
