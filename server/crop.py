"""The face crop: one similarity transform shared by training, evaluation and the tracker.

A crop is a square of side ``size`` pixels centred on ``center``, rotated by ``angle_deg``
(counter-clockwise in the image, so an eye line tilted by +a degrees comes out level), resampled
to ``out`` x ``out``. Training jitters these same three numbers the way the tracker's estimate
from the previous frame is off, so the model sees at train time exactly what it sees live.
"""

from __future__ import annotations

import cv2
import numpy as np


def crop_matrix(center: tuple[float, float], size: float, angle_deg: float, out: int) -> np.ndarray:
    """2x3 affine matrix mapping image pixels to crop pixels."""
    scale = out / float(size)
    m = cv2.getRotationMatrix2D((float(center[0]), float(center[1])), float(angle_deg), scale)
    # getRotationMatrix2D keeps `center` fixed; move it to the crop's centre.
    m[0, 2] += out / 2.0 - center[0]
    m[1, 2] += out / 2.0 - center[1]
    return m


def crop(image: np.ndarray, m: np.ndarray, out: int) -> np.ndarray:
    return cv2.warpAffine(image, m, (out, out), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def to_crop(points: np.ndarray, m: np.ndarray) -> np.ndarray:
    return points @ m[:, :2].T + m[:, 2]


def from_crop(points: np.ndarray, m: np.ndarray) -> np.ndarray:
    return to_crop(points, cv2.invertAffineTransform(m))


def box_of(points: np.ndarray) -> tuple[float, float, float, float]:
    """Tight box (x0, y0, x1, y1) of a point set."""
    x0, y0 = points.min(axis=0)
    x1, y1 = points.max(axis=0)
    return float(x0), float(y0), float(x1), float(y1)


def face_side(points: np.ndarray) -> float:
    """The longer side of a point set's tight box (the size crops are made from)."""
    x0, y0, x1, y1 = box_of(points)
    return max(x1 - x0, y1 - y0)


def eye_line_angle(points68: np.ndarray) -> float:
    """Roll of the face in degrees from the outer eye corners (36, 45); rotating by it levels the eyes."""
    d = points68[45] - points68[36]
    return float(np.degrees(np.arctan2(d[1], d[0])))


def crop_for_points(points68: np.ndarray, crop_scale: float, level: bool = True) -> tuple[tuple[float, float], float, float]:
    """(center, size, angle_deg) of the crop the model expects around a face with these landmarks: the
    tight box's centre, ``crop_scale`` x its longer side, levelled by the eye line (or 0 if not ``level``)."""
    x0, y0, x1, y1 = box_of(points68)
    angle = eye_line_angle(points68) if level else 0.0
    return ((x0 + x1) / 2.0, (y0 + y1) / 2.0), crop_scale * max(x1 - x0, y1 - y0), angle


# iBUG 68 left/right mirror table: FLIP_68[i] is the point that i becomes in the mirrored face
# (training's flip augmentation and the runtime's mirror averaging).
FLIP_68 = np.array(
    list(range(16, -1, -1))                      # jaw 0..16
    + list(range(26, 16, -1))                    # brows 17..26
    + [27, 28, 29, 30] + [35, 34, 33, 32, 31]    # nose bridge, nostrils
    + [45, 44, 43, 42, 47, 46]                   # eye 36..41 <-> 42..47
    + [39, 38, 37, 36, 41, 40]
    + [54, 53, 52, 51, 50, 49, 48, 59, 58, 57, 56, 55]  # outer lip 48..59
    + [64, 63, 62, 61, 60, 67, 66, 65])          # inner lip 60..67
assert sorted(FLIP_68) == list(range(68)) and all(FLIP_68[FLIP_68] == np.arange(68))


# --- the eye crop (second stage: the lids are 1-3 px in the face crop, too few to see a blink) -------

EYE_POINTS = {"left": list(range(36, 42)), "right": list(range(42, 48))}
# The right eye is mirrored into the left eye's layout, so one eye model serves both: right point k
# becomes left point EYE_MIRROR[k] (outer corner 45 <-> 36, inner 42 <-> 39, lids likewise).
EYE_MIRROR = [3, 2, 1, 0, 5, 4]


def crop_for_eye(eye6: np.ndarray, eye_scale: float) -> tuple[tuple[float, float], float, float]:
    """(center, size, angle_deg) of the eye crop around six eye points in 300-W order: their mean,
    ``eye_scale`` x the corner distance, levelled by the line from point 0 to point 3 (left to right
    in the image for both eyes)."""
    d = eye6[3] - eye6[0]
    width = float(np.hypot(*d))
    angle = float(np.degrees(np.arctan2(d[1], d[0])))
    c = eye6.mean(axis=0)
    return (float(c[0]), float(c[1])), eye_scale * max(width, 1e-3), angle


def eye_crop_matrix(center: tuple[float, float], size: float, angle_deg: float, out: int, mirrored: bool) -> np.ndarray:
    """Image -> eye-crop matrix; ``mirrored`` (the right eye) also flips the crop left-right, about its centre."""
    m = crop_matrix(center, size, angle_deg, out)
    if mirrored:
        m = np.array([[-1.0, 0.0, float(out)], [0.0, 1.0, 0.0]]) @ np.vstack([m, [0.0, 0.0, 1.0]])
    return m
