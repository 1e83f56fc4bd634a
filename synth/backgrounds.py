"""Backgrounds (float32 BGR 0..1): procedural ones (plain, gradients, clutter, fractal noise, stripes)
and views of real face-free photos (``photo``, from a folder that ``tools/textures.py`` fills)."""

from __future__ import annotations

from pathlib import Path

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


# --- real photos ---------------------------------------------------------------------------------

PHOTO_SUFFIXES = (".png", ".jpg", ".jpeg")
PHOTO_MIN_WINDOW = 0.12    # the view's side, as a share of the photo's short side: from a close-up of
                           # one leaf or brick up to the whole photo


def photo_files(folder: str | Path) -> list[Path]:
    """The photos in ``folder``, sorted by name (so a seed picks the same one on every machine)."""
    paths = sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in PHOTO_SUFFIXES)
    if not paths:
        raise FileNotFoundError(f"no photos ({', '.join(PHOTO_SUFFIXES)}) in {folder} (see tools/textures.py)")
    return paths


def load_photos(folder: str | Path) -> tuple[tuple[np.ndarray, ...], ...]:
    """Every photo in ``folder`` (``photo_files``) as a pyramid of float32 BGR 0..1 images, each half
    the size of the one before, down to 64 px: ``view`` reads the finest level that needs no
    shrinking, so a large window shrunk into a small background is not aliased."""
    photos = []
    for p in photo_files(folder):
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"cannot read the photo {p}")
        levels = [img.astype(np.float32) / 255.0]
        while min(levels[-1].shape[:2]) >= 128:
            levels.append(cv2.pyrDown(levels[-1]))
        photos.append(tuple(levels))
    return tuple(photos)


def view(levels, w: int, h: int, window: float, center: tuple[float, float], angle: float = 0.0,
         mirror: bool = False) -> np.ndarray:
    """A w x h view of a photo (its pyramid ``levels``): the square ``window`` (side in photo pixels)
    around ``center`` (photo pixels), turned by ``angle`` degrees and mirrored, read from the finest
    level that needs no shrinking (so fine texture is averaged, not aliased); mirrored at the edges."""
    scale = max(w, h) / window                               # output pixels per photo pixel
    level = int(np.clip(np.ceil(-np.log2(scale) - 1e-9), 0, len(levels) - 1))
    src, scale = levels[level], scale * 2 ** level
    a = np.deg2rad(angle)
    rot = scale * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]) @ np.diag([-1.0 if mirror else 1.0, 1.0])
    c = np.asarray(center, np.float64) / 2 ** level
    m = np.hstack([rot, (np.array([w / 2, h / 2]) - rot @ c)[:, None]])
    return cv2.warpAffine(src, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)


def photo(w: int, h: int, rng: np.random.Generator, photos) -> np.ndarray:
    """A random view of one of ``photos`` (``load_photos``): a square window of PHOTO_MIN_WINDOW to 1x
    the photo's short side (log-uniform), turned by a quarter turn or any angle, mirrored or not,
    re-coloured (gray photos tinted), sometimes out of focus like a background behind a face."""
    levels = photos[int(rng.integers(len(photos)))]
    ph, pw = levels[0].shape[:2]
    window = min(ph, pw) * float(np.exp(rng.uniform(np.log(PHOTO_MIN_WINDOW), 0.0)))
    center = (rng.uniform(window / 2, pw - window / 2 + 1e-6), rng.uniform(window / 2, ph - window / 2 + 1e-6))
    angle = float(rng.uniform(0, 360)) if rng.random() < 0.3 else 90.0 * int(rng.integers(4))
    img = view(levels, w, h, window, center, angle, mirror=bool(rng.random() < 0.5))
    tint, gain = 0.4 + 0.8 * _color(rng), np.exp(rng.normal(0, 0.1, 3)).astype(np.float32)
    if np.ptp(img, axis=2).max() < 1e-3:                    # a gray photo: give it a colour
        img = img * tint
    mean = img.mean(axis=(0, 1))
    img = (img - mean) * float(np.exp(rng.normal(0, 0.3))) + mean * gain
    img = np.clip(img, 0, 1) ** float(np.exp(rng.normal(0, 0.25)))
    if rng.random() < 0.35:
        img = cv2.GaussianBlur(img, (0, 0), float(rng.uniform(0.5, 2.5)))
    return np.ascontiguousarray(img, np.float32)


def photo_backdrop(w: int, h: int, rng: np.random.Generator, photos, share: float) -> np.ndarray | None:
    """With probability ``share``, a ``photo`` view as a BGR uint8 image for ``scene.render``'s
    ``background``; else None (the render draws its procedural one). ``rng`` is the backdrop's own
    stream, so that the face's draws are the same with or without photos."""
    if rng.random() >= share:
        return None
    return np.clip(photo(w, h, rng, photos) * 255.0 + 0.5, 0, 255).astype(np.uint8)
