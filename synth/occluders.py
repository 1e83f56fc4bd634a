"""Things in front of (or behind) the face: glasses, hand-like occluders, bars, distractor faces.
Labels are not changed by occluders (300-W labels occluded points where they are)."""

from __future__ import annotations

import cv2
import numpy as np


def _pt(p):
    return tuple(int(round(v * 4)) for v in p)      # 2 fractional bits for cv2's shift=2


def draw_glasses(img, head, e, cam, scene, light):
    """Rims around both eyes a little in front of the face, a bridge, and temple arms."""
    out = img.copy()
    col = tuple(float(c) for c in scene.glasses_color)
    rims = []
    for s in (-1, 1):
        c = head.eye_center[s]
        rx, ry = 0.24, 0.17 + 0.03 * (1 - scene.glasses_shape)
        t = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        n = 2 + 10 * scene.glasses_shape           # superellipse: round -> rectangular
        ct, st = np.cos(t), np.sin(t)
        x = c[0] + rx * np.sign(ct) * np.abs(ct) ** (2 / n)
        y = c[1] + 0.02 + ry * np.sign(st) * np.abs(st) ** (2 / n)
        z = c[2] - head.eye_re - 0.18 + 0.05 * (x - c[0]) * s
        rims.append(np.stack([x, y, z], -1))
    scale = cam.scale / max(cam.distance, 1e-6)
    thick = max(1, int(round(scale * 0.025)))
    lens = np.zeros(img.shape[:2], np.float32)
    for r in rims:
        p = cam.project(r)
        cv2.fillPoly(lens, [np.round(p * 4).astype(np.int32)], 1.0, cv2.LINE_AA, shift=2)
    tint = np.array([0.9, 0.95, 1.0], np.float32) * (0.85 + 0.1 * scene.glasses_shape)
    glare = 0.15 * max(0.0, float(light.direction[2] * -1))
    out = out * (1 - lens[..., None]) + (out * tint + glare) * lens[..., None]
    for r in rims:
        p = cam.project(r)
        cv2.polylines(out, [np.round(p * 4).astype(np.int32)], True, col, thick, cv2.LINE_AA, shift=2)
    # Bridge between the inner rims, and arms back to the ears (drawn only when in front of the head).
    a = rims[0][np.argmax(rims[0][:, 0])]
    b = rims[1][np.argmin(rims[1][:, 0])]
    mid = (a + b) / 2 + np.array([0, -0.03, -0.05])
    cv2.polylines(out, [np.round(cam.project(np.stack([a, mid, b])) * 4).astype(np.int32)], False, col, thick, cv2.LINE_AA, shift=2)
    cam_pos = cam.position
    for s, r in zip((-1, 1), rims):
        hinge = r[np.argmax(r[:, 0] * s)]
        ear = hinge + np.array([s * 0.08, 0.02, 0.9])
        facing_side = (cam_pos[0] - hinge[0]) * s > 0
        if facing_side:
            cv2.line(out, _pt(cam.project(hinge)), _pt(cam.project(ear)), col, thick, cv2.LINE_AA, shift=2)
    return out


def draw_hand(img, pts, skin, rng, light):
    """A hand-like shape (palm and fingers) over part of the face, in a skin tone and lit simply."""
    out = img.copy()
    h, w = img.shape[:2]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    size = float(max(hi - lo))
    target = pts[rng.integers(len(pts))]
    ang = rng.uniform(0, 2 * np.pi)
    direction = np.array([np.cos(ang), np.sin(ang)])
    palm_c = target + direction * size * rng.uniform(0.35, 0.7)
    mask = np.zeros((h, w), np.float32)
    pr = size * rng.uniform(0.22, 0.32)
    cv2.ellipse(mask, _pt(palm_c), (int(pr * 4), int(pr * 1.15 * 4)), float(np.degrees(ang)), 0, 360, 1.0, -1, cv2.LINE_AA, shift=2)
    perp = np.array([-direction[1], direction[0]])
    n_f = int(rng.integers(2, 6))
    for i in range(n_f):
        off = (i - (n_f - 1) / 2) * pr * 0.5
        base = palm_c + perp * off - direction * pr * 0.6
        tip = base - direction * size * rng.uniform(0.3, 0.55) + perp * rng.normal(0, 0.05) * size
        cv2.line(mask, _pt(base), _pt(tip), 1.0, max(2, int(pr * 0.55)), cv2.LINE_AA, shift=2)
    # Rounded shading: brighter along each finger's and the palm's middle (distance to the edge),
    # lit from the scene's light side, with a little skin texture.
    inside = (mask > 0.5).astype(np.uint8)
    dist = cv2.distanceTransform(inside, cv2.DIST_L2, 3)
    depth = np.clip(dist / max(1.0, pr * 0.35), 0, 1)
    round_ = np.sqrt(1 - (1 - depth) ** 2)
    lx, ly = float(light.direction[0]), float(light.direction[1])
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    side = ((xx - palm_c[0]) * lx + (yy - palm_c[1]) * ly) / max(size, 1.0)
    tone = (0.7 + 0.5 * round_ + 0.25 * np.clip(side, -1, 1)) * rng.uniform(0.85, 1.15)
    grain = cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), 0.8) * 0.04
    col = np.asarray(skin, np.float32) * rng.uniform(0.9, 1.08, 3).astype(np.float32) * (tone + grain)[..., None]
    shadow = cv2.GaussianBlur(mask, (0, 0), max(1.0, size * 0.05))
    off = int(size * 0.05)
    out *= (1 - 0.4 * np.roll(shadow, (off, off), axis=(0, 1)))[..., None]
    return out * (1 - mask[..., None]) + col * mask[..., None]


def draw_bars(img, pts, n, rng):
    """Bars, poles or blobs crossing the face (microphones, fingers, straps)."""
    out = img.copy()
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    size = float(max(hi - lo))
    for _ in range(n):
        a = pts[rng.integers(len(pts))] + rng.normal(0, 0.2, 2) * size
        ang = rng.uniform(0, np.pi)
        d = np.array([np.cos(ang), np.sin(ang)]) * size * 2
        col = tuple(float(c) for c in rng.uniform(0, 1, 3))
        cv2.line(out, _pt(a - d), _pt(a + d), col, max(1, int(size * rng.uniform(0.04, 0.15))), cv2.LINE_AA, shift=2)
    return out


def add_distractors(bg, n, rng, exclude):
    """Paste n smaller rendered faces into the background (away from the main face's box)."""
    from .scene import render, sample_face, replace   # late import: scene imports this module
    h, w = bg.shape[:2]
    out = bg.copy()
    for _ in range(n):
        p = sample_face(rng)
        p = replace(p, scene=replace(p.scene, distractors=0, glasses=False, hand=False, bars=0, body=False))
        fp = float(rng.uniform(0.2, 0.5) * min(w, h))
        c = (float(rng.uniform(0, w)), float(rng.uniform(0, h)))
        size = max(8, int(fp * 2))
        # Background faces are out of focus: render at half resolution (a quarter of the cost) and
        # enlarge.
        half = max(8, size // 2)
        tile_bg = np.clip(cv2.getRectSubPix(out, (size, size), c) * 255, 0, 255).astype(np.uint8)
        small_bg = cv2.resize(tile_bg, (half, half), interpolation=cv2.INTER_AREA)
        img, _, _ = render(p, half, half, face_px=max(2.0, fp * half / size), rng=rng, background=small_bg)
        img = cv2.resize(img, (size, size), interpolation=cv2.INTER_LINEAR)
        x0, y0 = int(round(c[0] - size / 2)), int(round(c[1] - size / 2))
        xs0, ys0 = max(0, x0), max(0, y0)
        xs1, ys1 = min(w, x0 + size), min(h, y0 + size)
        if xs1 > xs0 and ys1 > ys0:
            # A soft round window: no square edge where the tile's background meets the scene's.
            yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
            r = np.hypot(xx - size / 2, yy - size / 2) / (size / 2)
            a = np.clip((1.0 - r) / 0.25, 0, 1)[ys0 - y0:ys1 - y0, xs0 - x0:xs1 - x0, None]
            tile = img[ys0 - y0:ys1 - y0, xs0 - x0:xs1 - x0].astype(np.float32) / 255.0
            out[ys0:ys1, xs0:xs1] = tile * a + out[ys0:ys1, xs0:xs1] * (1 - a)
    return out


def draw_lookalike(img, center, size, skin, rng):
    """A face-sized thing that is not a face, on a uint8 BGR image: a lit, textured oval (often in a
    skin tone) with a few random dark or bright spots, or the rings of a lens. Real photos are full
    of these (ears, toys, cameras), and the model was sure of some of them (docs/model.md, "What the
    errors say"); the spots go anywhere, never in a face's layout."""
    from .backgrounds import _color, _fractal    # procedural colour and texture, as the backgrounds use
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    ang = rng.uniform(0, np.pi)
    ca, sa = np.cos(ang), np.sin(ang)
    dx, dy = xx - center[0], yy - center[1]
    u, v = ca * dx + sa * dy, -sa * dx + ca * dy
    ax, ay = size / 2, size / 2 * rng.uniform(0.7, 1.35)
    r = np.hypot(u / ax, v / ay)
    alpha = np.clip((1.0 - r) / rng.uniform(0.05, 0.3), 0, 1)
    base = np.asarray(skin, np.float32) * rng.uniform(0.6, 1.2) if rng.random() < 0.5 else _color(rng)
    light = rng.uniform(0, 2 * np.pi)
    shade = 0.85 + rng.uniform(0.1, 0.8) * (np.cos(light) * u / ax + np.sin(light) * v / ay) * 0.5
    tex = 1 + rng.uniform(0.1, 0.7) * _fractal(rng, h, w, 5)
    col = base * (shade * tex)[..., None]
    if rng.random() < 0.3:       # a lens: dark concentric rings
        ring = 0.5 + 0.5 * np.cos(r * rng.uniform(8, 20))
        col *= (1 - rng.uniform(0.3, 0.8) * ring * (r < 0.8))[..., None]
    for _ in range(int(rng.integers(0, 4))):
        t, rad = rng.uniform(0, 2 * np.pi), rng.uniform(0, 0.7)
        sx, sy = rad * ax * np.cos(t), rad * ay * np.sin(t)
        spot_r = size * rng.uniform(0.04, 0.14)
        spot = np.exp(-((u - sx) ** 2 + (v - sy) ** 2) / (2 * spot_r ** 2))
        col = col * (1 - spot[..., None]) + (_color(rng) * rng.uniform(0.1, 1.0)) * spot[..., None]
    out = img.astype(np.float32) / 255.0
    out = col * alpha[..., None] + out * (1 - alpha[..., None])
    return np.clip(out * 255.0 + 0.5, 0, 255).astype(np.uint8)
