"""FaceParams, sample_face and render: one random face in a random scene, with its 68 labels."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from . import backgrounds, occluders
from .head import Expression, HeadShape, Identity, chart_points, jaw_candidates
from .parts import (body_samples, ear_samples, eye_samples, head_samples, headwear_samples, long_hair_samples,
                    mouth_samples)
from .raster import Camera, Light, Samples, fill_holes, rotation_matrix, shade

PIVOT = np.array([0.0, 0.3, 0.1])          # the head turns about a point between the ears


@dataclass
class Look:
    """Colours and materials (BGR, 0..1) and styling."""

    skin: tuple = (0.55, 0.62, 0.78)
    skin_detail: float = 1.0
    flush: float = 0.3
    freckles: float = 0.0
    age: float = 0.0                         # 0 young .. 1 old: wrinkles and folds
    eye_shadow: float = 0.12
    lip_color: tuple = (0.42, 0.42, 0.70)
    lip_strength: float = 0.7
    brow_color: tuple = (0.12, 0.14, 0.18)
    brow_density: float = 0.85
    lashes: float = 0.6
    hair_color: tuple = (0.10, 0.12, 0.16)
    hair_style: str = "short"                # short | long | bald
    hair_length: float = 1.6                 # long hair: where it ends (head y, U)
    hair_open: float = 70.0                  # long hair: degrees each side of the face left open
    hair_volume: float = 0.08
    hairline: float = -0.78
    hair_recess: float = 0.08
    sideburns: float = 1.0
    facial_hair: str = "none"                # none | stubble | moustache | beard | goatee
    beard_volume: float = 0.0                # U a beard or goatee stands off the jaw and chin (parts.head_samples)
    iris_color: tuple = (0.12, 0.22, 0.35)
    iris_size: float = 1.0
    pupil: float = 0.4
    sclera: float = 1.0
    caruncle: float = 0.16                   # inner end of each eye's opening that is pink tissue, not white
    teeth_color: tuple = (0.72, 0.82, 0.88)
    teeth_show: float = 1.0
    mouth_color: tuple = (0.10, 0.10, 0.30)
    neck_width: float = 1.0
    neck_length: float = 0.6                 # bare neck between the chin and the collar, beyond 0.2 U
    neck_shadow: float = 0.3                 # how much darker the neck is right under the jaw
    neck_tone: float = 0.95                  # neck albedo / face skin (with the face's skin texture)
    shirt_color: tuple = (0.5, 0.3, 0.2)
    headwear: str = "none"                   # none | cap | beanie | brim | hood (parts.headwear_samples)
    headwear_color: tuple = (0.25, 0.2, 0.15)
    headwear_edge: float = -0.7              # head y of its front edge (a hood: where its opening starts)
    headwear_fit: float = 0.05               # U it stands off the scalp, over the hair
    brim: float = 0.0                        # a cap's peak or a hat's brim, U
    brim_tilt: float = 0.2                   # its slope down (+) or up (-), per U out
    hood_open: float = 60.0                  # degrees each side of the midline a hood leaves open


@dataclass
class Lighting:
    azimuth: float = 20.0        # degrees, + = light from the image's right
    elevation: float = 30.0      # degrees, + = from above
    key: float = 0.85
    ambient: float = 0.45
    warmth: float = 0.0          # -1 blue .. 1 orange
    ambient_tint: tuple = (1.0, 1.0, 1.0)
    specular: float = 0.2
    shininess: float = 20.0
    shadow: float = 0.0          # strength of cast shadows
    shadow_softness: float = 0.0 # penumbra: 0 hard .. 3 soft


@dataclass
class Scene:
    background: str = "plain"    # plain | gradient | clutter | noise | stripes | mixed
    distractors: int = 0         # other (smaller) faces in the background
    glasses: bool = False
    glasses_color: tuple = (0.1, 0.1, 0.1)
    glasses_shape: float = 0.5   # 0 round .. 1 rectangular
    glasses_dark: float = 0.0    # sunglasses: the share of light the lenses stop (0 clear .. 0.97)
    hand: bool = False           # a hand-like occluder over part of the face
    bars: int = 0                # other occluding objects (bars, blobs)
    body: bool = True            # neck and shoulders (off for distractor faces)
    skin_backdrop: float = 0.0   # 0..1: background blended toward the skin tone (a faint silhouette)


@dataclass
class FaceParams:
    identity: Identity = field(default_factory=Identity)
    expression: Expression = field(default_factory=Expression)
    look: Look = field(default_factory=Look)
    lighting: Lighting = field(default_factory=Lighting)
    scene: Scene = field(default_factory=Scene)
    yaw: float = 0.0
    pitch: float = 0.0
    roll: float = 0.0
    camera_distance: float = 7.0   # in U (outer-eye-corner distances, about 90 mm)
    seed: int = 0                  # texture noise, background and occluder details


# ---------------------------------------------------------------------------------------------
def _surface(head: HeadShape, e: Expression, theta, y, w_jaw=None):
    p, x = head.points(np.asarray(theta, float), np.asarray(y, float))
    return head.deform(p, x, np.asarray(y, float), e, w_jaw)


def landmarks_3d(head: HeadShape, e: Expression, cam_pos: np.ndarray) -> np.ndarray:
    """(68, 3) head-coordinate landmarks; jaw points on the silhouette seen from cam_pos."""
    chart, wj = chart_points(head, e)
    pts = np.zeros((68, 3))
    idx = np.arange(17, 68)
    theta = head.theta_of_x(chart[idx, 0], chart[idx, 1])
    fixed = np.isfinite(wj[idx])
    p, x = head.points(theta, chart[idx, 1].copy())
    w = head.jaw_weight(x, chart[idx, 1])
    w[fixed] = wj[idx][fixed]
    pts[idx] = head.deform(p, x, chart[idx, 1], e, w)
    # Jaw: on the lean head (a full face's jowls and double chin lie outside the jaw line; see
    # head.FULL_JOWL), each point at its place along the visible contour.
    pts[:17] = jaw_on_contour(head.lean(), e, cam_pos)
    return pts


# The visible contour's trace (jaw_on_contour): sections per jaw interval, candidates per section. The
# labels converge with them (_outline_arc): against 128 x 40, 16 x 20 moves the 90th-percentile face's
# worst point 2.1 % of U (99th 4.6 %) for 10 ms a render; 32 x 40 0.5 % (3.9 %) for 31 ms, which
# halved render_dataset's throughput; 4 x 40 (session 20's) 4.7 % (19 %), where the outline turns fast
# near the chin.
JAW_CONTOUR_STEPS = 16
JAW_CONTOUR_CANDIDATES = 20


def _jaw_surface(head: HeadShape, e: Expression, th: np.ndarray, yy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points and outward normals (K, n, 3) of the surface along K candidate curves (th, yy: (K, n),
    from jaw_candidates)."""
    d = 1e-3
    p0, pt, py = _surface(head, e, np.stack([th, th + d, th]), np.stack([yy, yy, yy + d]))
    n = np.cross(py - p0, pt - p0)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    # The chin curve runs along y, so its cross product flips with theta's sign at 0: orient outward.
    out = p0 - np.array([0.0, 0.2, 0.1])
    return p0, np.where((np.sum(n * out, axis=-1) < 0)[..., None], -n, n)


def _march(p0: np.ndarray, n: np.ndarray, cam_pos: np.ndarray) -> np.ndarray:
    """(K, 3): on each candidate curve (_jaw_surface), where the surface turns away from the camera
    for the last time walking outwards (the visible silhouette; a bump such as the cheekbone can hide
    a strip behind it, but the surface beyond it is still in view), or the anatomical outline where
    it never turns away (the near side of a turned face)."""
    f = np.sum(n * (cam_pos - p0), axis=-1)
    turns = (f[:, :-1] > 0) & (f[:, 1:] <= 0)
    rows = np.arange(len(f))
    i = np.clip(f.shape[1] - 1 - np.argmax(turns[:, ::-1], axis=1), 1, None)    # after the last turn
    a = (f[rows, i - 1] / np.where(turns.any(axis=1), f[rows, i - 1] - f[rows, i], 1.0))[:, None]
    pts = p0[rows, i - 1] * (1 - a) + p0[rows, i] * a
    never = (f[:, -1] > 0) | ~turns.any(axis=1)
    return np.where(never[:, None], np.where((f[:, -1] > 0)[:, None], p0[:, -1], p0[:, 0]), pts)


def _view_plane(p: np.ndarray, cam_pos: np.ndarray) -> np.ndarray:
    """Points as a pinhole camera at cam_pos looking at the head's pivot sees them (up to roll and scale)."""
    v = PIVOT - cam_pos
    v = v / np.linalg.norm(v)
    a = np.cross(v, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(v, a)
    c = p - cam_pos
    return np.stack([c @ a, c @ b], axis=-1) / (c @ v)[:, None]


def _outline_arc(q: np.ndarray) -> np.ndarray:
    """(m,) distance along the outline of a traced contour q (m, 2), in trace order. The trace has
    spurs and notches where the silhouette switches from one fold to another (a cheek, the chin, the
    jaw's underside), and their summed length grows with the sections traced: measured along the trace
    itself, 32 vs 128 sections per interval moved a tenth of the faces' points by over 3.6 % of U
    (session 21). Measured along the trace's convex hull -- the rubber band the eye follows round a
    jaw -- the distance converges (0.5 % at 32 sections). A sample inside the hull takes the distance
    of its projection onto the hull's edge between the corners either side of it (never decreasing
    along the trace), so a frontal view's knots stay put. Until session 31 it took a distance
    interpolated by its index between those corners, which put a label that falls where the silhouette
    jumps between folds anywhere across the jump, by the trace's resolution: over 100 held-out faces
    (seed 8000009), four times the sections moved the worst jaw point by 1.2 % of the eye-corner distance
    on average and by 40 % at worst; with the projection 0.3 % and 9 %."""
    corners = np.union1d(cv2.convexHull(q.astype(np.float32), returnPoints=False).ravel(), [0, len(q) - 1])
    edge = np.diff(q[corners], axis=0)
    length = np.linalg.norm(edge, axis=1)
    arc = np.concatenate([[0.0], np.cumsum(length)])
    k = np.clip(np.searchsorted(corners, np.arange(len(q)), side="right") - 1, 0, len(edge) - 1)   # its edge
    along = np.sum((q - q[corners[k]]) * edge[k], axis=1) / np.maximum(length[k], 1e-12)
    return np.maximum.accumulate(arc[k] + np.clip(along, 0.0, length[k]))


def jaw_on_contour(head: HeadShape, e: Expression, cam_pos: np.ndarray) -> np.ndarray:
    """(17, 3) jaw points as 300-W places them: semi-landmarks that keep their place along the visible
    contour. Each point's section (jaw_candidates) gives it a height, which is right for the face seen
    frontally; seen turned, the silhouette side runs more steeply from chin to temple and the near side
    grows a long lower border, and a point kept at its height would slide along the outline (session
    20: AFW's turned faces' labels sit up to 0.2 U higher than fixed heights on the silhouette side). So
    the contour is traced on dense sections, once from cam_pos and once from straight in front at the
    same distance, and each point goes where, along the contour from the jaw's end to the chin (point
    0 or 16 to 8, in the image), it lies in the frontal view."""
    u = np.linspace(0.0, 16.0, 16 * JAW_CONTOUR_STEPS + 1)
    surface = _jaw_surface(head, e, *jaw_candidates(head, JAW_CONTOUR_CANDIDATES, u=u))
    front = PIVOT - np.array([0.0, 0.0, np.linalg.norm(cam_pos - PIVOT)])
    contour, contour_front = (_march(*surface, c) for c in (cam_pos, front))
    along, along_front = (_outline_arc(_view_plane(c, v)) for c, v in ((contour, cam_pos), (contour_front, front)))
    pts = np.zeros((17, 3))
    for half in (slice(0, 8 * JAW_CONTOUR_STEPS + 1), slice(8 * JAW_CONTOUR_STEPS, None)):
        arc, arc_front = (a[half] - a[half][0] for a in (along, along_front))   # along is non-decreasing
        knots = np.arange(0, len(arc), JAW_CONTOUR_STEPS)          # the 17 points' own sections
        place = arc_front[knots] / max(arc_front[-1], 1e-9) * arc[-1]
        idx = np.round(u[half][knots]).astype(int)
        pts[idx] = np.stack([np.interp(place, arc, contour[half][:, k]) for k in range(3)], axis=1)
    return pts


def light_of(lg: Lighting) -> Light:
    """The scene's key and ambient light (raster.Light) from its Lighting parameters."""
    az, el = np.radians(lg.azimuth), np.radians(lg.elevation)
    direction = np.array([np.sin(az) * np.cos(el), -np.sin(el), -np.cos(az) * np.cos(el)])
    warm = np.array([1 - 0.25 * lg.warmth, 1.0, 1 + 0.2 * lg.warmth]) if lg.warmth >= 0 else \
        np.array([1 - 0.3 * lg.warmth, 1 - 0.08 * lg.warmth, 1 + 0.15 * lg.warmth])
    return Light(direction, lg.key * warm, lg.ambient * np.asarray(lg.ambient_tint), lg.specular,
                 lg.shininess, lg.shadow, lg.shadow_softness)


def _camera(params: FaceParams) -> Camera:
    return Camera(rotation_matrix(params.yaw, params.pitch, params.roll), PIVOT, params.camera_distance)


def render(params: FaceParams, width: int = 160, height: int = 160, face_px: float = 90,
           center: tuple[float, float] | None = None, rng: np.random.Generator | None = None,
           background: np.ndarray | None = None):
    """Render one face. Returns (BGR uint8 image, (68, 2) float32 landmarks in pixels, info dict).

    face_px is the width of the tight box of the 68 points; center is where that box's centre
    lands (default: the image centre). rng drives texture noise, background and occluder details
    (default: seeded from params.seed, so a FaceParams alone renders the same image every time).
    `background`, if given, is a BGR uint8 image of the output size used instead of a generated one.
    """
    if not (8 <= int(width) <= 8192 and 8 <= int(height) <= 8192):
        raise ValueError(f"render size must be 8..8192 pixels a side, got {width}x{height}")
    if not (np.isfinite(face_px) and 2 <= face_px <= 2 * max(width, height)):
        raise ValueError(f"face_px must be between 2 and twice the image size, got {face_px}")
    if not np.isfinite(params.camera_distance) or params.camera_distance < 2.0:
        raise ValueError(f"camera_distance must be at least 2 U (the camera would be inside the head), got {params.camera_distance}")
    width, height = int(width), int(height)
    rng = np.random.default_rng(params.seed) if rng is None else rng
    head = HeadShape(params.identity)
    e = params.expression
    cam = _camera(params)
    cam_pos = cam.position
    lm = landmarks_3d(head, e, cam_pos)
    q = cam.project(lm)
    lo, hi = q.min(axis=0), q.max(axis=0)
    scale = face_px / max(hi[0] - lo[0], 1e-6)
    cx, cy = (width / 2.0, height / 2.0) if center is None else center
    cam.scale = scale
    cam.offset = (cx - scale * (lo[0] + hi[0]) / 2, cy - scale * (lo[1] + hi[1]) / 2)
    pts = cam.project(lm).astype(np.float32)

    near = max(params.camera_distance - 1.0, 0.5)
    spacing = 1.0 * near / scale                       # about a pixel between samples on the face
    theta_c = float(np.arctan2(cam_pos[0], -(cam_pos[2] - 0.1)))
    look = params.look
    skin = head_samples(head, e, look, theta_c, spacing, rng, cam_pos, cam.project, (width, height))
    ears = (look.hair_style != "long" or look.hair_open > 92) and look.headwear != "hood"   # long hair or a hood covers them
    parts = [*skin, *eye_samples(head, e, look, spacing), *(ear_samples(head, look, spacing) if ears else []),
             *long_hair_samples(head, look, spacing, cam_pos, rng), *headwear_samples(head, look, spacing, cam_pos, rng)]
    interior = mouth_samples(head, e, look, spacing)
    window = _mouth_window(head, e, cam, width, height) if interior else None
    # Body: only as far down as the image can show.
    y_bottom_img = _lowest_visible_y(cam, height)
    # The body turns less than the head: in head coordinates it undoes most of the head's rotation.
    body_rot = rotation_matrix(0.3 * params.yaw, 0.2 * params.pitch, 0.3 * params.roll)
    if params.scene.body:
        parts += body_samples(head, look, spacing, y_bottom_img, cam_pos, cam.rotation.T @ body_rot, PIVOT,
                              cam.project, (width, height), rng)
    light = light_of(params.lighting)
    fg, cov, depth = shade(parts, cam, light, width, height, interior, window)
    fg, cov = fill_holes(fg, cov)

    if background is None:
        bg = backgrounds.make(params.scene.background, width, height, rng)
    else:
        bg = background.astype(np.float32) / 255.0
    sc = params.scene
    if sc.skin_backdrop:
        # Real jaws often meet skin, hair or walls of nearly their own tone: a silhouette that is not
        # a sharp edge (v0.3.0 put the jaw on the strongest edge near it; docs/model.md).
        tone = np.asarray(look.skin, np.float32) * float(rng.uniform(0.7, 1.1))
        bg = bg * (1 - sc.skin_backdrop) + tone * sc.skin_backdrop
    if sc.distractors:
        bg = occluders.add_distractors(bg, sc.distractors, rng, exclude=(lo, hi, cam))
    img = fg * cov[..., None] + bg * (1 - cov[..., None])
    if sc.glasses:
        img = occluders.draw_glasses(img, head, e, cam, sc, light)
    if sc.hand:
        img, _ = occluders.draw_hand(img, pts, look.skin, rng, light)
    if sc.bars:
        img = occluders.draw_bars(img, pts, sc.bars, rng)
    img = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
    info = {
        "yaw": float(params.yaw), "pitch": float(params.pitch), "roll": float(params.roll),
        "eye_open_left": float(np.clip(e.eye_open_left, 0, 1)), "eye_open_right": float(np.clip(e.eye_open_right, 0, 1)),
        "jaw_open": float(e.jaw_open), "smile": float(e.smile), "brow": float((e.brow_left + e.brow_right) / 2),
        "brow_left": float(e.brow_left), "brow_right": float(e.brow_right), "lip_part": float(e.lip_part),
        "pucker": float(e.pucker), "brow_frown": float(e.brow_frown),
        "glasses": bool(sc.glasses), "hand": bool(sc.hand), "scale": float(scale),
        "landmarks_3d": lm.astype(np.float32),
        "landmarks_seen": landmarks_seen(cam.to_camera(lm)[:, 2], pts, depth, spacing),
    }
    return img, pts, info


# A landmark is seen when no surface lies more than this in front of it at its pixel (in sample spacings,
# about a pixel of the face each: a lid point sits on the surface, a far eye behind the nose lies many deeper).
SEEN_DEPTH_SPACINGS = 4.0


def landmarks_seen(z: np.ndarray, pts: np.ndarray, depth: np.ndarray, spacing: float) -> np.ndarray:
    """(68,) bool: whether each landmark (camera-space depth ``z``, image position ``pts``) is the
    surface the camera sees there, not hidden behind the head itself (the nose, the cheek of a turned
    face). Occluders drawn over the image (hands, bars, glasses) do not count: they are not in ``depth``.
    The nearest surface within a pixel of the point decides, so a pinhole in the samples hides nothing.
    Labels placed on a silhouette (the jaw, the nostril wings) read unseen even on a frontal face, so this
    is for points on surfaces that face the camera (the eyes: render_dataset --hidden-eyes)."""
    h, w = depth.shape
    near = cv2.erode(np.where(np.isfinite(depth), depth, np.float32(1e9)), np.ones((3, 3), np.uint8))
    ix = np.clip(np.rint(pts[:, 0]).astype(int), 0, w - 1)
    iy = np.clip(np.rint(pts[:, 1]).astype(int), 0, h - 1)
    inside = (pts[:, 0] >= 0) & (pts[:, 0] < w) & (pts[:, 1] >= 0) & (pts[:, 1] < h)
    return inside & (z <= near[iy, ix] + SEEN_DEPTH_SPACINGS * spacing)


def _mouth_window(head: HeadShape, e: Expression, cam: Camera, width: int, height: int) -> np.ndarray:
    """The opening between the lips in the image (uint8 mask), from both edges of the slit."""
    xs = np.linspace(-head.mouth_xs, head.mouth_xs, 24)
    ys = head.slit_y(xs)
    edge = []
    for side, w in ((-1e-4, 0.0), (1e-4, 1.0)):
        y = ys + side
        p, x = head.points(head.theta_of_x(xs, y), y)
        edge.append(head.deform(p, x, y, e, np.full(len(xs), w)))
    poly = cam.project(np.concatenate([edge[0], edge[1][::-1]]))
    mask = np.zeros((height, width), np.uint8)
    cv2.fillPoly(mask, [np.round(poly * 4).astype(np.int32)], 1, cv2.LINE_8, shift=2)
    grow = max(1, int(round(0.025 * cam.scale / cam.distance)))
    return cv2.dilate(mask, np.ones((2 * grow + 1, 2 * grow + 1), np.uint8))


def _lowest_visible_y(cam: Camera, height: int) -> float:
    """Head-coordinate y below which the body cannot appear in the image (roughly)."""
    ys = np.linspace(0.5, 5.0, 19)
    p = np.stack([np.zeros_like(ys), ys, np.full_like(ys, 0.3)], -1)
    v = cam.project(p)[:, 1]
    inside = np.flatnonzero(v < height + 20)
    return float(ys[inside[-1]] + 0.3) if len(inside) else 0.5


# ---------------------------------------------------------------------------------------------
# Random faces. Distributions are centred on real faces (see docs/renderer.md) with the
# expressions a tracker must handle made common: closed eyes, winks, open mouths, smiles, brows.

FULL_SHARE = 0.4            # faces with some fullness (head.FULL_JOWL), from 0.15 to 1
_SKIN_LIGHT = np.array([0.70, 0.78, 0.92])
_SKIN_DARK = np.array([0.16, 0.23, 0.36])
_HAIR = [(0.05, 0.05, 0.06), (0.08, 0.10, 0.14), (0.10, 0.16, 0.26), (0.16, 0.26, 0.40),
         (0.35, 0.55, 0.72), (0.12, 0.22, 0.50), (0.55, 0.55, 0.58), (0.80, 0.80, 0.80)]
_IRIS = [(0.08, 0.12, 0.20), (0.10, 0.22, 0.35), (0.35, 0.30, 0.20), (0.45, 0.40, 0.25), (0.25, 0.40, 0.30)]


def _n(rng, sd, lo=-2.5, hi=2.5):
    return float(np.clip(rng.standard_normal(), lo, hi) * sd)


def sample_identity(rng: np.random.Generator) -> Identity:
    return Identity(
        face_width=1 + _n(rng, 0.05), face_length=1 + _n(rng, 0.05), jaw_width=1 + _n(rng, 0.07),
        chin_width=1 + _n(rng, 0.12), forehead=1 + _n(rng, 0.05), head_depth=1 + _n(rng, 0.05),
        eye_size=1 + _n(rng, 0.07), eye_spacing=1 + _n(rng, 0.04), eye_tilt=_n(rng, 0.015),
        eye_height=1 + _n(rng, 0.15), nose_length=1 + _n(rng, 0.07), nose_width=1 + _n(rng, 0.12),
        nose_height=1 + _n(rng, 0.15), mouth_width=1 + _n(rng, 0.07), mouth_y=_n(rng, 0.03),
        upper_lip=1 + _n(rng, 0.2), lower_lip=1 + _n(rng, 0.2), brow_height=_n(rng, 0.03),
        brow_arch=1 + _n(rng, 0.25), brow_thickness=1 + _n(rng, 0.25), cheeks=1 + _n(rng, 0.4),
        chin_depth=1 + _n(rng, 0.3), eye_asym=_n(rng, 0.012), brow_asym=_n(rng, 0.02),
        # Noses, lips and chins shallower and deeper than the canonical mesh (drawn last so that the
        # draws before it, and so every other identity trait, stay as they were for a seed).
        midface=1 + _n(rng, 0.3))


def sample_expression(rng: np.random.Generator) -> Expression:
    def eye():
        r = rng.random()
        # Closed and half-closed lids are over-represented (real clips blink ~5% of frames): a model
        # that rarely saw them keeps its eye points open (v0.1.0's eyes closed only ~25%).
        if r < 0.25:
            return float(rng.uniform(0.0, 0.08))        # closed
        if r < 0.45:
            return float(rng.uniform(0.08, 0.6))        # half
        if r < 0.88:
            return float(rng.uniform(0.6, 1.1))         # open
        return float(rng.uniform(1.1, 1.4))             # wide
    left = eye()
    r = rng.random()
    right = left + _n(rng, 0.08) if r < 0.7 else (eye() if r < 0.85 else float(rng.uniform(0, 0.08)) if left > 0.5 else float(rng.uniform(0.7, 1.1)))
    r = rng.random()
    jaw = 0.0 if r < 0.45 else float(rng.uniform(0.0, 0.45)) if r < 0.8 else float(rng.uniform(0.45, 1.0))
    r = rng.random()
    smile = float(rng.uniform(0.3, 1.0)) if r < 0.35 else float(rng.uniform(-0.6, -0.15)) if r < 0.45 else _n(rng, 0.1)
    brows = []
    r = rng.random()
    b = float(rng.uniform(0.3, 1.0)) if r < 0.3 else float(rng.uniform(-1.0, -0.3)) if r < 0.5 else _n(rng, 0.15)
    for _ in range(2):
        brows.append(float(np.clip(b + (_n(rng, 0.3) if rng.random() < 0.2 else _n(rng, 0.05)), -1, 1)))
    return Expression(
        eye_open_left=float(np.clip(left, 0, 1.4)), eye_open_right=float(np.clip(right, 0, 1.4)),
        # Real smiles usually part the lips over the teeth. Session 30: with 65 % of broad smiles a toothy opening was
        # rare and the face model read one at about half its gap, on renders as on AFW; with half the other faces'
        # lips apart too (FT), it learnt to read real closed lips apart.
        jaw_open=jaw, lip_part=float(rng.uniform(0.3, 1)) if rng.random() < (0.9 if smile > 0.3 else 0.2) else 0.0,
        smile=smile, smile_asym=_n(rng, 0.15, -2, 2), pucker=float(rng.uniform(0.3, 1)) if rng.random() < 0.12 else 0.0,
        brow_left=brows[0], brow_right=brows[1], brow_frown=float(rng.uniform(0.2, 1)) if rng.random() < 0.2 else 0.0,
        gaze_yaw=_n(rng, 12), gaze_pitch=_n(rng, 8))


def sample_look(rng: np.random.Generator) -> Look:
    t = rng.beta(1.2, 1.2)
    skin = _SKIN_LIGHT * (1 - t) + _SKIN_DARK * t
    skin = skin * (1 + rng.normal(0, 0.04, 3)) * rng.uniform(0.9, 1.1)
    hair = np.asarray(_HAIR[rng.integers(len(_HAIR))]) * rng.uniform(0.8, 1.2)
    r = rng.random()
    style = "bald" if r < 0.08 else "long" if r < 0.4 else "short"
    fh = "none"
    if rng.random() < 0.3:
        fh = ["stubble", "moustache", "beard", "goatee"][rng.integers(4)]
    lip = skin * np.array([0.78, 0.72, 1.0]) * rng.uniform(0.75, 1.0)
    if rng.random() < 0.15:
        lip = np.array([0.2, 0.15, 0.6]) * rng.uniform(0.6, 1.1)     # lipstick
    return Look(
        skin=tuple(np.clip(skin, 0.05, 1)), skin_detail=float(rng.uniform(0.3, 1.5)), flush=float(rng.uniform(0, 0.5)),
        freckles=float(rng.uniform(0, 1)) if rng.random() < 0.15 else 0.0, age=float(rng.beta(1.2, 2.5)), eye_shadow=float(rng.uniform(0.0, 0.3)),
        lip_color=tuple(np.clip(lip, 0, 1)), lip_strength=float(rng.uniform(0.4, 0.9)),
        brow_color=tuple(np.clip(hair * rng.uniform(0.5, 1.0), 0, 1)), brow_density=float(rng.uniform(0.45, 1.0)),
        lashes=float(rng.uniform(0.2, 1.0)), hair_color=tuple(np.clip(hair, 0, 1)), hair_style=style,
        hair_volume=float(rng.uniform(0.0, 0.35)), hairline=float(rng.uniform(-0.95, -0.62)),
        hair_recess=float(rng.uniform(0.0, 0.3)), hair_length=float(rng.uniform(0.6, 3.0)), hair_open=float(rng.uniform(68, 100)), sideburns=float(rng.uniform(0.3, 1.2)), facial_hair=fh,
        iris_color=tuple(np.asarray(_IRIS[rng.integers(len(_IRIS))]) * rng.uniform(0.7, 1.2)),
        iris_size=float(rng.uniform(0.9, 1.1)), pupil=float(rng.uniform(0.3, 0.55)),
        # Real whites are dim: the 90th-percentile gray inside AFW's open eyes over a cheek patch below is
        # 0.53 / 0.90 / 1.24 (p10 / median / p90, validation half); U(0.75, 1.0) rendered 0.84 / 1.13 / 1.89,
        # this range 0.63 / 0.94 / 1.35 (session 27, docs/model.md). One draw, as before: the rest is unchanged.
        sclera=float(rng.uniform(0.2, 0.6)),
        teeth_show=float(rng.uniform(0.2, 1.2)), neck_width=float(rng.uniform(0.85, 1.15)),
        shirt_color=tuple(rng.uniform(0.05, 0.9, 3)),
        # Real necks show 0.5-1.5 U of skin below the chin, in a shadow of varying depth (often
        # none in frontal light), in the face's own skin.
        neck_length=float(rng.uniform(0.0, 1.2)),
        neck_shadow=float(rng.uniform(0.0, 0.1) if rng.random() < 0.3 else rng.uniform(0.1, 0.6)),
        neck_tone=float(rng.uniform(0.85, 1.02)))


def sample_face(rng: np.random.Generator) -> FaceParams:
    """A random identity, expression, pose, look, lighting and scene."""
    ident = sample_identity(rng)
    expr = sample_expression(rng)
    look = sample_look(rng)
    yaw = float(rng.uniform(-75, 75)) if rng.random() < 0.45 else _n(rng, 18, -3, 3)
    pitch = float(rng.uniform(-40, 40)) if rng.random() < 0.25 else _n(rng, 12, -3, 3)
    roll = float(rng.uniform(-30, 30)) if rng.random() < 0.2 else _n(rng, 8, -3, 3)
    lighting = Lighting(
        azimuth=float(rng.uniform(-90, 90)), elevation=float(rng.uniform(-25, 70)), key=float(rng.uniform(0.5, 1.2)),
        ambient=float(rng.uniform(0.25, 0.7)), warmth=float(rng.uniform(-1, 1)),
        ambient_tint=tuple(rng.uniform(0.9, 1.1, 3)), specular=float(rng.uniform(0.02, 0.4)),
        shininess=float(rng.uniform(8, 40)), shadow=float(rng.uniform(0.4, 1.0)) if rng.random() < 0.4 else 0.0,
        shadow_softness=float(rng.choice([0.0, rng.uniform(0.5, 3.0)])))
    scene = Scene(
        background=str(rng.choice(["plain", "gradient", "clutter", "noise", "stripes", "mixed"], p=[0.08, 0.15, 0.3, 0.2, 0.07, 0.2])),
        distractors=int(rng.integers(1, 3)) if rng.random() < 0.12 else 0,
        glasses=bool(rng.random() < 0.18), glasses_color=tuple(rng.uniform(0, 0.6, 3)), glasses_shape=float(rng.random()),
        hand=bool(rng.random() < 0.1), bars=int(rng.integers(1, 3)) if rng.random() < 0.1 else 0,
        skin_backdrop=float(rng.uniform(0.4, 0.85)) if rng.random() < 0.25 else 0.0)
    distance = float(np.exp(rng.uniform(np.log(4.5), np.log(25.0))))
    seed = int(rng.integers(2**31))
    # Drawn last, so that every other parameter of a sample is what it was before temples existed.
    ident.temples = float(rng.uniform(0.0, 0.4))
    # Full faces (jowls, a double chin) are common in photos: AFW's largest jaw errors (session 10).
    full = rng.random() < FULL_SHARE
    ident.fullness = float(rng.uniform(0.15, 1.0)) if full else 0.0
    # Beards with volume (1-3 cm) hide the jaw line under the outline: AFW's bearded faces read the
    # jaw and mouth low (session 11). Drawn last, like fullness, for the same reason.
    look.beard_volume = float(rng.uniform(0.1, 0.3)) if look.facial_hair in ("beard", "goatee") and rng.random() < 0.7 else 0.0
    # The caruncle and plica fill the inner few millimetres of a real eye's opening (session 14).
    # From the face's own seed, not rng: the faces sampled after this one stay what they were.
    look.caruncle = float(np.random.default_rng([seed, 1]).uniform(0.1, 0.22))
    _frame_head(look, np.random.default_rng([seed, 2]))
    lighting = _light_like_photos(lighting, np.random.default_rng([seed, 3]))
    # Sunglasses: a third of the glasses have dark lenses (AFW 0174 was lost in detect mode; the renders' lenses
    # were all clear). From the face's own seed, like the caruncle.
    sun = np.random.default_rng([seed, 4])
    if scene.glasses and sun.random() < SUNGLASSES_SHARE:
        scene.glasses_dark = float(sun.uniform(0.75, 0.97))
    return FaceParams(ident, expr, look, lighting, scene, yaw, pitch, roll, camera_distance=distance, seed=seed)


# Share of faces lit as most photos are (session 37): the key light near the camera's axis (azimuth N(0, PHOTO_AZIMUTH_SD)
# degrees, elevation -5..30) with more ambient (0.45-0.8). Before, every face's key light came from anywhere within 90
# degrees of the axis, so the renders' cheeks differed left to right by 0.44 of their mean gray (median; frontal faces
# 0.50), AFW's validation half's by 0.14 (frontal 0.125); with this share 300 renders give 0.15 (frontal 0.13), and the
# spread of gray within a cheek over its mean 0.20 (AFW 0.20; before 0.26).
PHOTO_LIGHT_SHARE = 0.8
PHOTO_AZIMUTH_SD = 8.0


def _light_like_photos(lighting: Lighting, rng: np.random.Generator) -> Lighting:
    """``lighting``, or for PHOTO_LIGHT_SHARE of faces a key light near the camera's axis and more ambient. From the
    face's own seed, so every other parameter of every face is unchanged."""
    if rng.random() >= PHOTO_LIGHT_SHARE:
        return lighting
    return replace(lighting, azimuth=float(np.clip(rng.normal(0, PHOTO_AZIMUTH_SD), -90, 90)),
                   elevation=float(rng.uniform(-5, 30)), ambient=float(rng.uniform(0.45, 0.8)))


HEADWEAR_SHARE = 0.3        # faces in a cap, knitted hat, brimmed hat or hood
HEADWEAR_KINDS, HEADWEAR_P = ("cap", "beanie", "brim", "hood"), (0.3, 0.3, 0.15, 0.25)
FRAMING_SHARE = 0.4         # long hair that falls beside the cheeks rather than behind the ears
SUNGLASSES_SHARE = 1 / 3    # of the faces with glasses (session 39: AFW 0174, behind dark lenses)


def _frame_head(look: Look, rng: np.random.Generator) -> None:
    """What frames the face in real photos besides short hair (session 26): headwear, and long hair
    that hangs in front of the ears, over the jaw's ends. AFW's faces read too large in wide crops are
    mostly in hats and hoods or framed by hair; renders before had neither (long hair only behind the
    ears, hair_open 68-100 degrees). From the face's own seed, so other faces are unchanged."""
    if look.hair_style == "long" and rng.random() < FRAMING_SHARE:
        look.hair_open = float(rng.uniform(38, 68))
    if rng.random() >= HEADWEAR_SHARE:
        return
    kind = str(rng.choice(HEADWEAR_KINDS, p=HEADWEAR_P))
    dark = rng.random() < 0.5
    color = rng.uniform(0.02, 0.25, 3) if dark else rng.uniform(0.1, 0.9, 3)
    look.headwear, look.headwear_color = kind, tuple(float(c) for c in color)
    look.headwear_fit = float(rng.uniform(0.03, 0.1) if kind != "hood" else rng.uniform(0.1, 0.3))
    # Front edge: a cap or hat on the forehead, a beanie down to near the brows, a hood's opening at the hairline.
    # All four are drawn, so the draws after it do not depend on the kind.
    look.headwear_edge = float({"cap": rng.uniform(-0.8, -0.5), "beanie": rng.uniform(-0.7, -0.35),
                                "brim": rng.uniform(-0.85, -0.55), "hood": rng.uniform(-0.95, -0.55)}[kind])
    look.brim = float(rng.uniform(0.45, 0.9) if kind == "cap" else rng.uniform(0.3, 1.1) if kind == "brim" else 0.0)
    look.brim_tilt = float(rng.uniform(0.0, 0.45) if kind == "cap" else rng.uniform(-0.2, 0.35))
    look.hood_open = float(rng.uniform(35, 75))


def neutral_face() -> FaceParams:
    """The mean face, frontal, plain background (for tests and documentation)."""
    return FaceParams()


__all__ = ["FaceParams", "Identity", "Expression", "Look", "Lighting", "Scene", "sample_face", "render",
           "landmarks_3d", "neutral_face", "replace"]
