"""Fixtures for the pytest-benchmark suite (``make bench``; ``make test`` runs each once, untimed).

Inputs are made here, deterministically, so the benchmarks need neither a camera nor ../shared.
"""

from __future__ import annotations

import numpy as np
import pytest


def _arc(cx, cy, rx, ry, a0, a1, n):
    a = np.radians(np.linspace(a0, a1, n))
    return np.stack([cx + rx * np.cos(a), cy + ry * np.sin(a)], axis=1)


def schematic_face(cx: float = 320.0, cy: float = 250.0, s: float = 1.0) -> np.ndarray:
    """A plausible frontal 68-point face (iBUG 300-W order, image pixels, y down), ~160 px wide at s=1."""
    # arcs run from the image-left point over the top (y up is negative) and back underneath
    eye = lambda x: _arc(x, -35, 14, 6, 180, 540, 7)[:6]   # noqa: E731  corners at 0 and 3
    parts = [
        _arc(0, -30, 80, 100, 180, 0, 17),                               # 0-16 jaw, ear to ear via chin
        _arc(-42, -58, 26, 8, 180, 360, 5),                              # 17-21 right brow (image left)
        _arc(42, -58, 26, 8, 180, 360, 5),                               # 22-26 left brow
        np.stack([np.zeros(4), np.linspace(-38, -2, 4)], axis=1),        # 27-30 nose ridge
        np.stack([np.linspace(-16, 16, 5), [6, 9, 10, 9, 6]], axis=1),   # 31-35 nose base
        eye(-38), eye(38),                                               # 36-41, 42-47 eyes
        _arc(0, 38, 28, 12, 180, 540, 13)[:12],                          # 48-59 outer lips
        _arc(0, 38, 18, 4, 180, 540, 9)[:8],                             # 60-67 inner lips
    ]
    pts = np.concatenate(parts) * s + [cx, cy]
    assert pts.shape == (68, 2)
    return pts.astype(np.float32)


@pytest.fixture(scope="session")
def landmark_sequence() -> list[np.ndarray]:
    """120 frames of a face drifting slightly, with 0.5 px landmark noise (a tracker's jitter)."""
    rng = np.random.default_rng(7)
    base = schematic_face()
    return [(base + [3 * np.sin(i / 15), 2 * np.cos(i / 20)] + rng.normal(0, 0.5, base.shape)).astype(np.float32)
            for i in range(120)]


class Cycle:
    """Endless iteration over fixed inputs, so each benchmark round gets the next frame."""

    def __init__(self, items):
        self.items, self.i = list(items), 0

    def __call__(self):
        item = self.items[self.i % len(self.items)]
        self.i += 1
        return item


@pytest.fixture
def next_points(landmark_sequence) -> Cycle:
    return Cycle(landmark_sequence)
