"""Procedural backgrounds (float32 BGR 0..1): plain, gradients, clutter, fractal noise, stripes."""

from __future__ import annotations

import cv2
import numpy as np


def _color(rng):
    return rng.uniform(0.0, 1.0, 3).astype(np.float32) ** rng.uniform(0.6, 1.6)


def _fractal(rng, h, w, octaves=5):
    out = np.zeros((h, w), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        cells = 2 ** (o + 1)
        g = rng.uniform(-1, 1, (cells + 1, cells + 1)).astype(np.float32)
        out += amp * cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= rng.uniform(0.4, 0.7)
    return out / total


def plain(w, h, rng):
    return np.broadcast_to(_color(rng), (h, w, 3)).copy()


def gradient(w, h, rng):
    a, b = _color(rng), _color(rng)
    ang = rng.uniform(0, 2 * np.pi)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    t = (np.cos(ang) * xx / w + np.sin(ang) * yy / h)
    t = (t - t.min()) / max(t.max() - t.min(), 1e-6)
    img = a * (1 - t[..., None]) + b * t[..., None]
    return img + 0.08 * _fractal(rng, h, w, 3)[..., None]


def noise(w, h, rng):
    a, b = _color(rng), _color(rng)
    t = _fractal(rng, h, w, int(rng.integers(3, 7)))
    t = np.clip(0.5 + t * rng.uniform(0.8, 2.0), 0, 1)
    return a * (1 - t[..., None]) + b * t[..., None]


def stripes(w, h, rng):
    a, b = _color(rng), _color(rng)
    ang = rng.uniform(0, np.pi)
    period = rng.uniform(4, max(6, w / 3))
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    t = 0.5 + 0.5 * np.sin((np.cos(ang) * xx + np.sin(ang) * yy) * 2 * np.pi / period)
    if rng.random() < 0.5:
        t = (t > 0.5).astype(np.float32)
    return a * (1 - t[..., None]) + b * t[..., None]


def clutter(w, h, rng):
    img = (gradient if rng.random() < 0.5 else noise)(w, h, rng)
    s = max(w, h)
    for _ in range(int(rng.integers(4, 30))):
        c = tuple(float(v) for v in _color(rng))
        kind = rng.integers(4)
        p = rng.uniform(-0.1, 1.1, 2) * (w, h)
        size = s * rng.uniform(0.03, 0.5)
        if kind == 0:
            q = p + rng.uniform(-1, 1, 2) * size
            cv2.rectangle(img, tuple(int(v) for v in p), tuple(int(v) for v in q), c, -1, cv2.LINE_AA)
        elif kind == 1:
            cv2.ellipse(img, tuple(int(v) for v in p), (int(size / 2), int(size * rng.uniform(0.1, 0.6))),
                        float(rng.uniform(0, 180)), 0, 360, c, -1, cv2.LINE_AA)
        elif kind == 2:
            q = p + rng.uniform(-1, 1, 2) * size * 2
            cv2.line(img, tuple(int(v) for v in p), tuple(int(v) for v in q), c, int(rng.integers(1, max(2, s // 20))), cv2.LINE_AA)
        else:
            pts = (p + rng.uniform(-1, 1, (int(rng.integers(3, 7)), 2)) * size).astype(np.int32)
            cv2.fillPoly(img, [pts], c, cv2.LINE_AA)
    if rng.random() < 0.5:
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.5, 3.0))
    return img


KINDS = {"plain": plain, "gradient": gradient, "noise": noise, "stripes": stripes, "clutter": clutter}


def make(kind: str, w: int, h: int, rng: np.random.Generator) -> np.ndarray:
    if kind == "mixed":
        a = KINDS[str(rng.choice(list(KINDS)))](w, h, rng)
        b = KINDS[str(rng.choice(list(KINDS)))](w, h, rng)
        m = (_fractal(rng, h, w, 2) > rng.uniform(-0.3, 0.3)).astype(np.float32)
        m = cv2.GaussianBlur(m, (0, 0), 1.0)[..., None]
        return np.ascontiguousarray(a * m + b * (1 - m), np.float32)
    if kind not in KINDS:
        raise ValueError(f"unknown background kind {kind!r}; one of {sorted(KINDS) + ['mixed']}")
    return np.ascontiguousarray(KINDS[kind](w, h, rng), np.float32)
