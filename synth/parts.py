"""Surface samples of every part of the head: skin/hair (with its painted texture), eyeballs, mouth
interior, ears, neck and torso. Each part returns `raster.Samples` in head coordinates."""

from __future__ import annotations

import cv2
import numpy as np

from .head import HINGE, JAW_MAX_ANGLE, Expression, HeadShape, rotate_jaw, smoothstep
from .raster import Samples


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def _flat_samples(p, n, col, gloss: float, keep=None) -> Samples:
    """Samples of a part given as grids (..., 3) of points, normals and colours, all one gloss; ``keep``
    (a mask over the grid, or over the flattened grid) selects the samples that stay."""
    p, n, col = p.reshape(-1, 3), n.reshape(-1, 3), col.reshape(-1, 3)
    if keep is not None:
        keep = np.ravel(keep)
        p, n, col = p[keep], n[keep], col[keep]
    return Samples(p.astype(np.float32), n.astype(np.float32), np.ascontiguousarray(col, np.float32),
                   np.full(len(p), gloss, np.float32))


def _grid_normals(p):
    """Outward normals of a (rows, cols, 3) grid with rows going down (y) and cols going right (theta)."""
    dr = np.gradient(p, axis=0)
    dc = np.gradient(p, axis=1)
    return _unit(np.cross(dr, dc))


def _noise(rng, shape, cells, smooth=True):
    """Smooth value noise in [-1, 1] at roughly `cells` features across the larger side."""
    h, w = shape
    gh = max(2, int(round(cells * h / max(h, w))) + 1)
    gw = max(2, int(round(cells * w / max(h, w))) + 1)
    g = rng.uniform(-1, 1, (gh, gw)).astype(np.float32)
    return cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC if smooth else cv2.INTER_LINEAR)


_BANK: dict[str, np.ndarray] = {}
_BANK_SIZE = 1024


def _bank(name: str, shape, rng) -> np.ndarray:
    """A random window of a fixed noise texture (made once per process, seeded): per-render noise
    without generating a fresh field every time. 'pores' is fine blurred noise, 'grain' white noise,
    'strands' noise stretched along the rows (hair running down the head), 'uniform' in [0, 1)."""
    if name not in _BANK:
        g = np.random.default_rng(1234 + len(name))
        n = g.standard_normal((_BANK_SIZE, _BANK_SIZE)).astype(np.float32)
        if name == "pores":
            n = cv2.GaussianBlur(n, (0, 0), 0.8, borderType=cv2.BORDER_REFLECT)
        elif name == "strands":
            n = cv2.GaussianBlur(n, (0, 0), sigmaX=0.6, sigmaY=4.0, borderType=cv2.BORDER_REFLECT)
        elif name == "uniform":
            n = g.random((_BANK_SIZE, _BANK_SIZE), dtype=np.float32)
        if name != "uniform":
            n /= n.std()
        _BANK[name] = n
    tex = _BANK[name]
    h, w = shape
    if h > _BANK_SIZE or w > _BANK_SIZE:
        tex = np.pad(tex, ((0, max(0, h - _BANK_SIZE)), (0, max(0, w - _BANK_SIZE))), mode="wrap")
    r0 = int(rng.integers(0, tex.shape[0] - h + 1))
    c0 = int(rng.integers(0, tex.shape[1] - w + 1))
    return tex[r0:r0 + h, c0:c0 + w]


def _blend(tex, sel, color, amount):
    """tex[sel] = lerp(tex[sel], color, amount) where amount is an array over sel."""
    a = np.clip(amount, 0, 1)[..., None]
    tex[sel] = tex[sel] * (1 - a) + np.asarray(color, np.float32) * a


def hairline(look, theta_deg):
    """Chart y of the hairline at longitude theta (degrees)."""
    yf, rec = look.hairline, look.hair_recess
    at = np.abs(theta_deg)
    return np.interp(at, [0, 25, 45, 65, 80, 92, 100, 115, 135, 180],
                     [yf, yf - 0.02, yf - rec, yf - rec + 0.12, -0.05, 0.28 * look.sideburns, -0.02, -0.08,
                      0.55, 0.78])


UPSAMPLE = 2          # fine samples per coarse grid step (geometry and texture live on the coarse grid)


def _upsample(a, shape):
    """Bilinear resize of a (rows, cols[, c]) float32 grid to `shape` (rows, cols)."""
    return cv2.resize(np.ascontiguousarray(a, np.float32), (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)


def _alpha_by_arc_length(head: HeadShape, step: float):
    """Section angles spaced evenly along the longest meridian (so that no band of rows is sparse),
    and the largest arc length per radian of theta over all sections."""
    a = np.linspace(0.0, np.pi, 720)
    y = head.y_of_alpha(a)
    w, zc, d = head.sections(y, np.sin(a))
    seg = np.zeros(len(a) - 1)
    for t in np.radians([0, 30, 60, 90, 120, 150, 180]):
        p = np.stack([w * np.sin(t), y, zc - d * np.cos(t)], -1)
        seg = np.maximum(seg, np.linalg.norm(np.diff(p, axis=0), axis=1))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = int(np.ceil(s[-1] * 1.1 / step)) + 1       # 1.1: the facial relief lengthens the front meridian
    return np.interp(np.linspace(0.0, s[-1], n), s, a), float(np.max(np.maximum(w, d)))


def _sloped(mask: np.ndarray, thickness: float, cell: float, lo: float, hi: float) -> np.ndarray:
    """Where a shell of ``thickness`` stands on ``mask`` (a grid of ``cell`` U): the mask blurred over
    about the shell's own thickness, then ramped from ``lo`` to ``hi``, so the shell's edge is a slope
    (a wall of that height splats into stripes)."""
    sigma = max(0.5 * thickness / cell, 0.5)
    return smoothstep(lo, hi, cv2.GaussianBlur(mask, (0, 0), sigma, sigma, borderType=cv2.BORDER_REPLICATE))


def head_samples(head: HeadShape, e: Expression, look, theta_c: float, spacing: float, rng,
                 cam_pos: np.ndarray, project=None, size: tuple[int, int] | None = None) -> list[Samples]:
    """Skin and hair of the head as an (alpha, theta) grid around the visible longitude theta_c.

    Geometry, expression and texture are computed on a grid twice as coarse as the splat needs and
    upsampled bilinearly (the surface is smooth there); only the sharp things (the lip slit, the
    eye apertures, back faces) are decided at the fine resolution."""
    half_range = np.radians(112)
    coarse = UPSAMPLE * spacing
    alpha, girth = _alpha_by_arc_length(head, coarse)
    n_alpha = len(alpha)
    n_theta = int(np.ceil(2 * half_range * girth * 1.05 / coarse))
    theta = theta_c + np.linspace(-half_range, half_range, n_theta)
    y_rows = head.y_of_alpha(alpha)
    env = np.sin(alpha)
    w, zc, d = head.sections(y_rows, env)
    st, ct = np.sin(theta)[None, :], np.cos(theta)[None, :]
    x = w[:, None] * st
    y = np.broadcast_to(y_rows[:, None], x.shape).copy()
    z = zc[:, None] - d[:, None] * ct
    # Facial relief and lids on the front block only.
    rows = np.flatnonzero((y_rows > -0.9) & (y_rows < head.y_bottom + 0.01))
    cols = np.flatnonzero(ct[0] > 0.25)
    if len(rows) and len(cols):
        blk = np.s_[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]
        xb, yb = x[blk], y[blk]
        front = smoothstep(0.25, 0.6, np.broadcast_to(ct, x.shape)[blk])
        zb = z[blk] - head.relief(xb, yb) * front
        sel = (np.abs(np.abs(xb) - head.eye_cx) < 0.2) & (np.abs(yb) < 0.2)
        zb[sel] = head.eye_wrap(xb[sel], yb[sel], zb[sel])
        z[blk] = zb
    p = np.stack([x, y, z], axis=-1)
    wj = head.jaw_weight(x, y)
    p = head.deform(p, x, y, e, wj)
    # Hair volume over the scalp.
    theta_deg = np.degrees(np.arctan2(np.sin(theta), np.cos(theta)))
    hl = hairline(look, theta_deg)[None, :]
    hair = smoothstep(hl + 0.03, hl - 0.05, y)
    if look.hair_style == "bald":
        hair = hair * (np.abs(theta_deg) > 75)[None, :] * smoothstep(-0.9, -0.5, y)
    if look.hair_volume > 0:
        # The shell rises over a distance about its own thickness inside the hairline, so its edge is
        # a slope (a wall of that height splats into stripes), and thins towards the nape.
        inside = _sloped(hair.astype(np.float32), look.hair_volume, coarse, 0.5, 1.0)
        thick = look.hair_volume * inside * (1 - 0.5 * smoothstep(0.2, 0.9, y))
        radial = np.stack([p[..., 0], -0.35 * smoothstep(0.0, -1.2, y), p[..., 2] - zc[:, None]], axis=-1)
        p = p + thick[..., None] * _unit(radial)
    if look.beard_volume > 0 and look.facial_hair in ("beard", "goatee"):
        # A full beard stands off the skin of the jaw and chin, outward and under the chin downward, so
        # the face's outline is the beard's; the jaw points stay on the skin (landmarks_3d ignores it),
        # as 300-W annotators trace the jaw under a beard. Its edge is a slope like the scalp hair's.
        thick = look.beard_volume * _sloped(facial_hair(head, look, x, y, below_mouth=True), look.beard_volume, coarse, 0.3, 0.8)
        radial = np.stack([p[..., 0], 0.8 * smoothstep(head.mouth_y, head.y_bottom, y), p[..., 2] - zc[:, None]], axis=-1)
        p = p + thick[..., None] * _unit(radial)
    normals = _grid_normals(p)
    albedo, gloss = paint_head(head, e, look, x, y, theta_deg, hair, rng)

    # Only the part of the grid that faces the camera (with a margin) goes up to the splat resolution.
    facing = np.einsum("ijk,ijk->ij", normals, cam_pos - p) > 0
    if project is not None:
        # Only what lands in the image (a face larger than the image, or placed off its edge).
        uv = project(p.reshape(-1, 3)).reshape(p.shape[:2] + (2,))
        m = 3.0 * UPSAMPLE
        facing &= (uv[..., 0] > -m) & (uv[..., 0] < size[0] + m) & (uv[..., 1] > -m) & (uv[..., 1] < size[1] + m)
    rr, cc = np.flatnonzero(facing.any(axis=1)), np.flatnonzero(facing.any(axis=0))
    if not len(rr):
        return []
    r0, r1 = max(rr[0] - 1, 0), min(rr[-1] + 2, n_alpha)
    c0, c1 = max(cc[0] - 1, 0), min(cc[-1] + 2, n_theta)
    crop = np.s_[r0:r1, c0:c1]
    p, normals, albedo, x, wj, gloss, facing = (a[crop] for a in (p, normals, albedo, x, wj, gloss, facing))
    maps = np.ascontiguousarray(np.concatenate([normals, albedo, gloss[..., None]], -1), np.float32)
    y_rows = y_rows[r0:r1]
    girth = np.maximum(w, d)[r0:r1] / np.maximum(w, d).max()   # arc length per radian of theta, per row
    n_alpha, n_theta = r1 - r0, c1 - c0
    # Facing cells, grown by one so that the silhouette is not cut.
    facing = cv2.dilate(facing.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    out = [_fine_samples(head, e, p, x, wj, y_rows, girth, facing, maps, UPSAMPLE)]
    out.append(_stretch_patch(head, e, p, x, wj, y_rows, facing, maps, spacing))
    return [o for o in out if o is not None]


def _fine_samples(head, e, p, x, wj, y_rows, girth, facing, maps, factor):
    """Upsample a coarse block by `factor`, drop what must not be drawn (lip slit, eye apertures,
    back faces), and return the samples with their positions in the coarse attribute map."""
    rows_c, cols_c = x.shape
    fine = (factor * rows_c, factor * cols_c)
    pf = _upsample(p, fine)
    xw = _upsample(np.stack([x, wj], -1), fine)
    xf, wf = xw[..., 0], xw[..., 1]
    src = (np.arange(fine[0]) + 0.5) / factor - 0.5
    yr = np.interp(src, np.arange(rows_c), y_rows).astype(np.float32)
    keep = np.repeat(np.repeat(facing, factor, axis=0), factor, axis=1)
    if girth is not None:
        # Rows near the crown are shorter: thin their columns so the density stays even.
        k = np.clip(np.floor(0.9 / np.maximum(np.interp(src, np.arange(rows_c), girth), 1e-3)), 1, 16).astype(np.int32)
        keep &= (np.arange(fine[1])[None, :] % k[:, None]) == 0
    # Lip slit: samples interpolated across the opening belong to neither lip.
    if e.jaw_open > 0 or e.lip_part > 0:
        r = np.flatnonzero(np.abs(yr - head.mouth_y) < 0.08)
        if len(r):
            b = np.s_[r[0]:r[-1] + 1]
            keep[b] &= ~((np.abs(xf[b]) < head.mouth_xs) & (wf[b] > 0.02) & (wf[b] < 0.98))
    # Eye apertures: no skin between the lids.
    r = np.flatnonzero(np.abs(yr) < 0.2)
    if len(r):
        b = np.s_[r[0]:r[-1] + 1]
        xb, kb = xf[b], keep[b]
        yb = np.broadcast_to(yr[b][:, None], xb.shape)
        for s, openness in ((-1, e.eye_open_left), (1, e.eye_open_right)):
            t = head.eye_t(s, xb)
            inside = (t > 0) & (t < 1)
            if np.any(inside):
                up, lo = head.lids(s, t[inside], openness, e.lid_raise)
                yi = yb[inside]
                kb[inside] &= ~((yi > up) & (yi < lo))
        keep[b] = kb
    idx = np.flatnonzero(keep.ravel())
    if not len(idx):
        return None
    r, c = np.divmod(idx, fine[1])
    coords = np.stack([(c + 0.5) / factor - 0.5, (r + 0.5) / factor - 0.5], -1).astype(np.float32)
    return Samples(pf.reshape(-1, 3)[idx], maps=maps, coords=coords)


def _stretch_patch(head, e, p, x, wj, y_rows, facing, maps, spacing):
    """Where the expression or the relief stretched the coarse grid (the cheeks beside an open
    mouth, the sides of the nose), two fine samples per coarse step are not enough: resample the
    stretched cells as densely as they need (up to 5 per step), so that the skin stays closed."""
    dr = np.linalg.norm(np.diff(p, axis=0), axis=-1)
    dc = np.linalg.norm(np.diff(p, axis=1), axis=-1)
    step = np.zeros(x.shape)
    step[:-1] = dr
    step[1:] = np.maximum(step[1:], dr)
    step[:, :-1] = np.maximum(step[:, :-1], dc)
    step[:, 1:] = np.maximum(step[:, 1:], dc)
    need = (step > 1.1 * UPSAMPLE * spacing) & facing
    if not need.any():
        return None
    rows, cols = np.flatnonzero(need.any(axis=1)), np.flatnonzero(need.any(axis=0))
    blk = np.s_[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]
    factor = int(np.clip(np.ceil(step[need].max() / spacing), UPSAMPLE + 1, 2 * UPSAMPLE + 1))
    s = _fine_samples(head, e, p[blk], x[blk], wj[blk], y_rows[rows[0]:rows[-1] + 1], None, need[blk], maps, factor)
    if s is not None:
        s.coords += np.array([cols[0], rows[0]], np.float32)
    return s


def facial_hair(head: HeadShape, look, x, y, below_mouth: bool = False) -> np.ndarray:
    """Where the face's facial hair grows (0..1) at chart points; none on the lips. ``below_mouth``: only
    the part under the mouth (jaw, chin), the part that a full beard's volume stands on."""
    ax = np.abs(x)
    fh = np.zeros(np.shape(x), np.float32)
    jawline = smoothstep(0.35, 0.65, y) * (ax < 0.95)
    if look.facial_hair in ("stubble", "beard"):
        cheeks = smoothstep(0.2, 0.55, y) * smoothstep(0.05, 0.25, ax + (y - 0.3))
        fh = np.maximum(fh, jawline * cheeks)
    if look.facial_hair in ("moustache", "beard") and not below_mouth:
        must = np.exp(-((x / 0.3) ** 2 + ((y - (head.mouth_y - 0.13)) / 0.05) ** 2))
        fh = np.maximum(fh, must)
    if look.facial_hair == "goatee":
        fh = np.maximum(fh, np.exp(-((x / 0.2) ** 2 + ((y - (head.mouth_y + 0.35)) / 0.15) ** 2)))
    up, lo = head.lip_outer(np.clip(x, -head.mouth_xc, head.mouth_xc))
    fh[(y > up - 0.01) & (y < lo + 0.01) & (ax < head.mouth_xc)] = 0
    if below_mouth:
        fh *= smoothstep(head.mouth_y + 0.05, head.mouth_y + 0.2, y) + smoothstep(0.12, 0.3, ax - head.mouth_xc)
        fh = np.minimum(fh, 1.0)
    return fh


def paint_head(head: HeadShape, e: Expression, look, x, y, theta_deg, hair, rng):
    """Albedo (BGR 0..1) and gloss of the head grid, painted in chart coordinates."""
    shape = x.shape
    skin = np.asarray(look.skin, np.float32)
    tex = np.empty(shape + (3,), np.float32)
    tex[:] = skin
    # Low-frequency blotches and fine pores.
    low = _noise(rng, shape, 10) * 0.06 * look.skin_detail
    fine = _bank("pores", shape, rng) * 0.04 * look.skin_detail
    tex *= (1 + low + fine)[..., None]
    if look.freckles > 0:
        spots = (_bank("uniform", shape, rng) < 0.004 * look.freckles).astype(np.float32)
        spots = cv2.GaussianBlur(spots, (0, 0), 1.0) * 3
        face = np.exp(-((x / 0.5) ** 2 + ((y - 0.35) / 0.35) ** 2))
        tex *= (1 - 0.35 * np.clip(spots * face, 0, 1))[..., None]
    ax = np.abs(x)
    front = np.abs(theta_deg)[None, :] < 80
    red = np.array([0.80, 0.82, 1.0], np.float32)       # BGR multiplier toward red
    flush = look.flush * (np.exp(-(((ax - 0.45) / 0.17) ** 2 + ((y - 0.45) / 0.15) ** 2))
                          + 0.7 * np.exp(-((x / 0.08) ** 2 + ((y - 0.42) / 0.12) ** 2))) * front
    tex *= (1 + flush[..., None] * (red - 1))
    # Darker skin around the eyes and in the sockets (makeup or shadow).
    around = np.exp(-(((ax - head.eye_cx) / 0.16) ** 2 + ((y + 0.02) / 0.09) ** 2)) * front
    tex *= (1 - look.eye_shadow * around)[..., None]
    # Lips.
    m = (ax < head.mouth_xc * 1.1) & (y > head.mouth_y - 0.15) & (y < head.mouth_y + 0.2) & front
    if np.any(m):
        xm, ym = x[m], y[m]
        up, lo = head.lip_outer(np.clip(xm, -head.mouth_xc, head.mouth_xc))
        edge = 0.012
        inside = np.minimum(ym - up, lo - ym) / edge
        inside = np.minimum(inside, (head.mouth_xc - np.abs(xm)) / edge)
        amt = np.clip(0.5 + 0.5 * inside, 0, 1) * look.lip_strength
        _blend(tex, m, look.lip_color, amt)
        # The slit itself is a little darker (shadow between the lips).
        slit = np.exp(-((ym - head.slit_y(np.clip(xm, -head.mouth_xs, head.mouth_xs))) / 0.008) ** 2) * (np.abs(xm) < head.mouth_xs * 1.05)
        tex[m] *= (1 - 0.45 * slit)[..., None]
    # Brows on their upper edge.
    for s in (-1, 1):
        lo_x, hi_x = sorted((head.brow_x(s, 0.0), head.brow_x(s, 1.0)))
        b = (x > lo_x - 0.05) & (x < hi_x + 0.05) & (y > -0.55) & (y < 0.0)
        if not np.any(b):
            continue
        xb, yb = x[b], y[b]
        t = (xb - head.brow_x(s, 0.0)) / (head.brow_x(s, 1.0) - head.brow_x(s, 0.0))
        top = head.brow_upper(s, t)
        thick = head.brow_thickness(np.clip(t, 0, 1))
        edge = 0.01
        inside = np.minimum((yb - top) / edge, (top + thick - yb) / (2 * edge))
        inside = np.minimum(inside, np.minimum(t, 1 - t) * 0.5 / edge)
        strands = 0.75 + 0.25 * np.sin(xb * 260 + yb * 90 * s)
        amt = np.clip(0.5 + 0.5 * inside, 0, 1) * look.brow_density * strands
        _blend(tex, b, look.brow_color, amt)
    # Lash lines and lid creases (follow the lids' current opening).
    for s, openness in ((-1, e.eye_open_left), (1, e.eye_open_right)):
        t = head.eye_t(s, x)
        near = (t > -0.05) & (t < 1.05) & (np.abs(y) < 0.25)
        if not np.any(near):
            continue
        tn = np.clip(t[near], 0, 1)
        up, lo = head.lids(s, tn, openness, e.lid_raise)
        yn = y[near]
        # A shut eye's upper lashes hang down over the lower lid as one thick dark fringe, and the lid skin
        # above is stretched smooth, its crease high and faint (d3's closures, session 30). Renders before
        # drew a thin lash line under a crease, a lit band between them that reads as a narrow open eye.
        shut = 1.0 - smoothstep(0.0, 0.35, openness)
        lash_sd = 0.007 + 0.004 * look.lashes
        d = yn - (up - 0.006 * (1 - shut))
        bump = head._lid_bump(tn)
        hang = shut * (1.5 + 1.2 * look.lashes) * bump ** 0.5    # longest mid-lid
        sd = np.where(d > 0, lash_sd * (1 + hang), lash_sd)
        lash = np.exp(-(d / sd) ** 2) * (0.5 + 0.45 * look.lashes + 0.15 * shut)
        lower = np.exp(-((yn - (lo + 0.004)) / 0.005) ** 2) * 0.25
        crease_y = up - (0.035 + 0.04 * min(openness, 1.2) + 0.05 * shut) * bump - 0.01
        crease = np.exp(-((yn - crease_y) / 0.01) ** 2) * 0.18 * (1 - 0.7 * shut)
        dark = np.clip(lash + lower + crease, 0, 0.9)
        tex[near] *= (1 - dark)[..., None]
    # Age: forehead lines, nasolabial folds, crow's feet, lines under the eyes.
    if look.age > 0:
        wr = np.zeros(shape, np.float32)
        band = (y > -0.75) & (y < 1.0) & (ax < 0.8)
        xb, yb = x[band], y[band]
        axb = np.abs(xb)
        lines = np.zeros(xb.shape)
        top = head.brow_upper(1, 0.5) - 0.08
        for k in range(3):                                      # forehead: gently curved lines
            yl = top - 0.09 * k - 0.05 * (axb / 0.5) ** 2
            lines += np.exp(-((yb - yl) / 0.008) ** 2) * (axb < 0.5 - 0.08 * k)
        # Nasolabial folds: from beside the alae to outside the mouth corners.
        t = np.clip((yb - 0.48) / (head.mouth_y + 0.12 - 0.48), 0, 1)
        xf = 0.2 * head.ident.nose_width + (head.mouth_xc + 0.06 - 0.2 * head.ident.nose_width) * t ** 0.8
        lines += 1.6 * np.exp(-((axb - xf) / 0.012) ** 2) * ((yb > 0.48) & (yb < head.mouth_y + 0.12))
        # Crow's feet: short rays from the outer eye corners.
        ox = head.eye_cx + head.eye_hw + 0.04
        for ang in (-0.5, 0.0, 0.5):
            d = np.abs((yb - 0.01) - np.tan(ang) * (axb - ox))
            lines += np.exp(-(d / 0.006) ** 2) * ((axb > ox) & (axb < ox + 0.1))
        under = np.exp(-((yb - (head.eye_chord_y(1, 0.5) + head.eye_hl + 0.05)) / 0.012) ** 2) * (np.abs(axb - head.eye_cx) < 0.12)
        lines += under
        wr[band] = lines
        tex *= (1 - np.clip(0.28 * look.age * wr, 0, 0.5))[..., None]
    # Facial hair.
    if look.facial_hair != "none":
        fh = facial_hair(head, look, x, y) * front
        grain = np.clip(0.6 + 0.4 * _bank("pores", shape, rng), 0, 1)
        amount = fh * grain * (0.45 if look.facial_hair == "stubble" else 0.9)
        sel = amount > 0.01
        _blend(tex, sel, look.hair_color, amount[sel])
    # Scalp hair with strands running down the head.
    gloss = np.full(shape, 0.5, np.float32)
    sel = hair > 0.01
    if np.any(sel):
        strands = _bank("strands", shape, rng)
        hc = np.asarray(look.hair_color, np.float32)
        hair_tex = hc[None, None] * (1 + 0.25 * strands[..., None] + 0.15 * _noise(rng, shape, 6)[..., None])
        a = hair[..., None]
        tex = tex * (1 - a) + hair_tex * a
        gloss = gloss * (1 - hair) + 0.9 * hair
    return np.clip(tex, 0, 1.5), gloss


# BGR pink of the caruncle: its colour is the mean of this and the skin, reddened (eye_samples).
CARUNCLE = np.array([0.40, 0.42, 0.75], np.float32)


def eye_samples(head: HeadShape, e: Expression, look, spacing: float) -> list[Samples]:
    """Eyeballs (sclera, iris, pupil) and the dark socket behind each aperture."""
    out = []
    re = head.eye_re
    n_phi = max(8, int(np.ceil(np.radians(75) * re / spacing)))
    n_psi = max(16, int(np.ceil(2 * np.pi * re / spacing)))
    phi = np.linspace(0, np.radians(75), n_phi)[:, None]
    psi = np.linspace(0, 2 * np.pi, n_psi, endpoint=False)[None, :]
    dirs = np.stack(np.broadcast_arrays(np.sin(phi) * np.cos(psi), np.sin(phi) * np.sin(psi), -np.cos(phi)), -1).reshape(-1, 3)
    gy, gp = np.radians(e.gaze_yaw), np.radians(e.gaze_pitch)
    gaze = np.array([np.sin(gy) * np.cos(gp), -np.sin(gp), -np.cos(gy) * np.cos(gp)])
    iris_r, pupil_r = np.radians(24) * look.iris_size, np.radians(24) * look.iris_size * look.pupil
    for s, openness in ((-1, e.eye_open_left), (1, e.eye_open_right)):
        if openness <= 0.02:
            continue
        c = head.eye_center[s]
        p = c + re * dirs
        ang = np.arccos(np.clip(dirs @ gaze, -1, 1))
        sclera = np.array([0.86, 0.88, 0.93], np.float32) * look.sclera
        col = np.tile(sclera, (len(p), 1))
        # Pinker toward the corners.
        col *= (1 - 0.12 * np.clip(np.abs(dirs[:, 0]) * 2, 0, 1))[:, None] * np.array([1.0, 1.0, 1.05], np.float32)
        iris = ang < iris_r
        ring = np.clip((ang - 0.75 * iris_r) / (0.25 * iris_r), 0, 1)
        fib = 0.85 + 0.15 * np.sin(np.arctan2(dirs[:, 1], dirs[:, 0]) * 37.0)
        icol = np.asarray(look.iris_color, np.float32)[None] * (fib * (1 - 0.5 * ring))[:, None]
        col[iris] = icol[iris]
        col[ang < pupil_r] = 0.03
        # The caruncle and plica: moist pink tissue over the inner end of the opening, in front of
        # the eyeball (an iris turned that far goes under it). Without them the white ran to the
        # inner corner, and on real eyes, whose white ends short of it, the model read the inner
        # corners 12 % too far apart (session 14, docs/model.md).
        t = head.eye_t(s, p[:, 0])
        if look.caruncle > 0:
            pink = smoothstep(1 - look.caruncle, 1 - 0.6 * look.caruncle, t)[:, None]
            tissue = 0.5 * np.asarray(look.skin, np.float32) * np.array([0.7, 0.7, 1.0], np.float32) + CARUNCLE / 2
            col = col * (1 - pink) + tissue * pink
        # Shadow of the upper lid on the eyeball.
        up, _ = head.lids(s, np.clip(t, 0, 1), openness)
        col *= (0.55 + 0.45 * smoothstep(0.0, 0.05, p[:, 1] - up))[:, None]
        gloss = np.full(len(p), 1.6, np.float32)
        out.append(Samples(p.astype(np.float32), dirs.astype(np.float32), col, gloss))
        # Socket backing, so that no ray through the aperture reaches the inside of the head.
        n = max(4, int(np.ceil(0.52 / spacing)))
        bx, by = np.meshgrid(np.linspace(-0.26, 0.26, n), np.linspace(-0.17, 0.17, max(3, n * 2 // 3)))
        bp = np.stack([c[0] + bx.ravel(), c[1] + by.ravel(), np.full(bx.size, c[2])], -1)
        out.append(Samples(bp, np.tile([0, 0, -1.0], (len(bp), 1)),
                           np.tile(np.asarray(look.skin, np.float32) * 0.35 * np.array([0.8, 0.8, 1.1]), (len(bp), 1)),
                           np.zeros(len(bp))))
    return out


def mouth_samples(head: HeadShape, e: Expression, look, spacing: float) -> list[Samples]:
    """Back wall, teeth (the lower row and the tongue move with the jaw)."""
    if e.jaw_open <= 0.01 and e.lip_part <= 0.01:
        return []
    my = head.mouth_y
    zs = float(head._static_z(np.array([0.0]), np.array([my]))[0])
    out = []
    # Back wall: dark red, darker further down (in shadow). It is only drawn through the opening
    # between the lips (see raster.shade), so it can be large and static.
    angle = e.jaw_open * JAW_MAX_ANGLE
    n = max(4, int(np.ceil(0.9 / spacing)))
    wx, wy = np.meshgrid(np.linspace(-0.45, 0.45, n), np.linspace(my - 0.25, my + 0.75, n))
    wp = np.stack([wx.ravel(), wy.ravel(), np.full(wx.size, zs + 0.30)], -1)
    shade = 0.55 * (1 - 0.6 * smoothstep(my - 0.1, my + 0.4, wp[:, 1]))
    wc = np.asarray(look.mouth_color, np.float32)[None] * shade[:, None]
    out.append(Samples(wp, np.tile([0, 0, -1.0], (len(wp), 1)), wc, np.zeros(len(wp))))
    mw = head.mouth_xc / 0.309
    for upper in (True, False):
        r = (0.23 if upper else 0.21) * mw
        n_phi = max(8, int(np.ceil(np.radians(130) * r / spacing * 1.5)))
        phi = np.linspace(-np.radians(65), np.radians(65), n_phi)
        # Crowns about 0.11 / 0.09 U tall (10 / 8 mm) above and below the slit, gums beyond, so that
        # lips parted as far as a smile's (LIP_PART_*) still show teeth and not the gums.
        top, bottom = ((my - 0.16, my + 0.02 * look.teeth_show) if upper else (my - 0.03 * look.teeth_show, my + 0.14))
        ys = np.linspace(top, bottom, max(3, int(np.ceil((bottom - top) / spacing * 1.5))))
        P, Y = np.meshgrid(phi, ys)
        tp = np.stack([r * np.sin(P), Y, zs + 0.05 + r * (1 - np.cos(P))], -1).reshape(-1, 3)
        tn = np.stack([np.sin(P), np.zeros_like(P), -np.cos(P)], -1).reshape(-1, 3)
        arc = (r * P).ravel()
        seam = np.abs(((arc / 0.085) + 0.5) % 1.0 - 0.5) < 0.06
        tc = np.tile(np.asarray(look.teeth_color, np.float32), (len(tp), 1))
        tc[seam] *= 0.55
        gum = (Y.ravel() < my - 0.11) if upper else (Y.ravel() > my + 0.09)
        tc[gum] = np.asarray(look.lip_color, np.float32) * 0.9
        if not upper:
            tp = rotate_jaw(tp, angle)
            tn = rotate_jaw(tn + HINGE, angle) - HINGE
        out.append(Samples(tp, tn, tc, np.full(len(tp), 0.8)))
    # Tongue: the top of an ellipsoid resting in the lower jaw.
    n = max(6, int(np.ceil(0.8 / spacing)))
    u, v = np.meshgrid(np.linspace(-np.pi / 2, np.pi / 2, n), np.linspace(0, np.pi / 2, n // 2 + 2))
    d = np.stack([np.sin(u) * np.cos(v), -np.sin(v), -np.cos(u) * np.cos(v)], -1).reshape(-1, 3)
    radii = np.array([0.19 * mw, 0.07, 0.22])
    tp = np.array([0.0, my + 0.15, zs + 0.24]) + d * radii
    tn = _unit(d / radii)
    tp = rotate_jaw(tp, angle)
    tn = rotate_jaw(tn + HINGE, angle) - HINGE
    tc = np.tile(np.asarray(look.lip_color, np.float32) * np.array([0.85, 0.85, 1.05]) * 0.8, (len(tp), 1))
    out.append(Samples(tp, tn, tc, np.full(len(tp), 0.6)))
    return out


def ear_samples(head: HeadShape, look, spacing: float) -> list[Samples]:
    out = []
    fl = head.ident.face_length
    yc = 0.30 * fl
    w, zc, _ = head.sections(np.array([yc]))
    radii = np.array([0.07, 0.32 * fl ** 0.5, 0.19])
    n_u = max(12, int(np.ceil(2 * np.pi * radii[1] / spacing)))
    n_v = max(4, int(np.ceil(np.pi / 2 * radii[2] / spacing)))
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n_u, endpoint=False), np.linspace(0.0, np.pi / 2, n_v))
    for s in (-1, 1):
        # Points of an ellipsoid: x along the head's side (thin), y up/down (long), z front/back.
        d = np.stack([s * np.sin(v), np.cos(u) * np.cos(v), np.sin(u) * np.cos(v)], -1).reshape(-1, 3)
        c = np.array([s * (w[0] + 0.045), yc, zc[0] + 0.14])
        p = c + d * radii
        n = _unit(d / radii)
        # Tilt the ear backward a little (about its own centre, which is outside the head).
        tilt = np.radians(8)
        rot = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
        p = c + (p - c) @ rot.T
        n = n @ rot.T
        col = np.tile(np.asarray(look.skin, np.float32) * np.array([0.93, 0.93, 1.03]), (len(p), 1))
        outer = d[:, 0] * s > 0.3
        col *= (1 - 0.35 * outer * smoothstep(0.75, 0.35, np.hypot(d[:, 1], d[:, 2])))[:, None]   # concha
        out.append(Samples(p, n, col, np.full(len(p), 0.4)))
    return out


def body_samples(head: HeadShape, look, spacing: float, y_max: float, cam_pos: np.ndarray,
                 turn: np.ndarray | None = None, pivot: np.ndarray | None = None,
                 project=None, size: tuple[int, int] | None = None, rng=None) -> list[Samples]:
    """Neck (an elliptic cylinder from inside the head down) and a chest with sloping shoulders,
    front halves only, down to y_max. look.neck_length lowers the collar and shoulders: real photos
    show skin below the chin, and a collar right under it taught v0.2.0 to put the chin at the
    collar (docs/model.md). `turn` rotates the body about `pivot` within head
    coordinates, so that the body follows only part of the head's rotation. With `project`
    (head coords -> pixels) and the image `size`, only the part inside the image is sampled. With
    `rng` the neck carries the face's skin texture (a flat neck under a textured face is an edge
    real photos do not have)."""
    out = []
    y0, y1 = 0.85, min(y_max, 5.0)
    if y1 <= y0:
        return out
    nw, drop = look.neck_width * (1 + 0.3 * head.ident.fullness), look.neck_length   # full faces, thick necks
    skin = np.asarray(look.skin, np.float32) * look.neck_tone
    shirt = np.asarray(look.shirt_color, np.float32)
    arc = np.radians(110)

    def place(p, bend):
        if turn is None:
            return p
        w = 1.0 if not bend else smoothstep(1.0, 2.0, p[..., 1])[..., None]   # the neck bends
        return p + w * ((p - pivot) @ turn.T + pivot - p)

    def grid(hw, hd, cz, top, bottom, y_of, bend):
        """Front half of an elliptic cylinder, first coarsely to find the window the image shows."""
        lo_p, hi_p, lo_v, hi_v = -arc, arc, top, bottom
        if project is not None:
            ph = np.linspace(-arc, arc, 24)[None, :]
            vv = np.linspace(top, bottom, 24)[:, None]
            pc = place(np.stack(np.broadcast_arrays(hw * np.sin(ph), y_of(vv, ph), cz - hd * np.cos(ph)), -1), bend)
            uv = project(pc.reshape(-1, 3)).reshape(24, 24, 2)
            m = 4
            inside = (uv[..., 0] > -m) & (uv[..., 0] < size[0] + m) & (uv[..., 1] > -m) & (uv[..., 1] < size[1] + m)
            if not inside.any():
                return None
            r, c = np.flatnonzero(inside.any(axis=1)), np.flatnonzero(inside.any(axis=0))
            lo_v, hi_v = vv[max(r[0] - 1, 0), 0], vv[min(r[-1] + 1, 23), 0]
            lo_p, hi_p = ph[0, max(c[0] - 1, 0)], ph[0, min(c[-1] + 1, 23)]
        n_phi = max(4, int(np.ceil((hi_p - lo_p) * max(hw, hd) / spacing)))
        n_v = max(3, int(np.ceil((hi_v - lo_v) / spacing)))
        phi = np.linspace(lo_p, hi_p, n_phi)[None, :]
        v = np.linspace(lo_v, hi_v, n_v)[:, None]
        p = np.stack(np.broadcast_arrays(hw * np.sin(phi), y_of(v, phi), cz - hd * np.cos(phi)), -1)
        return p, v, phi

    parts = []
    g = grid(0.58 * nw, 0.47, 0.33, y0, min(y1, 2.2 + drop), lambda v, phi: v + 0 * phi, True)
    if g is not None:
        p, v, phi = g
        collar = smoothstep(1.55 + drop, 1.6 + drop, v + 0.2 * np.cos(phi * 1.9 / arc) ** 2)
        col = skin * (1 - collar[..., None]) + shirt * collar[..., None]
        if rng is not None:
            detail = 1 + look.skin_detail * (0.06 * _noise(rng, v.shape[:1] + phi.shape[1:], 10)
                                             + 0.04 * _bank("pores", v.shape[:1] + phi.shape[1:], rng))
            col = col * (1 - (1 - detail) * (1 - collar))[..., None]
        shade = look.neck_shadow                                                 # under-jaw shadow
        col = col * (1 - shade + shade * smoothstep(0.9, 1.4, v))[..., None]
        parts.append((p, np.broadcast_to(col, p.shape), True))
    if y1 > 1.8 + drop:
        # Chest: shoulders slope down from the collar, then a wide cylinder.
        g = grid(1.7, 0.6, 0.45, 0.0, y1 - 1.8 - drop, lambda v, phi: 1.8 + drop + 0.45 * np.sin(phi) ** 2 + v, False)
        if g is not None:
            p, v, phi = g
            col = shirt * (0.85 + 0.15 * np.cos(phi * 1.9 / arc))[..., None]
            parts.append((p, np.broadcast_to(col, p.shape), False))
    for p, col, bend in parts:
        n = _grid_normals(p)
        if turn is not None:
            w = 1.0 if not bend else smoothstep(1.0, 2.0, p[..., 1])[..., None]
            n = n + w * (n @ turn.T - n)
            p = place(p, bend)
        out.append(_flat_samples(p, n, col, 0.2, np.einsum("...k,...k->...", n, cam_pos - p) > 0))
    return out


def long_hair_samples(head: HeadShape, look, spacing: float, cam_pos: np.ndarray, rng) -> list[Samples]:
    """Long hair: a curtain around the sides and back of the head from the temples down to
    look.hair_length, open at the front by look.hair_open degrees each side of the midline."""
    if look.hair_style != "long":
        return []
    y_top, y_end = -0.55, float(look.hair_length)
    a0 = np.radians(look.hair_open)
    ys = np.linspace(y_top, y_end, max(4, int(np.ceil((y_end - y_top) * 1.2 / spacing))))
    hang = 0.25                                            # below this the hair falls straight
    yc = np.minimum(ys, hang)
    w, zc, d = head.sections(yc)
    thick = 0.06 + look.hair_volume
    rx = w + thick + 0.1 * smoothstep(0.0, 1.5, ys)        # spreads a little toward the ends
    rz = d + thick
    n_t = max(8, int(np.ceil((np.pi - a0) * rz.max() / spacing)))
    out = []
    for s in (-1, 1):
        t = s * np.linspace(a0, np.pi, n_t)[None, :]
        p = np.stack(np.broadcast_arrays(rx[:, None] * np.sin(t), ys[:, None] + 0 * t,
                                         zc[:, None] - rz[:, None] * np.cos(t)), -1)
        n = _grid_normals(p) * s                            # columns run the other way on the left
        shape = p.shape[:2]
        strands = _bank("strands", shape, rng)
        edge = smoothstep(0.0, 0.15, np.abs(t) - a0)        # thinner at the front edge
        col = np.asarray(look.hair_color, np.float32)[None, None] * (1 + 0.25 * strands[..., None])
        col = col * (0.75 + 0.25 * edge[..., None])
        # Ends are ragged; both sides of the curtain can be seen.
        ragged = ys[:, None] + 0 * t < y_end - 0.12 * (1 + _noise(rng, shape, 14))   # uneven ends, no stray dots
        out.append(_flat_samples(p, n, col, 0.9, ragged))
    return out


def _two_sided(p: np.ndarray, n: np.ndarray, cam_pos: np.ndarray) -> np.ndarray:
    """Normals turned towards the camera: a thin sheet (a brim, a hood's inside) is lit on the side seen."""
    return n * np.sign(np.einsum("...k,...k->...", n, cam_pos - p) + 1e-9)[..., None]


def _cloth(rng, shape, look) -> np.ndarray:
    """(rows, cols, 3) colour of a hat or hood: its colour with a weave or knit's fine grain and a
    little shading noise; knitted kinds get ribs running down (along the rows)."""
    col = np.asarray(look.headwear_color, np.float32)[None, None]
    grain = 1 + 0.06 * _bank("pores", shape, rng) + 0.06 * _noise(rng, shape, 8)
    if look.headwear == "beanie":
        cols = np.arange(shape[1], dtype=np.float32)[None, :]
        grain = grain * (1 + 0.12 * np.sin(cols * 2 * np.pi / max(3.0, shape[1] / 90)))
    return col * grain[..., None]


def headwear_samples(head: HeadShape, look, spacing: float, cam_pos: np.ndarray, rng) -> list[Samples]:
    """A hat or a hood (look.headwear), so that a head's outline is not always its hair's.

    Real photos frame many faces in caps, knitted hats, brims and hoods, and a model that never saw
    one reads the frame as the face's outline when its crop is large (AFW, session 26: at twice the
    labelled box, 23 % of faces read over 1.15x their size, renders none). cap / beanie / brim: a shell
    over the crown, look.headwear_fit over the hair, down to look.headwear_edge (head y) at the front
    and lower at the back; a cap has a peak in front, a brim hat a brim all round (look.brim, U). hood: a
    shell over the whole head and down to the shoulders, open over the face from the hairline down
    by look.hood_open degrees each side of the midline."""
    kind = look.headwear
    if kind == "none":
        return []
    hair = 0.5 * look.hair_volume * (look.hair_style != "bald")          # hair pressed under the cloth
    thick = hair + look.headwear_fit
    if kind == "hood":
        return _hood(head, look, spacing, cam_pos, rng, thick)
    drop = {"cap": 0.3, "beanie": 0.45, "brim": 0.25}[kind]              # the edge is lower over the ears
    girth = float(np.max(head.sections(np.linspace(head.y_top, 0.0, 16))[0])) + thick
    n_t = max(16, int(np.ceil(2 * np.pi * girth / spacing)))
    theta = np.linspace(-np.pi, np.pi, n_t, endpoint=False)[None, :]
    y_edge = look.headwear_edge + drop * (1 - np.cos(theta)) / 2
    a_edge = head.alpha_of_y(y_edge)
    # Rows: the front meridian's arc is about 1.6 head half-heights per radian (the face bulges).
    n_a = max(8, int(np.ceil(0.8 * (head.y_bottom - head.y_top) * float(a_edge.max()) / spacing)))
    s = np.linspace(0.0, 1.0, n_a)[:, None]
    alpha = s * a_edge
    y = head.y_of_alpha(alpha)
    p, _ = head.points(np.broadcast_to(theta, y.shape).copy(), y, np.sin(alpha))
    _, zc, _ = head.sections(y)
    thick = np.full(s.shape, thick)
    if kind == "beanie":                                                  # a folded cuff at the edge
        thick = thick + 0.025 * smoothstep(0.82, 0.86, s)
    radial = np.stack([p[..., 0], -0.35 * smoothstep(0.0, -1.2, y), p[..., 2] - zc], axis=-1)
    p = p + thick[..., None] * _unit(radial)
    n = _grid_normals(p)
    col = _cloth(rng, p.shape[:2], look)
    if kind == "cap":                                                     # seams between six panels
        seam = np.abs(np.sin(3 * theta)) < 0.03
        col = col * (1 - 0.25 * np.broadcast_to(seam, s.shape[:1] + seam.shape[1:])[..., None])
    out = [_flat_samples(p, n, col, 0.1, np.einsum("ijk,ijk->ij", n, cam_pos - p) > 0)]
    if kind in ("cap", "brim") and look.brim > 0:
        edge = p[-1]                                                      # (n_t, 3) the shell's lower rim
        t = theta[0]
        front = np.cos(t) > 0.5 if kind == "cap" else np.ones(n_t, bool)     # a peak over +-60 degrees
        length = look.brim * (np.clip(2 * np.cos(t) - 1, 0, 1) ** 0.5 if kind == "cap" else np.ones(n_t))
        edge, t, length = edge[front], t[front], length[front]
        out_dir = _unit(np.stack([np.sin(t), np.full_like(t, look.brim_tilt), -np.cos(t)], -1))
        n_r = max(3, int(np.ceil(look.brim / spacing)))
        r = np.linspace(0.0, 1.0, n_r)[:, None, None]
        pb = edge[None] + r * length[None, :, None] * out_dir[None]
        nb = _two_sided(pb, _grid_normals(pb), cam_pos)
        colb = _cloth(rng, pb.shape[:2], look) * 0.92
        out.append(_flat_samples(pb, nb, colb, 0.1))
    return out


def _hood(head: HeadShape, look, spacing: float, cam_pos: np.ndarray, rng, thick: float) -> list[Samples]:
    """A hood: over the crown (the head's own sections, offset like hair), then falling straight below
    the jaw's hinge and spreading towards the shoulders; open at the front below the hairline."""
    hang = 0.6                                                            # below this the cloth falls
    a_hang = float(head.alpha_of_y(hang))
    girth = float(np.max(head.sections(np.linspace(head.y_top, hang, 16))[0])) + thick + 0.3
    n_t = max(16, int(np.ceil(2 * np.pi * girth / spacing)))
    theta = np.linspace(-np.pi, np.pi, n_t, endpoint=False)[None, :]
    n_a = max(8, int(np.ceil(0.8 * (head.y_bottom - head.y_top) * a_hang / spacing)))
    alpha = np.linspace(0.0, a_hang, n_a)
    y_end = float(look.hair_length) + 0.6
    n_y = max(3, int(np.ceil((y_end - hang) / spacing)))
    ys = np.concatenate([head.y_of_alpha(alpha), np.linspace(hang, y_end, n_y + 1)[1:]])[:, None]
    yc = np.minimum(ys, hang)
    w, zc, d = head.sections(yc, np.sin(np.minimum(np.concatenate([alpha, np.full(n_y, a_hang)]), a_hang))[:, None])
    spread = 0.25 * smoothstep(hang, hang + 1.5, ys)                    # the cloth widens to the shoulders
    rx, rz = w + thick + spread, d + thick + 0.5 * spread
    lift = thick * (1 - smoothstep(-1.6, -0.6, ys))                       # the crown stands off the top
    p = np.stack(np.broadcast_arrays(rx * np.sin(theta), ys - lift + 0 * theta, zc - rz * np.cos(theta)), -1)
    # Open over the face: from the hairline (look.headwear_edge) down, look.hood_open degrees each side.
    a0 = np.radians(look.hood_open) * smoothstep(look.headwear_edge - 0.15, look.headwear_edge + 0.1, ys)
    gap = np.abs(theta) - a0
    n = _two_sided(p, _grid_normals(p), cam_pos)
    col = _cloth(rng, p.shape[:2], look)
    col = col * (0.55 + 0.45 * smoothstep(0.0, 0.5, gap))[..., None]      # the inside is in the hood's shadow
    ragged = gap > 0.04 * _noise(rng, p.shape[:2], 10)                    # folds make the rim uneven
    return [_flat_samples(p, n, col, 0.1, ragged)]
