"""Benchmarks (pytest-benchmark; `make test` runs each once untimed): the viewers' per-frame work.

    .venv/bin/python -m pytest tests/test_view_bench.py --benchmark-only
"""

from __future__ import annotations

import io

import numpy as np
from rich.console import Console

from facemocap.client.overlay import draw_overlay
from facemocap.client.terminal_view import StreamStats, render_dashboard
from facemocap.client.web_view import WebView
from facemocap.protocol.frame import Frame, Pose

NAMES = ["eyeBlinkLeft", "eyeBlinkRight", "leftEyeWid", "rightEyeWid", "jawOpen", "mouthWid", "mouthLen",
         "mouthSmileLeft", "mouthSmileRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
         "browDownLeft", "browDownRight", "mouthPucker", "mouthFunnel", "eyeWideLeft", "eyeWideRight",
         "earLeft", "earRight"]


def typical_frame() -> Frame:
    pts = np.stack([np.linspace(220, 420, 68), 240 + 60 * np.sin(np.linspace(0, 6, 68))], 1).astype(np.float32)
    return Frame(frame_id=1, t_capture_ns=10**9, face=True, image_size=(640, 480), box=(200.0, 150.0, 440.0, 330.0),
                 landmarks=pts, confidence=np.ones(68, np.float32),
                 pose=Pose(np.array([3.1, 0.1, 0.0]), (0.0, 1.0, 0.0, 0.0), (5.0, 2.0, 1.0), np.zeros(3), 0.5),
                 features={n: 0.4 for n in NAMES}, events=["blink"])


def test_bench_draw_overlay_640x480(benchmark):
    img = np.zeros((480, 640, 3), np.uint8)
    f = typical_frame()
    benchmark(draw_overlay, img, f)
    assert img.any()


def test_bench_terminal_dashboard_redraw(benchmark):
    s = StreamStats(state="connected")
    s.update(typical_frame())
    console = Console(file=io.StringIO(), width=118, force_terminal=True)
    benchmark(lambda: console.print(render_dashboard(s)))
    assert "jawOpen" in console.file.getvalue()


def test_bench_web_view_update(benchmark):
    with WebView(port=0) as view:
        f = typical_frame()
        f.t_received_ns = 10**9 + 5
        benchmark(view.update, f)
        assert view.snapshot(0, 0)["frame"]["frame_id"] == 1
