"""Point-splat z-buffer rasteriser and shading, all vectorised numpy.

Every surface is sampled densely enough (under a pixel apart after projection) that drawing each
sample into its nearest pixel covers the surface; a z-buffer keeps the nearest sample per pixel.
This was measured faster than filling triangles with cv2 one call at a time (the Python loop over
thousands of triangles dominates) and it gives per-pixel normals and texture without any mesh.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class Samples:
    """Surface samples of one part, in head coordinates.

    Small parts carry their normals, albedo and gloss per sample. The head carries instead a coarse
    attribute map (rows, cols, 7: normal xyz, albedo bgr, gloss) and each sample's position in it, so
    that attributes are interpolated only for the samples that win a pixel."""

    points: np.ndarray                  # (N, 3) float32
    normals: np.ndarray | None = None   # (N, 3) float32, outward (need not be unit)
    albedo: np.ndarray | None = None    # (N, 3) float32 BGR 0..1
    gloss: np.ndarray | None = None     # (N,) float32 specular strength
    maps: np.ndarray | None = None      # (rows, cols, 7) float32 attribute map
    coords: np.ndarray | None = None    # (N, 2) float32 (col, row) into maps

    def __len__(self) -> int:
        return len(self.points)

    def select(self, idx: np.ndarray) -> "Samples":
        if self.maps is not None:
            return Samples(self.points[idx], maps=self.maps, coords=self.coords[idx])
        return Samples(self.points[idx], self.normals[idx], self.albedo[idx], self.gloss[idx])

    def attributes(self, idx: np.ndarray):
        """(normals, albedo, gloss) of samples idx."""
        if self.maps is None:
            return self.normals[idx], self.albedo[idx], self.gloss[idx]
        c = self.coords[idx]
        k = len(c)
        rows = -(-k // 1024)                              # remap wants both sides under 32767
        grid = np.zeros((rows * 1024, 2), np.float32)
        grid[:k] = c
        a = cv2.remap(self.maps, grid.reshape(rows, 1024, 2), None, cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_REPLICATE).reshape(-1, 7)[:k]
        return a[:, :3], a[:, 3:6], a[:, 6]

    @staticmethod
    def concat(parts: list["Samples"]) -> "Samples":
        """Concatenate parts that carry their attributes per sample."""
        parts = [p for p in parts if p is not None and len(p.points)]
        if not parts:
            return Samples(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32),
                           np.zeros((0, 3), np.float32), np.zeros(0, np.float32))
        return Samples(*(np.concatenate([np.asarray(getattr(p, f), np.float32).reshape(len(p), -1) for p in parts]).astype(np.float32)
                         for f in ("points", "normals", "albedo", "gloss")))


@dataclass
class Camera:
    """Pinhole camera: camera coords = R (p - pivot) + (0, 0, distance); pixel = scale * xy / z + offset."""

    rotation: np.ndarray
    pivot: np.ndarray
    distance: float
    scale: float = 1.0
    offset: tuple[float, float] = (0.0, 0.0)

    def to_camera(self, p: np.ndarray) -> np.ndarray:
        dt = p.dtype if p.dtype == np.float32 else np.float64
        r = self.rotation.astype(dt)
        return p @ r.T + (np.array([0.0, 0.0, self.distance]) - self.rotation @ self.pivot).astype(dt)

    def project(self, p: np.ndarray) -> np.ndarray:
        c = self.to_camera(p)
        return self.scale * c[..., :2] / c[..., 2:3] + np.asarray(self.offset)

    @property
    def position(self) -> np.ndarray:
        """The camera centre in head coordinates."""
        return self.pivot - self.rotation.T @ np.array([0.0, 0.0, self.distance])


@dataclass
class Light:
    direction: np.ndarray              # unit vector toward the light, camera coordinates
    color: np.ndarray                  # BGR intensity of the key light
    ambient: np.ndarray                # BGR intensity of the ambient (sky) light
    specular: float = 0.25
    shininess: float = 24.0
    shadow: float = 0.0                # 0 = no cast shadows, 1 = fully dark cast shadows
    shadow_softness: float = 0.0       # penumbra width in shadow-map pixels (~1.5 image pixels each)


def rotation_matrix(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Head rotation in camera coordinates (x right, y down, z forward), degrees.
    yaw > 0 turns the nose toward the image's right, pitch > 0 lifts it, roll > 0 tilts the head
    clockwise in the image."""
    y, p, r = np.radians([yaw, pitch, roll])
    ry = np.array([[np.cos(y), 0, -np.sin(y)], [0, 1, 0], [np.sin(y), 0, np.cos(y)]])
    rx = np.array([[1, 0, 0], [0, np.cos(p), np.sin(p)], [0, -np.sin(p), np.cos(p)]])
    rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    return rz @ rx @ ry


def zbuffer(uv: np.ndarray, depth: np.ndarray, width: int, height: int) -> np.ndarray:
    """Index of the nearest sample per pixel, -1 where nothing was drawn. uv: (N, 2) pixels."""
    ix = np.rint(uv[:, 0]).astype(np.int32)
    iy = np.rint(uv[:, 1]).astype(np.int32)
    ok = (ix >= 0) & (ix < width) & (iy >= 0) & (iy < height) & (depth > 1e-3)
    idx = np.flatnonzero(ok).astype(np.int32)
    pix = iy[ok] * width + ix[ok]
    z = depth[ok].astype(np.float32)
    buf = np.full(width * height, np.inf, np.float32)
    np.minimum.at(buf, pix, z)
    win = buf[pix] == z
    owner = np.full(width * height, -1, np.int32)
    owner[pix[win]] = idx[win]
    return owner.reshape(height, width)


def shadow_factor(points_cam: np.ndarray, light_dir: np.ndarray, owner_points: np.ndarray,
                  res: float, max_side: int = 320, softness: float = 0.0) -> np.ndarray:
    """1 where an owner point sees the light, 0 where another sample is in front of it toward the
    light (an orthographic shadow map built from all samples, resolution `res` camera units).
    `softness` > 0 averages the test over a 3x3 pattern that many map pixels apart (a penumbra)."""
    l = light_dir / np.linalg.norm(light_dir)
    a = np.cross(l, [0.0, 1.0, 0.0] if abs(l[1]) < 0.9 else [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(l, a)
    basis = np.stack([a, b, -l])             # depth grows away from the light
    q = points_cam @ basis.T
    qo = owner_points @ basis.T
    # The map covers what the camera sees (the owners), not every sample (the body goes far down).
    lo = qo[:, :2].min(axis=0) - 0.3
    hi = qo[:, :2].max(axis=0) + 0.3
    res = max(res, float((hi - lo).max()) / max_side)
    size = np.ceil((hi - lo) / res).astype(int) + 2
    inside = np.all((q[:, :2] >= lo) & (q[:, :2] <= hi), axis=1)
    q = q[inside]
    ij = np.rint((q[:, :2] - lo) / res).astype(np.int32)
    pix = ij[:, 1] * size[0] + ij[:, 0]
    buf = np.full(size.prod(), np.inf, np.float32)
    np.minimum.at(buf, pix, q[:, 2].astype(np.float32))
    buf = cv2.erode(buf.reshape(size[1], size[0]), np.ones((3, 3), np.uint8)).ravel()  # fill pinholes
    base = (qo[:, :2] - lo) / res
    bias = 6.0 * res                         # no self-shadowing speckle on smooth skin
    taps = [(0.0, 0.0)] if softness <= 0 else [(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)]
    lit = np.zeros(len(qo), np.float32)
    for dx, dy in taps:
        ijo = np.clip(np.rint(base + np.array([dx, dy]) * softness).astype(np.int32), 0, size - 1)
        nearest = buf[ijo[:, 1] * size[0] + ijo[:, 0]]
        lit += np.clip(1.0 - (qo[:, 2] - nearest - bias) / (4.0 * res), 0.0, 1.0)
    return lit / len(taps)


def light_terms(n: np.ndarray, l: np.ndarray, view: np.ndarray):
    """The light model's terms at surface points (``n``, ``view``: (..., 3) unit vectors in camera
    coordinates, ``view`` toward the camera; ``l``: unit vector toward the light): the diffuse share,
    slightly wrapped because skin scatters light; the sky's share (more from above); and n . h, the
    specular's base. ``shade`` lights the head with them and ``occluders`` the hands."""
    diffuse = np.clip((n @ l + 0.15) / 1.15, 0.0, None)
    sky = 0.75 - 0.25 * n[..., 1]
    h = l + view
    h = h / np.linalg.norm(h, axis=-1, keepdims=True)
    return diffuse, sky, np.clip(np.sum(n * h, axis=-1), 0, 1)


def shade(parts: list[Samples], camera: Camera, light: Light, width: int, height: int,
          inside: list[Samples] | None = None, window: np.ndarray | None = None):
    """Render the parts: returns (colour float32 (H, W, 3) BGR 0..1, coverage float32 (H, W), depth
    float32 (H, W): the camera-space z of each pixel's nearest sample, inf where nothing was drawn).

    `inside` parts (the mouth's interior) are drawn only where `window` (uint8 (H, W)) is set, so
    that nothing inside the head can poke through the skin elsewhere."""
    offset = np.asarray(camera.offset, np.float32)
    kept, pcs, uvs = [], [], []
    for masked, group in ((False, parts), (True, inside or [])):
        for part in group:
            if part is None or not len(part):
                continue
            pc = camera.to_camera(part.points.astype(np.float32))
            uv = camera.scale * pc[:, :2] / pc[:, 2:3] + offset
            if masked:
                ix = np.clip(np.rint(uv[:, 0]).astype(np.int32), 0, width - 1)
                iy = np.clip(np.rint(uv[:, 1]).astype(np.int32), 0, height - 1)
                sel = np.flatnonzero(window[iy, ix] > 0) if window is not None else np.zeros(0, np.int64)
                part, pc, uv = part.select(sel), pc[sel], uv[sel]
            kept.append(part)
            pcs.append(pc)
            uvs.append(uv)
    image = np.zeros((height, width, 3), np.float32)
    depth = np.full((height, width), np.inf, np.float32)
    if not kept:
        return image, np.zeros((height, width), np.float32), depth
    pc = np.concatenate(pcs)
    owner = zbuffer(np.concatenate(uvs), pc[:, 2], width, height)
    hit = owner >= 0
    idx = owner[hit]
    depth[hit] = pc[idx, 2]
    # Attributes of the winning samples, part by part.
    n = np.empty((len(idx), 3), np.float32)
    albedo = np.empty((len(idx), 3), np.float32)
    gloss = np.empty(len(idx), np.float32)
    start = 0
    for part in kept:
        sel = np.flatnonzero((idx >= start) & (idx < start + len(part)))
        if len(sel):
            n[sel], albedo[sel], gloss[sel] = part.attributes(idx[sel] - start)
        start += len(part)
    p = pc[idx]
    n = n @ camera.rotation.T.astype(np.float32)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
    view = -p / np.linalg.norm(p, axis=1, keepdims=True)
    n = np.where((np.sum(n * view, axis=1) < 0)[:, None], -n, n)    # seen from inside: flip
    l = (light.direction / np.linalg.norm(light.direction)).astype(np.float32)
    diffuse, sky, ndh = light_terms(n, l, view)
    if light.shadow > 0:
        lit = shadow_factor(pc, l, p, res=1.5 / camera.scale * float(np.median(p[:, 2])),   # ~1.5 px
                            softness=light.shadow_softness)
        diffuse *= 1.0 - light.shadow * (1.0 - lit)
    spec = ndh ** light.shininess * light.specular * gloss
    if light.shadow > 0:
        spec *= lit
    col = albedo * (light.ambient[None].astype(np.float32) * sky[:, None] + light.color[None].astype(np.float32) * diffuse[:, None])
    col += spec[:, None] * light.color[None].astype(np.float32)
    image[hit] = col
    return image, hit.astype(np.float32), depth


def fill_holes(image: np.ndarray, coverage: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fill pinholes (pixels no sample landed on, inside the surface) and one ring of pixels around
    it with the mean of their covered neighbours; returns the filled image and a soft coverage."""
    k = np.ones((3, 3), np.float32)
    num = cv2.filter2D(image * coverage[..., None], -1, k, borderType=cv2.BORDER_CONSTANT)
    den = cv2.filter2D(coverage, -1, k, borderType=cv2.BORDER_CONSTANT)
    filled = np.where(coverage[..., None] > 0, image, num / np.maximum(den, 1e-6)[..., None])
    closed = np.maximum(coverage, (den >= 5).astype(np.float32))   # a hole surrounded by surface
    soft = cv2.GaussianBlur(closed, (3, 3), 0.6)
    soft = np.maximum(soft, closed * (den >= 7))
    return filled, np.clip(soft, 0.0, 1.0)
