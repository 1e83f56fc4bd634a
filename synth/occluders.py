"""Things in front of (or behind) the face: glasses, hands (and what they hold), bars, distractor faces.
Labels are not changed by occluders (300-W labels occluded points where they are)."""

from __future__ import annotations

import cv2
import numpy as np

from .raster import light_terms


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
        if scene.glasses_dark:                      # sunglasses are larger and cover the brows' lower edge
            rx, ry = rx * 1.15, ry * 1.35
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
    if scene.glasses_dark:
        # Dark lenses pass little of the eye behind them and mirror the bright world above: a reflection
        # that fades from the lens's top to its bottom.
        tint = tint * (1.0 - scene.glasses_dark) * np.array([1.0, 0.95, 0.85], np.float32)
        rows = np.flatnonzero(lens.max(axis=1) > 0)
        if rows.size:
            ramp = np.clip((rows[-1] - np.arange(img.shape[0])) / max(rows[-1] - rows[0], 1), 0, 1)
            glare = glare + 0.25 * scene.glasses_dark * ramp[:, None, None].astype(np.float32) ** 2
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


# --- hands and the things they hold ------------------------------------------------------------------
# Drawn as lit 2D primitives in the image plane (capsules for fingers, palms and arms, a sphere for a
# microphone's head, a rounded slab for a phone), each shaded with the scene's own light the way
# raster.shade lights the head, so a hand is as bright as the face beside it and its fingers are round,
# with dark creases where they meet. Real hands at the face (AFW) rest a fist under the chin, lay
# fingers over the mouth or cheek, or hold a microphone or a phone; the forearm leads out of the frame.

HAND_POSES = ("open", "fist", "fingers", "microphone", "phone")
HAND_POSE_P = (0.25, 0.25, 0.2, 0.18, 0.12)
HAND_REGIONS = ((4, 13), (48, 68), (0, 17), (27, 36))    # landmark ranges: lower jaw, mouth, jaw, nose
HAND_REGION_P = (0.35, 0.3, 0.2, 0.15)


def _capsule(xx, yy, a, b, r, flat=1.0):
    """Coverage and camera-space normals of a round bar from a to b (pixels) of radius r; ``flat`` < 1
    flattens its cross-section (the back of a hand)."""
    ab = np.subtract(b, a, dtype=np.float32)
    t = np.clip(((xx - a[0]) * ab[0] + (yy - a[1]) * ab[1]) / max(float(ab @ ab), 1e-6), 0, 1)
    vx, vy = xx - (a[0] + t * ab[0]), yy - (a[1] + t * ab[1])
    d = np.hypot(vx, vy)
    alpha = np.clip(r - d + 0.5, 0, 1)
    s = np.clip(d / r, 0, 1) * flat / np.maximum(d, 1e-6)
    n = np.stack([vx * s, vy * s, -np.sqrt(np.clip(1 - (d / r * flat) ** 2, 0, 1))], -1)
    return alpha, n / np.linalg.norm(n, axis=-1, keepdims=True)


def _slab(xx, yy, c, half, angle, corner):
    """Coverage and normals of a rounded rectangle facing the camera (a phone), its rim rounded."""
    ca, sa = np.cos(angle), np.sin(angle)
    u, v = ca * (xx - c[0]) + sa * (yy - c[1]), -sa * (xx - c[0]) + ca * (yy - c[1])
    qx, qy = np.abs(u) - (half[0] - corner), np.abs(v) - (half[1] - corner)
    d = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0)) + np.minimum(np.maximum(qx, qy), 0) - corner
    alpha = np.clip(0.5 - d, 0, 1)
    rim = np.clip(1 + d / max(corner, 1.0), 0, 1)            # 0 inside, 1 at the edge
    gx, gy = np.sign(u) * (qx >= qy), np.sign(v) * (qy > qx)
    nx, ny = (ca * gx - sa * gy) * rim, (sa * gx + ca * gy) * rim
    n = np.stack([nx, ny, -np.sqrt(np.clip(1 - rim ** 2, 0.05, 1))], -1)
    return alpha, n / np.linalg.norm(n, axis=-1, keepdims=True)


def _lit(n, albedo, light, specular=0.05, shininess=12.0):
    """raster.shade's light model (raster.light_terms) on image-plane normals, seen along +z."""
    l = np.asarray(light.direction, np.float32)
    diffuse, sky, ndh = light_terms(n, l / np.linalg.norm(l), np.array([0, 0, -1], np.float32))
    spec = ndh ** shininess * specular
    occl = 0.55 + 0.45 * -n[..., 2]        # creases where round parts meet stay dark
    col = albedo * (light.ambient * sky[..., None] + light.color * diffuse[..., None]) * occl[..., None]
    return col + spec[..., None] * light.color


def _hand_pieces(pose, target, toward, size, rng):
    """The capsules of a hand whose fingers point along ``toward`` with their tips (or knuckles) at
    ``target``: [(a, b, radius, flatness)], back to front. Sizes from adult hands against a face
    ~140 mm wide: fingers ~16 mm thick and ~75 mm long, a palm ~85 mm wide."""
    side = np.array([-toward[1], toward[0]])
    fr = size * rng.uniform(0.055, 0.07)                 # finger radius
    fl = size * rng.uniform(0.45, 0.6)                   # finger length
    pw = fr * 4.2                                        # palm width
    arm = lambda wrist: (wrist, wrist - toward * size * 2.5, size * rng.uniform(0.17, 0.22), 0.8)
    pieces = []
    if pose in ("open", "fingers"):
        knuckles = target - toward * fl
        wrist = knuckles - toward * size * 0.55
        spread = np.radians(rng.uniform(0, 9))
        # "fingers": one to three stretched out to the target, the others curled into the palm.
        out = range(4) if pose == "open" else rng.choice(4, int(rng.integers(1, 4)), replace=False)
        pieces += [arm(wrist), (wrist, knuckles - toward * fr, pw / 2, 0.6)]
        for i in range(4):
            ang = (i - 1.5) * spread
            d = toward * np.cos(ang) + side * np.sin(ang)
            base = knuckles + side * (i - 1.5) * 2 * fr * 0.98
            length = fl * (0.8, 1.0, 0.95, 0.78)[i] * rng.uniform(0.9, 1.05) if i in out else fr * 0.8
            pieces.append((base, base + d * length, fr if i in out else fr * 1.05, 1.0))
        if rng.random() < 0.6:                           # the thumb, out to one side
            s = rng.choice([-1, 1])
            root = wrist + toward * size * 0.2 + side * s * pw * 0.45
            d = toward * 0.6 + side * s * 0.8
            pieces.append((root, root + d / np.linalg.norm(d) * fl * 0.75, fr * 1.1, 1.0))
    else:                                                # a fist: knuckles in a row at the target
        back = target - toward * fr * 2.2
        pieces += [arm(back - toward * size * 0.3), (back - toward * size * 0.25, back, pw / 2 * 1.05, 0.6)]
        for i in range(4):
            c = target - toward * fr * (0.6 + 0.3 * abs(i - 1.5)) + side * (i - 1.5) * 2 * fr * 0.95
            pieces.append((c - side * fr * 0.1, c + side * fr * 0.1, fr * 1.05, 1.0))
        s = rng.choice([-1, 1])
        tip = target + side * s * fr * 1.5 - toward * fr * 1.2
        pieces.append((tip - toward * fl * 0.5 + side * s * fr * 2, tip, fr * 1.15, 1.0))   # thumb
    return pieces


def draw_hand(img, pts, skin, rng, light, pose: str | None = None):
    """A hand at the face, lit like the face: an open hand or a few fingers over it, a fist at the
    chin, or a hand holding a microphone at the mouth or a phone at the cheek (one of HAND_POSES,
    drawn at random by default). Returns the image and the hand's coverage (0..1, with what it holds)."""
    out = img.copy()
    h, w = img.shape[:2]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    size = float(max(hi - lo))
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    pose = str(rng.choice(HAND_POSES, p=HAND_POSE_P)) if pose is None else pose
    # Arms come from below or the side far more often than from above.
    ang = np.radians(rng.uniform(-80, 80) + 90 if rng.random() < 0.8 else rng.uniform(0, 360))
    from_ = np.array([np.cos(ang), np.sin(ang)])         # image direction from the face to the wrist
    toward = -from_
    albedo = np.asarray(skin, np.float32) * rng.uniform(0.95, 1.2) * np.array([0.94, 0.97, 1.04], np.float32)
    layers, front = [], []                               # (alpha, colour), back to front; front: over the hand
    if pose == "microphone":                             # held at the mouth, the grip below it
        head = pts[rng.integers(48, 68)] + from_ * size * rng.uniform(0.1, 0.3)
        rad = size * rng.uniform(0.12, 0.18)
        handle_r = rad * rng.uniform(0.35, 0.5)
        metal = np.float32(rng.uniform(0.05, 0.45)) * rng.uniform(0.9, 1.1, 3).astype(np.float32)
        a, n = _capsule(xx, yy, head, head + from_ * size * 3, handle_r)
        layers.append((a, _lit(n, metal * rng.uniform(0.3, 1.0), light, 0.4, 30)))
        grip = head + from_ * rad * rng.uniform(2.0, 3.5)
        pieces = _hand_pieces("fist", grip, toward, size, rng) if rng.random() < 0.75 else []
        a, n = _capsule(xx, yy, head, head, rad)
        period = max(1.5, rad / 4)                         # the grille's mesh
        mesh = 0.6 + 0.4 * np.abs(np.sin(np.pi * xx / period) * np.sin(np.pi * yy / period))
        front.append((a, _lit(n, metal * mesh[..., None], light, 0.6, 20)))
    elif pose == "phone":                                # at the cheek or ear, fingers over its back
        j = int(rng.choice([rng.integers(0, 5), rng.integers(12, 17)]))
        centre = pts[j] + (pts[j] - pts[30]) * rng.uniform(-0.1, 0.2)
        half = (size * rng.uniform(0.13, 0.17), size * rng.uniform(0.27, 0.34))
        tilt = ang - np.pi / 2 + rng.uniform(-0.5, 0.5)
        a, n = _slab(xx, yy, centre, half, tilt, half[0] * 0.25)
        body = rng.choice([0.05, 0.2, 0.6]) * rng.uniform(0.7, 1.3, 3).astype(np.float32)
        layers.append((a, _lit(n, body, light, 0.5, 40)))
        edge = centre + from_ * half[1] * 0.2 + np.array([np.cos(tilt), np.sin(tilt)]) * half[0] * rng.choice([-1, 1])
        pieces = _hand_pieces("fingers", edge + toward * size * 0.15, toward, size, rng)
    else:
        # An open hand's fingertips, a few fingers' tips or a fist's knuckles at a landmark: under
        # the chin and over the mouth and cheeks most often.
        lo_, hi_ = HAND_REGIONS[rng.choice(len(HAND_REGIONS), p=HAND_REGION_P)]
        pieces = _hand_pieces(pose, pts[rng.integers(lo_, hi_)] + rng.normal(0, 0.05, 2) * size, toward, size, rng)
    grain = 1 + cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), 0.8) * 0.04
    for a_, b_, r, flat in pieces:
        a, n = _capsule(xx, yy, a_, b_, r, flat)
        layers.append((a, _lit(n, albedo * grain[..., None], light)))
    layers += front
    # A soft shadow on the face, cast away from the light.
    cover = np.max([a for a, _ in layers], axis=0)
    shadow = cv2.GaussianBlur(cover, (0, 0), max(1.0, size * 0.05))
    l = np.asarray(light.direction, np.float64)
    off = -l[:2] / max(np.linalg.norm(l), 1e-6) * size * 0.08
    shadow = cv2.warpAffine(shadow, np.float32([[1, 0, off[0]], [0, 1, off[1]]]), (w, h))
    out = out * (1 - 0.45 * shadow)[..., None]
    for a, col in layers:
        out = out * (1 - a[..., None]) + col * a[..., None]
    return out, cover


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
