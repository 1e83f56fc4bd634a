"""Renderer throughput and the synthetic source's frame rate (benchmarks, not timed tests).

``make bench`` times them; ``make test`` runs each once. The synthetic source must sustain 30 fps at
640x480: its frames after the first pass through the loop are what the daemon reads."""

from __future__ import annotations

import itertools

import numpy as np

from facemocap.synth import SyntheticFace, render, sample_face


def test_bench_render_160(benchmark):
    """One random training render at 160x160 with a 90 px face (what render_dataset pays per image)."""
    rng = np.random.default_rng(0)
    params = itertools.cycle([sample_face(rng) for _ in range(16)])
    img, pts, _ = benchmark(lambda: render(next(params), 160, 160, face_px=90, rng=rng))
    assert img.shape == (160, 160, 3) and pts.shape == (68, 2)


def test_bench_synthetic_face_640x480(benchmark):
    sf = SyntheticFace(width=640, height=480, fps=30, seed=0, loop_seconds=0.5)
    sf.prerender()
    frames = itertools.count()
    image, truth = benchmark(lambda: sf.frame(next(frames)))
    assert image.shape == (480, 640, 3) and truth["landmarks"].shape == (68, 2)
