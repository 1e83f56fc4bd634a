"""The parametric head: shape, expression, the 68 landmarks, and surface sampling.

Units: U = the distance between the outer eye corners of the mean face (about 90 mm).
Head coordinates follow the camera's convention when the face looks at it: x to the image's
right, y down, z away from the camera (the nose tip has the most negative z). The origin is the
midpoint of the outer eye corners projected on the head's vertical axis.

The head is a stack of horizontal elliptic sections indexed by an angle ``alpha`` (0 at the crown,
pi at the bottom of the chin) and a longitude ``theta`` (0 = front, +pi/2 = the image-right side):

    x = W(y) sin(theta),   z = zc(y) - D(y) cos(theta),   then z -= relief(x, y) on the face.

The relief only moves points along z, so on the neutral face the frontal view of the surface
point at chart coordinates (x, y) is exactly (x, y). The 68 points are defined in that chart with
300-W proportions (measured on real faces: mouth width / eye-corner distance 0.65, brow peak 0.27
above the eye corners, brows on their upper edge), put on the 3D surface, and moved by the same
expression deformation as the skin, so they are exact by construction. Jaw points follow the
visible silhouette: each is the first point, walking outwards along its own section, where the
surface turns away from the camera (landmark marching).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

# ---------------------------------------------------------------------------------------------
# Profiles of the mean head, as knots (y, value). Widths and depths are divided by the section
# envelope sin(alpha) at build time so that the crown and the chin bottom close smoothly.
# The lower face (mouth line to chin) is drawn at LOWER_FACE of its first design: anthropometric
# norms put stomion-menton near 0.5 and nasion-menton near 1.33 outer-eye-corner distances (Farkas),
# and the first design's chin sat 0.09 U too low (the model card's AFW breakdown found the same bias).
MOUTH_LINE, LOWER_FACE = 0.785, 0.86


def _lower(y):
    return y if y <= MOUTH_LINE else MOUTH_LINE + (y - MOUTH_LINE) * LOWER_FACE


def _knots(rows):
    return [(_lower(y), v) for y, v in rows]


Y_TOP, Y_BOTTOM = -1.45, _lower(1.43)
_Y_MID, _H_HALF = (Y_TOP + Y_BOTTOM) / 2, (Y_BOTTOM - Y_TOP) / 2

# Frontal half-width of the head: below the eyes this is the 300-W jaw outline. Since session 7 the
# knots below the eyes are set so that the rendered population, seen frontally in perspective,
# matches the mean 68-point face of real photos (OpenFace's published alignment template, the mean of
# dlib's points on LFW) at every jaw point within 1-3 %: before, perspective made our jaws 7-16 %
# narrower than real ones (the chin's sides 30 %), and the model read real faces, wider for their eyes,
# as larger faces: eyes spread apart and the jaw low on AFW (docs/model.md).
_WIDTH = _knots([(-1.45, 0.0), (-1.35, 0.40), (-1.2, 0.60), (-1.0, 0.73), (-0.7, 0.81), (-0.4, 0.84),
                 (0.025, 0.900), (0.246, 0.877), (0.47, 0.853), (0.689, 0.812), (0.894, 0.727),
                 (1.074, 0.585), (1.227, 0.407), (1.352, 0.263), (1.40, 0.13), (1.43, 0.0)])
# z of the front (face) and of the back of each section, before the facial relief. Since session 9
# the chin comes forward: the soft-tissue chin lies near the vertical through the nasion, so the
# 300-W chin point (where the chin turns under, a little behind pogonion) sits about 0.05 U in front
# of the outer eye corners; the first design put it 0.145 U behind them, and turned real faces' chins
# were read on the wrong side of the midline (docs/model.md, "What the errors say").
_FRONT = _knots([(-1.45, 0.05), (-1.3, -0.45), (-1.0, -0.80), (-0.6, -0.97), (-0.3, -1.03), (0.0, -1.0),
                 (0.4, -1.0), (0.8, -1.0), (1.1, -1.025), (1.3, -1.04), (1.43, -0.95)])
_BACK = _knots([(-1.45, 0.05), (-1.3, 0.6), (-1.0, 1.0), (-0.5, 1.18), (0.0, 1.15), (0.3, 1.0), (0.6, 0.9),
                (0.9, 0.75), (1.1, 0.30), (1.25, 0.0), (1.35, -0.42), (1.43, -0.95)])

# The midline in front of the face's first design (Identity.midface 1; 0 = before session 16): knots
# (height in nose-length units like the nose's profile, extra relief in U, the relief's half-width). Measured against
# MediaPipe's canonical face mesh (face_geometry/data/canonical_face_model.obj, Apache-2.0; its vertex
# coordinates in cm, read as figures only), whose midline lies this much further in front of the outer
# eye corners than the first design's: the nose dorsum 0.06-0.11 U, the tip 0.05 U, under the nose
# and the upper lip 0.07-0.10 U (the first design had a crease there). One 3D photogrammetry subject
# (Progress in Orthodontics 2013, 14:32) agrees on the subnasale: about 0.31 U in front of the outer
# eye corners, the first design 0.23. The nasion, the inner lips and the mouth corners already matched
# (within 0.03 U); the lower lip and the chin's underside did not (see _LOWER_MIDFACE). Why it
# matters: a nose 0.08 U too shallow moves by 0.08 sin(yaw) U less when the head turns, and on real
# turned faces the model put the nose and the mouth's midline 5-10 % of the eye-corner distance
# towards frontal (docs/model.md, session 15).
_MIDFACE = np.array([(-0.02, 0.0, 0.15), (0.03, 0.026, 0.15), (0.11, 0.060, 0.15), (0.19, 0.085, 0.15),
                     (0.27, 0.105, 0.15), (0.36, 0.092, 0.15), (0.435, 0.047, 0.15), (0.48, 0.030, 0.225),
                     (0.52, 0.030, 0.225), (0.59, 0.095, 0.30), (0.69, 0.090, 0.30), (0.725, 0.060, 0.30),
                     (0.76, 0.0, 0.30)]).T
# The nose's half-width at heights (nose-length units): the first design's, and twice it down to the
# tip with midface 1 (the canonical mesh's dorsum is flat-topped; the first design's was a ridge 0.1 U
# behind it 0.05 U off the midline). With both, the canonical mesh's surface from the eyes' lower lids
# to the upper lip is matched within 0.022 U rms at 39 of its vertices (0.082 U before).
# The lower face's share (session 17), bumps like _bump_table's, also scaled by Identity.midface: the mesh's
# lower lip stands 0.03-0.05 U further forward than the first design's and its chin is broader and fuller
# underneath (0.04 U at the menton, 0.07-0.11 U at its lower sides). Fit to the mesh's 50 vertices from the
# upper lip to the menton within 0.021 U rms (0.033 before). (amplitude, x sigma, height below the mouth
# line, y sigma); the lower lip is centred on its outer edge.
_LOWER_MIDFACE = ((0.05, 0.15, 0.11, 0.06), (0.11, 0.35, 0.46, 0.09))
_NOSE_SIGMA_Y = [-0.2, 0.1, 0.3, 0.45, 0.55]
_NOSE_SIGMA = np.array([[0.07, 0.062, 0.068, 0.085, 0.09], [0.14, 0.124, 0.136, 0.17, 0.09]])

# Full faces (Identity.fullness 1): soft tissue outside the jaw line. Jowls widen the outline from the
# cheeks down by up to FULL_JOWL U, and a double chin hangs the underside up to FULL_SAG U below the
# chin. The jaw points stay on the lean face's outline: 300-W annotators trace the jaw line on full
# faces, inside the face's silhouette (session 10's AFW sheet: the model, which had only seen lean
# renders whose outline is the jaw, put full faces' jaws on their silhouettes and necks).
FULL_JOWL, FULL_SAG, FULL_TUCK = 0.10, 0.12, 0.35   # TUCK: the sagging underside meets the neck further back
_JOWL_FROM, _SAG_FROM = 0.3, _lower(1.3)

# Heights (y) of the 17 jaw points on the mean face (0..8, mirrored for 9..16). The jaw's ends sat at
# eye level as in the template (0.01 U below the eye line; 0.04 U before session 7). Since session 31 the
# upper four sit 0.035, 0.035, 0.024 and 0.008 U higher: with our mean head fitted to a face's eyes and
# nose, AFW's validation labels put them that much higher than the renders' labels did, and the face
# model read real jaw ends where the renders had them (FJ, trained on renders with these heights: the
# jaw ends' offset on AFW 4.7 -> 1.5 %, docs/model.md, session 31).
_JAW_Y = np.array([_lower(y) for y in (-0.040, 0.211, 0.446, 0.681, 0.894, 1.074, 1.227, 1.352, 1.385)])

HINGE = np.array([0.0, 0.15, 0.10])          # jaw rotation axis (parallel to x), near the ear canal
JAW_MAX_ANGLE = np.radians(27.0)
LIP_PART_UPPER, LIP_PART_LOWER = 0.055, 0.075   # lips apart without the jaw, at lip_part 1 (U; see deform)
LIP_TAPER_DEPTH = 0.25   # below the slit, the lips' share of the jaw's turn is back to all of it (U; see lip_taper)


def _alpha_of_y(y):
    return np.arccos(np.clip((_Y_MID - np.asarray(y, dtype=np.float64)) / _H_HALF, -1.0, 1.0))


def _envelope(y):
    return np.sin(_alpha_of_y(y))


def smoothstep(e0, e1, x):
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _gauss(dx, sx, dy, sy):
    return np.exp(-((dx / sx) ** 2 + (dy / sy) ** 2))


class _Profile:
    """A smooth function of y from knots: linear interpolation on a fine grid, then Gaussian smoothing."""

    _STEP = (Y_BOTTOM - Y_TOP) / 1151
    # Far enough below Y_BOTTOM for the longest, fullest face; the points up to Y_BOTTOM are as before.
    _GRID = Y_TOP + _STEP * np.arange(int(round((Y_BOTTOM + 0.5 - Y_TOP) / _STEP)) + 1)

    def __init__(self, knots, smooth=0.06):
        ky, kv = np.array(knots, dtype=np.float64).T
        values = np.interp(self._GRID, ky, kv)
        step = self._STEP
        half = int(3 * smooth / step)
        kernel = np.exp(-0.5 * (np.arange(-half, half + 1) * step / smooth) ** 2)
        padded = np.pad(values, half, mode="edge")
        self.values = np.convolve(padded, kernel / kernel.sum(), mode="valid")

    def __call__(self, y):
        return np.interp(y, self._GRID, self.values)


# ---------------------------------------------------------------------------------------------
@dataclass
class Identity:
    """Face shape and proportions. Every factor is 1 (or 0 for offsets) on the mean face."""

    face_width: float = 1.0
    face_length: float = 1.0        # stretches everything below the eyes
    jaw_width: float = 1.0          # lower jaw (gonion to chin)
    chin_width: float = 1.0
    forehead: float = 1.0           # crown height
    head_depth: float = 1.0
    eye_size: float = 1.0
    eye_spacing: float = 1.0        # eye centres' distance from the midline
    eye_tilt: float = 0.0           # outer corner raised (+) in U
    eye_height: float = 1.0         # lid aperture height
    nose_length: float = 1.0
    nose_width: float = 1.0
    nose_height: float = 1.0        # protrusion
    mouth_width: float = 1.0
    mouth_y: float = 0.0            # offset of the mouth line (U, down +)
    upper_lip: float = 1.0
    lower_lip: float = 1.0
    brow_height: float = 0.0        # offset (U, up +)
    brow_arch: float = 1.0
    brow_thickness: float = 1.0
    cheeks: float = 1.0
    chin_depth: float = 1.0
    eye_asym: float = 0.0           # the image-right eye sits this much lower (U) than the left
    brow_asym: float = 0.0          # the image-right brow sits this much higher (U)
    temples: float = 0.0            # the outline above the eyes narrowed by this fraction (0.6 U up and above)
    fullness: float = 0.0           # 0 lean .. 1 full: jowls and a double chin outside the jaw line
    midface: float = 1.0            # the midline's relief beyond the first design (_MIDFACE); 0 = before session 16


# The lower lid's lift at a full smile, as a share of its drop below the closed line.
SMILE_LID_RAISE = 0.6


@dataclass
class Expression:
    """Eyes: 0 closed, 1 relaxed open, up to 1.35 wide. Others 0 = neutral."""

    eye_open_left: float = 1.0      # the eye on the image's left (points 36-41)
    eye_open_right: float = 1.0     # the eye on the image's right (points 42-47)
    jaw_open: float = 0.0           # 0..1 (1 = 27 degrees)
    lip_part: float = 0.0           # 0..1, lips apart without the jaw
    smile: float = 0.0              # -0.6 (frown, corners down) .. 1 (broad smile)
    smile_asym: float = 0.0         # -0.5..0.5, one corner more than the other
    pucker: float = 0.0             # 0..1
    brow_left: float = 0.0          # -1 lowered .. 1 raised
    brow_right: float = 0.0
    brow_frown: float = 0.0         # 0..1, inner brows down and together
    gaze_yaw: float = 0.0           # degrees, eyeball rotation
    gaze_pitch: float = 0.0

    @property
    def lid_raise(self) -> float:
        """How far a smile lifts the lower lids toward the closed line (0..1): the cheeks rise and narrow the
        eye from below while the upper lid stays (AFW's open eyes narrow as the mouth widens, renders before
        this did not: session 29, docs/model.md). From the smile alone, so no face draws anything new."""
        return SMILE_LID_RAISE * min(max(self.smile, 0.0), 1.0)


class HeadShape:
    """The geometry of one identity: section profiles and the chart layout of the features."""

    def __init__(self, ident: Identity):
        self.ident = ident
        i = ident
        fl = i.face_length

        def underside(y):  # 0 above the chin, 1 at its bottom: where a full face sags (down) and tucks (back)
            return smoothstep(_SAG_FROM, Y_BOTTOM, y)

        def below(y):  # stretch heights below the eyes by the face length; a full face's underside hangs
            y = y + i.fullness * FULL_SAG * underside(y)
            return y * fl if y > 0 else y * i.forehead if y < -0.3 else y

        width = []
        for y, w in _WIDTH:
            scale = i.face_width
            if y > 0.6:
                t = min(1.0, (y - 0.6) / 0.6)
                scale *= (1 - t) * i.jaw_width + t * i.chin_width * i.jaw_width
            if y < 0:
                # Real faces narrow above the cheekbones (minimum frontal breadth ~112 mm against ~137 mm
                # across the zygomatic arches, Farkas); a model that only saw straight temples places the
                # jaw's ends low on real faces (docs/model.md, "What the errors say").
                scale *= 1 - i.temples * min(1.0, -y / 0.6)
            jowl = i.fullness * FULL_JOWL * smoothstep(_JOWL_FROM, 0.9, y) * (w > 0)
            width.append((below(y), w * scale * (1.04 if y > -0.4 else 1.0) + jowl))   # perspective narrows the outline
        self.y_bottom = below(Y_BOTTOM)
        self.y_top = Y_TOP * i.forehead
        # Section envelope uses the identity's own extent.
        self._mid = (self.y_top + self.y_bottom) / 2
        self._half = (self.y_bottom - self.y_top) / 2
        ys = np.array([y for y, _ in width])
        env = np.maximum(self.envelope(ys), 0.12)
        self._w = _Profile([(y, w / e) for (y, w), e in zip(width, env)], smooth=0.05)
        def tuck(y, z):
            return z + i.fullness * FULL_TUCK * underside(y)

        front = [(below(y), tuck(y, z * (i.head_depth if y < 0 else 1.0))) for y, z in _FRONT]
        back = [(below(y), tuck(y, z * i.head_depth if z > 0 else z)) for y, z in _BACK]
        fy = np.array([y for y, _ in front])
        by = np.array([y for y, _ in back])
        yy = np.union1d(fy, by)
        zf = np.interp(yy, fy, [z for _, z in front])
        zb = np.interp(yy, by, [z for _, z in back])
        env = np.maximum(self.envelope(yy), 0.12)
        self._zc = _Profile(list(zip(yy, (zf + zb) / 2)), smooth=0.06)
        self._d = _Profile(list(zip(yy, (zb - zf) / 2 / env)), smooth=0.06)
        self._layout()

    def lean(self) -> "HeadShape":
        """This head without its fullness: its outline is the jaw line that the jaw points follow."""
        if self.ident.fullness == 0:
            return self
        if not hasattr(self, "_lean"):
            self._lean = HeadShape(replace(self.ident, fullness=0.0))
        return self._lean

    # -- sections ---------------------------------------------------------------------------
    def alpha_of_y(self, y):
        return np.arccos(np.clip((self._mid - np.asarray(y, dtype=np.float64)) / self._half, -1.0, 1.0))

    def y_of_alpha(self, alpha):
        return self._mid - self._half * np.cos(alpha)

    def envelope(self, y):
        return np.sin(self.alpha_of_y(y))

    def sections(self, y, env=None):
        """(half-width W, centre zc, half-depth D) of the sections at heights y."""
        env = self.envelope(y) if env is None else env
        return self._w(y) * env, self._zc(y), self._d(y) * env

    # -- chart layout (x, y of the neutral frontal face) --------------------------------------
    def _layout(self):
        i = self.ident
        fl = i.face_length
        self.eye_cx = 0.3575 * i.eye_spacing
        self.eye_hw = 0.1425 * i.eye_size
        self.eye_hu = 0.068 * i.eye_size * i.eye_height
        self.eye_hl = 0.036 * i.eye_size * i.eye_height
        self.eye_re = 0.16 * i.eye_size
        self.mouth_y = MOUTH_LINE * fl + i.mouth_y
        # Outer lip corner. Neutral mouth / eye-corner distance is 0.61, so that with the sampled
        # smiles the population mean is 0.65 as on real faces (docs/renderer.md).
        self.mouth_xc = 0.309 * i.mouth_width
        self.mouth_xs = 0.80 * self.mouth_xc        # end of the slit (inner corner)
        self.lip_u = 0.075 * i.upper_lip
        self.lip_l = 0.11 * i.lower_lip
        self.nose_len = 0.43 * fl * i.nose_length
        self.brow_outer = 0.667 * i.eye_spacing ** 0.5 * (0.6 + 0.4 * i.eye_size)
        self.brow_inner = 0.148 * i.eye_spacing
        self.brow_y = 0.012 - i.brow_height          # population mean brow peak 0.27 (raised brows are common)
        self._bumps = self._bump_table()
        # Eyeball centres: just deep enough that the lids wrap them.
        self.eye_center = {}
        for s in (-1, 1):
            cx, cy = s * self.eye_cx, self.eye_chord_y(s, 0.5)
            z_skin = self._static_z(np.array([cx]), np.array([cy]))[0]
            self.eye_center[s] = np.array([cx, cy - 0.008, z_skin - 0.045 + self.eye_re])

    def eye_corners(self, s):
        """(outer, inner) corner chart points of the eye on side s (-1 image-left, +1 image-right)."""
        i = self.ident
        dy = s * i.eye_asym / 2
        outer = np.array([s * (self.eye_cx + self.eye_hw), 0.009 - i.eye_tilt / 2 + dy])
        inner = np.array([s * (self.eye_cx - self.eye_hw), 0.024 + i.eye_tilt / 2 + dy])
        return outer, inner

    def eye_chord_y(self, s, t):
        outer, inner = self.eye_corners(s)
        return outer[1] + (inner[1] - outer[1]) * t

    @staticmethod
    def _lid_bump(t):
        t = np.clip(t, 0.0, 1.0)
        return (4.0 * t * (1.0 - t)) ** 0.7

    def lids(self, s, t, openness, lid_raise=0.0):
        """Upper and lower lid margins (chart y) at fraction t from the outer (0) to the inner (1) corner;
        ``lid_raise`` lifts the lower one that share of the way to the closed line (Expression.lid_raise)."""
        b = self._lid_bump(t)
        chord = self.eye_chord_y(s, t)
        closed = chord + 0.3 * self.eye_hl * b
        o = max(float(openness), 0.0)
        upper = closed - o * (self.eye_hu + 0.3 * self.eye_hl) * b
        lower = closed + 0.7 * self.eye_hl * b * min(o, 1.0) ** 0.4 * (1 + 0.15 * max(o - 1, 0)) * (1 - lid_raise)
        return upper, lower

    def eye_x(self, s, t):
        outer, inner = self.eye_corners(s)
        return outer[0] + (inner[0] - outer[0]) * t

    def eye_t(self, s, x):
        outer, inner = self.eye_corners(s)
        return (x - outer[0]) / (inner[0] - outer[0])

    def brow_upper(self, s, t):
        """Upper edge of the brow (chart y) at fraction t from the outer (0) to the inner (1) end."""
        a = 0.093 * self.ident.brow_arch
        return (self.brow_y - s * self.ident.brow_asym / 2 + (-0.145 + (-0.175 + 0.145) * t)
                - a * np.sin(np.pi * np.clip(t, 0, 1)) ** 0.5)

    def brow_x(self, s, t):
        return s * (self.brow_outer + (self.brow_inner - self.brow_outer) * t)

    def brow_thickness(self, t):
        return (0.035 + 0.035 * t) * self.ident.brow_thickness

    def slit_y(self, x):
        return self.mouth_y - 0.012 * (np.asarray(x) / self.mouth_xs) ** 2

    def lip_outer(self, x):
        """Outer upper and lower lip contours (chart y) at x (|x| <= mouth_xc)."""
        u = np.clip(np.abs(x) / self.mouth_xc, 0.0, 1.0)
        bow = np.interp(u, [0.0, 0.23, 0.59, 0.85, 1.0], [0.84, 1.09, 0.79, 0.42, 0.0])
        low = np.interp(u, [0.0, 0.24, 0.6, 0.85, 1.0], [1.0, 0.96, 0.72, 0.40, 0.0])
        base = self.mouth_y - 0.012 * u ** 2
        return base - self.lip_u * bow, base + self.lip_l * low

    # -- the surface ----------------------------------------------------------------------------
    def relief(self, x, y):
        """Facial relief toward the camera (U) at chart points; zero far from the face."""
        i = self.ident
        ax = np.abs(x)
        nl = self.nose_len / 0.43
        ny = y / nl
        h = np.interp(ny, [-0.25, -0.05, 0.05, 0.25, 0.40, 0.445, 0.50, 0.56, 0.62],
                      [0.0, 0.075, 0.09, 0.16, 0.25, 0.26, 0.20, 0.08, 0.0]) * i.nose_height
        sig = np.interp(ny, _NOSE_SIGMA_Y, _NOSE_SIGMA[0] + i.midface * (_NOSE_SIGMA[1] - _NOSE_SIGMA[0])) * i.nose_width
        r = h * np.exp(-(x / sig) ** 2)
        if i.midface:
            ky, kd, ks = _MIDFACE
            r += i.midface * np.interp(ny, ky, kd, 0.0, 0.0) * np.exp(-(x / np.interp(ny, ky, ks)) ** 2)
        r += 0.05 * np.exp(-((y + 0.17 - self.brow_y * 0.5) / 0.1) ** 2) * np.exp(-(x / 0.6) ** 4)   # brow ridge
        # The Gaussian bumps (_bump_table), all at once: (N, K), weighted by their amplitudes.
        a, cx, sx, cy, sy = self._bumps
        dx = (ax[..., None] - cx) / sx
        dy = (y[..., None] - cy) / sy
        r += np.exp(-(dx * dx + dy * dy)) @ a
        return r

    def _bump_table(self):
        """(amplitude, x centre, x sigma, y centre, y sigma) of the facial bumps (|x| is used, all are
        symmetric): alae, eye sockets, cheekbones, zygoma and temples (a flatter face front), upper
        lip, philtrum, lower lip, labiomental groove, chin, and the lower face's midline share."""
        i = self.ident
        nl, nw, my = self.nose_len / 0.43, i.nose_width, self.mouth_y
        rows = [
            (0.085 * i.nose_height, 0.12 * nw, 0.055 * nw, 0.50 * nl, 0.05 * nl),
            (-0.10, self.eye_cx, 0.17, 0.0, 0.13),
            (0.045 * i.cheeks, 0.52, 0.16, 0.33 * i.face_length, 0.14),
            (0.09, 0.66, 0.16, 0.12, 0.32),
            (0.055 * i.upper_lip, 0.0, 0.30 * i.mouth_width, my - 0.06, 0.07),
            (-0.012, 0.0, 0.03, my - 0.15, 0.06),
            (0.05 * i.lower_lip, 0.0, 0.26 * i.mouth_width, my + 0.08, 0.07),
            (-0.02, 0.0, 0.25, my + 0.22 * LOWER_FACE, 0.05),
            (0.05 * i.chin_depth, 0.0, 0.25 * i.chin_width, my + 0.40 * LOWER_FACE, 0.12 * LOWER_FACE),
        ] + [(i.midface * a, 0.0, sx, my + dy, sy) for a, sx, dy, sy in _LOWER_MIDFACE]
        return tuple(np.array(c, np.float64) for c in zip(*rows))

    def _static_z(self, x, y):
        """z of the neutral skin at chart points on the front (no eyeball wrap)."""
        w, zc, d = self.sections(y)
        s = np.clip(x / np.maximum(w, 1e-6), -1, 1)
        return zc - d * np.sqrt(1 - s * s) - self.relief(x, y)

    def eye_wrap(self, x, y, z):
        """Lids bulge over the eyeballs: the skin is in front of each eyeball by the lid thickness."""
        for s in (-1, 1):
            c = self.eye_center[s]
            re = self.eye_re + 0.012
            dx, dy = x - c[0], y - c[1]
            q = re * re - dx * dx - dy * dy
            sel = q > 0
            if not np.any(sel):
                continue
            zeye = c[2] - np.sqrt(np.maximum(q[sel], 0))
            a, b = z[sel], zeye
            k = 0.03
            hh = np.clip(0.5 + 0.5 * (b - a) / k, 0, 1)
            z[sel] = b * (1 - hh) + a * hh - k * hh * (1 - hh)    # smooth minimum
        return z

    def points(self, theta, y, env=None):
        """Neutral surface points (..., 3) and chart x at section longitude theta, height y."""
        w, zc, d = self.sections(y, env)
        st, ct = np.sin(theta), np.cos(theta)
        x = w * st
        z = zc - d * ct
        front = smoothstep(0.25, 0.6, ct)
        sel = front > 0
        if np.any(sel):
            z[sel] -= self.relief(x[sel], y[sel]) * front[sel]
            z[sel] = self.eye_wrap(x[sel], y[sel], z[sel])
        return np.stack([x, y, z], axis=-1), x

    def theta_of_x(self, x, y):
        w, _, _ = self.sections(y)
        return np.arcsin(np.clip(x / np.maximum(w, 1e-6), -1, 1))

    # -- expressions ------------------------------------------------------------------------------
    def jaw_weight(self, x, y):
        """1 on the jaw side of the mouth slit and its extension toward the ears, 0 above; a hard step
        along the slit (so the lips part) and a smooth transition beyond the mouth corners."""
        ax = np.abs(x)
        xs = self.mouth_xs
        line = np.where(ax <= xs, self.slit_y(np.minimum(ax, xs)),
                        self.slit_y(xs) - 0.9 * (ax - xs))
        band = np.where(ax > xs, 0.1 + 0.6 * (ax - xs), 1e-4)
        line = np.maximum(line, HINGE[1] + 0.1)
        return smoothstep(-1.0, 1.0, (y - line) / band)

    def lip_taper(self, x, y):
        """The share of the jaw's turn that skin near the slit takes: all of it mid-mouth, none at the inner
        corners, where the lips stay joined, so an open mouth is a lens and not a box (session 30: the renders'
        open mouths had straight sides). All of it again LIP_TAPER_DEPTH below the slit and beyond the mouth."""
        t = np.abs(x) / self.mouth_xs
        corner = np.where(t <= 1.0, t ** 3, 1.0 - smoothstep(1.0, 1.2, t))
        below = y - self.slit_y(np.minimum(np.abs(x), self.mouth_xs))
        return 1.0 - corner * (1.0 - smoothstep(0.0, LIP_TAPER_DEPTH, below))

    def deform(self, p, x, y, e: Expression, w_jaw=None):
        """Apply the expression to surface points p (..., 3) with chart coordinates (x, y)."""
        out = p.copy()
        ax = np.abs(x)
        side = np.where(x >= 0, 1.0, -1.0)
        my = self.mouth_y
        # Wide enough that every field below is negligible at the mask's edge (no creases).
        mouth = (ax < 1.05) & (y > -0.2) & (y < my + 0.65)
        if np.any(mouth) and (e.smile or e.pucker or e.lip_part):
            xm, ym, sm_side = x[mouth], y[mouth], side[mouth]
            d = np.zeros(xm.shape + (3,))
            sm = e.smile * (1 + e.smile_asym * sm_side)
            g = _gauss(np.abs(xm) - self.mouth_xc, 0.2, ym - my, 0.18)
            grow = np.where(sm > 0, 0.07, 0.02)
            d[..., 0] += sm_side * grow * sm * g
            d[..., 1] += -0.08 * sm * g
            d[..., 2] += 0.04 * sm * g
            gc = _gauss(np.abs(xm) - 0.42, 0.18, ym - 0.42 * self.ident.face_length, 0.18) * np.maximum(sm, 0)
            d[..., 1] -= 0.03 * gc
            d[..., 2] -= 0.03 * gc
            gm = _gauss(xm, 0.35, ym - my, 0.2)
            d[..., 0] -= 0.35 * e.pucker * xm * gm
            d[..., 2] -= 0.07 * e.pucker * gm
            if e.lip_part:
                # At 1 the upper lip rises over the upper incisors' crowns and the lower lip drops
                # off the lower ones: 0.13 U (about 12 mm) between the lips, a toothy smile's gap
                # (crowns about 10 / 8 mm). Was 0.07 U: a sliver of teeth where real smiles show a band.
                wj = self.jaw_weight(xm, ym)
                gl = _gauss(xm, 0.28, ym - my, 0.12)
                d[..., 1] += e.lip_part * gl * (LIP_PART_LOWER * wj - LIP_PART_UPPER * (1 - wj))
            out[mouth] += d
        brows = (y < 0.05) & (y > -0.9) & (ax < 1.05)
        if np.any(brows) and (e.brow_left or e.brow_right or e.brow_frown):
            xb, yb, sb = x[brows], y[brows], side[brows]
            above = smoothstep(-0.02, -0.12, yb)
            b = np.where(sb < 0, e.brow_left, e.brow_right)
            g = _gauss(np.abs(xb) - 0.40, 0.32, yb + 0.22, 0.2) * above
            out[brows, 1] += -0.075 * b * g
            gf = _gauss(np.abs(xb) - 0.17, 0.13, yb + 0.2, 0.13) * above * e.brow_frown
            out[brows, 0] += -sb * 0.035 * gf
            out[brows, 1] += 0.04 * gf
        if e.jaw_open > 0:
            w = self.jaw_weight(x, y) if w_jaw is None else w_jaw
            sel = w > 0
            a = w[sel] * self.lip_taper(x[sel], y[sel]) * e.jaw_open * JAW_MAX_ANGLE
            out[sel] = rotate_jaw(out[sel], a)
        return out


def rotate_jaw(p, angle):
    """Rotate points about the jaw hinge (opening moves the chin down and back)."""
    ca, sa = np.cos(angle), np.sin(angle)
    dy, dz = p[..., 1] - HINGE[1], p[..., 2] - HINGE[2]
    out = p.copy()
    out[..., 1] = HINGE[1] + dy * ca - dz * sa
    out[..., 2] = HINGE[2] + dy * sa + dz * ca
    return out


# ---------------------------------------------------------------------------------------------
# The 68 points (everything but the jaw) as chart points. Inner-lip points carry the side of the
# slit they sit on (so the jaw opening moves the lower ones only).
_EPS = 1e-4


def chart_points(head: HeadShape, e: Expression) -> tuple[np.ndarray, np.ndarray]:
    """(68, 2) chart coordinates of points 17..67 (jaw rows are filled later) and a jaw-weight
    override per point (nan = compute from the chart)."""
    pts = np.zeros((68, 2))
    wj = np.full(68, np.nan)
    # Brows: 17-21 image-left (outer -> inner), 22-26 image-right (inner -> outer).
    tb = np.linspace(0.0, 1.0, 5)
    for k, t in enumerate(tb):
        pts[17 + k] = head.brow_x(-1, t), head.brow_upper(-1, t)
        pts[26 - k] = head.brow_x(1, t), head.brow_upper(1, t)
    # Nose bridge 27-30 and base 31-35.
    nl = head.nose_len
    for k in range(4):
        pts[27 + k] = 0.0, -0.01 + (nl + 0.01) * k / 3
    nw, ns = head.ident.nose_width, nl / 0.43
    base = [(-0.16, 0.525), (-0.08, 0.555), (0.0, 0.58), (0.08, 0.555), (0.16, 0.525)]
    for k, (bx, by) in enumerate(base):
        pts[31 + k] = bx * nw, by * ns
    # Eyes.
    def eye(s, openness, idx_outer, idx_up, idx_inner, idx_low):
        outer, inner = head.eye_corners(s)
        pts[idx_outer], pts[idx_inner] = outer, inner
        for t, iu, il in zip((1 / 3, 2 / 3), idx_up, idx_low):
            up, lo = head.lids(s, t, openness, e.lid_raise)
            pts[iu] = head.eye_x(s, t), up
            pts[il] = head.eye_x(s, t), lo
    eye(-1, e.eye_open_left, 36, (37, 38), 39, (41, 40))
    eye(1, e.eye_open_right, 45, (44, 43), 42, (46, 47))
    # Mouth, outer 48-59 clockwise from the image-left corner, inner 60-67.
    xc, xs = head.mouth_xc, head.mouth_xs
    for idx, fx in zip(range(48, 55), (-1.0, -0.59, -0.23, 0.0, 0.23, 0.59, 1.0)):
        x = fx * xc
        up, lo = head.lip_outer(x)
        pts[idx] = x, (up if abs(fx) < 1 else head.slit_y(np.sign(fx) * xs) - 0.005)
    for idx, fx in zip(range(55, 60), (0.6, 0.24, 0.0, -0.24, -0.6)):
        x = fx * xc
        pts[idx] = x, head.lip_outer(x)[1]
    pts[60] = -xs, head.slit_y(xs)
    pts[64] = xs, head.slit_y(xs)
    for idx, fx in zip((61, 62, 63), (-0.23, 0.0, 0.23)):
        pts[idx] = fx * xc, head.slit_y(fx * xc) - _EPS
        wj[idx] = 0.0
    for idx, fx in zip((65, 66, 67), (0.23, 0.0, -0.23)):
        pts[idx] = fx * xc, head.slit_y(fx * xc) + _EPS
        wj[idx] = 1.0
    return pts, wj


def jaw_candidates(head: HeadShape, n: int, u=None) -> tuple[np.ndarray, np.ndarray]:
    """For each jaw position u (default: the 17 points' indices), n candidate (theta, y) on its
    section, ordered from the face inward position outwards to the anatomical outline (theta = +-90
    degrees). A fractional u is a section between two points' sections, at the height between theirs."""
    ys = np.concatenate([_JAW_Y, _JAW_Y[:-1][::-1]]) * head.ident.face_length
    ys[8] = min(ys[8], head.y_bottom - 0.03)
    u = np.arange(17.0) if u is None else np.asarray(u, dtype=np.float64)
    s = np.linspace(0.0, 1.0, n)
    theta = np.sign(u - 8)[:, None] * (np.radians(12) + s * (np.pi / 2 - np.radians(12)))
    yy = np.repeat(np.interp(u, np.arange(17), ys)[:, None], n, axis=1)
    chin = u == 8
    # Chin: down the midline, then under the jaw.
    yy[chin] = np.linspace(ys[8] - 0.12, head.y_bottom, n)
    theta[chin] = 0.0
    return theta, yy
