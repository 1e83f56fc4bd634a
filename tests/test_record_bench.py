"""Benchmarks (pytest-benchmark; `make test` runs each once untimed): recording a frame, reading it back.

    .venv/bin/python -m pytest tests/test_record_bench.py --benchmark-only
"""

from __future__ import annotations

import numpy as np

from facemocap.protocol.frame import Frame, Pose
from facemocap.protocol.recording import RecordingDecoder, RecordingEncoder, RecordingHeader

NAMES = [f"feature{k}" for k in range(24)]


def typical_frame() -> Frame:
    rng = np.random.default_rng(0)
    return Frame(frame_id=1, t_capture_ns=10**9, t_processed_ns=10**9 + 3, t_published_ns=10**9 + 4, face=True,
                 image_size=(640, 480), box=(1.0, 2.0, 3.0, 4.0), face_confidence=0.9,
                 landmarks=(rng.random((68, 2)) * 400).astype(np.float32), confidence=np.ones(68, np.float32),
                 pose=Pose(np.array([3.1, 0.0, 0.0]), (0.0, 1.0, 0.0, 0.0), (1.0, 2.0, 3.0), np.zeros(3), 0.5),
                 features={n: 0.5 for n in NAMES}, timings_ms={"detect": 0.1, "landmarks": 1.0})


def test_bench_record_one_frame(benchmark):
    enc = RecordingEncoder(RecordingHeader(NAMES, ["detect", "landmarks"]))
    f = typical_frame()
    data = benchmark(enc.frame, f)
    assert 500 < len(data) < 2000


def test_bench_read_one_frame(benchmark):
    enc = RecordingEncoder(RecordingHeader(NAMES, ["detect", "landmarks"]))
    record = enc.frame(typical_frame())
    dec = RecordingDecoder()
    dec.feed(enc.start())
    events = benchmark(dec.feed, record)
    assert len(events) == 1 and events[0].frame_id == 1
