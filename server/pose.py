"""Head pose from 68 landmarks: PnP against a 3D face model.

Two solvers live here:

* ``seed_pose`` keeps the OpenVHead tracker's pose model (its six points 30, 8, 36, 45, 1, 15 and their
  3D coordinates, f = image width, principal point at the image centre, no distortion) and solves it
  with SQPnP. The seed asked OpenCV for SOLVEPNP_DLS (a global least-squares solver), which OpenCV
  had silently mapped to EPnP since 2015 and OpenCV 5 removed. EPnP ran here until session 7; on faces
  with real jaw widths it jumps to a second solution (the synthetic loop's 24 frames: 9 off by
  15-21 degrees of yaw at |yaw| 21-27 degrees, the pitch's sign flipped), while SQPnP, global like DLS,
  stays within 4 degrees. Its translation is in the seed model's units (eye corners 450 apart, about
  4.5 units per mm); the Unity bridge needs exactly that.
* ``PoseEstimator`` is the product's default: more points (the rigid ones: nose ridge and base, eye
  corners), a 3D model in millimetres, SQPnP (global, no initial guess) on the first frame
  or when tracking is reset, then Levenberg-Marquardt refinement from the previous pose; the quaternion
  is kept in one hemisphere from frame to frame so a consumer never sees q flip to -q.

Axes. The 3D models use x to the image's right (the face's left), y up, z out of the face towards the
camera, origin at the nose tip. OpenCV's camera has y down and z forward, so a face looking straight
into the camera has R = diag(1, -1, -1), a rotation of pi about x (hence w ~ 0, |x| ~ 1 in the seed's
quaternion). yaw/pitch/roll are the rotation *relative to that frontal pose* (order in
``rotation_from_euler``): yaw > 0 when the face turns towards the image's right, pitch > 0 when the face
looks up, roll > 0 when the eye line tilts clockwise in the image (the sign of ``crop.eye_line_angle``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from facemocap.protocol.frame import Pose

# --- the seed (OpenVHead) --------------------------------------------------------------------------

SEED_POINT_INDICES = (30, 8, 36, 45, 1, 15)
SEED_MODEL_POINTS = np.array([
    (0.0, 0.0, 0.0),          # 30 nose tip
    (0.0, -330.0, -65.0),     # 8 chin
    (-225.0, 170.0, -135.0),  # 36 left eye corner (image left)
    (225.0, 170.0, -135.0),   # 45 right eye corner
    (-349.0, 85.0, -300.0),   # 1 left head side
    (349.0, 85.0, -300.0),    # 15 right head side
], dtype=np.float64)
NO_DISTORTION = np.zeros(4, dtype=np.float64)


def camera_matrix(image_size: tuple[int, int], focal: float | None = None) -> np.ndarray:
    """Pinhole intrinsics: focal length ``focal`` (default: the image width, as the seed) and the
    principal point at the image centre. ``image_size`` is (width, height)."""
    w, h = image_size
    f = float(w if focal is None else focal)
    return np.array([[f, 0.0, w / 2.0], [0.0, f, h / 2.0], [0.0, 0.0, 1.0]], dtype=np.float64)


def seed_pose(points68: np.ndarray, image_size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The seed's six-point model solved by SQPnP: (rvec (3,), tvec (3,)) in the seed model's units."""
    image_points = np.asarray(points68, dtype=np.float64)[list(SEED_POINT_INDICES)]
    ok, rvec, tvec = cv2.solvePnP(SEED_MODEL_POINTS, image_points, camera_matrix(image_size),
                                  NO_DISTORTION, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        raise ValueError("solvePnP found no pose for these points")
    return rvec.reshape(3), tvec.reshape(3)


def quaternion_from_rvec(rvec: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z), w first as the seed: theta = |r|, w = cos(theta/2),
    (x, y, z) = sin(theta/2) r / theta."""
    r = np.asarray(rvec, dtype=np.float64).reshape(3)
    theta = float(np.linalg.norm(r))
    if theta < 1e-12:
        return (1.0, 0.0, 0.0, 0.0)
    s = np.sin(theta / 2.0) / theta
    return (float(np.cos(theta / 2.0)), float(r[0] * s), float(r[1] * s), float(r[2] * s))


def continuous_quaternion(q: tuple[float, float, float, float],
                          previous: tuple[float, float, float, float] | None) -> tuple[float, float, float, float]:
    """q or -q (the same rotation), whichever is closer to ``previous``, so a stream never flips sign."""
    if previous is not None and float(np.dot(q, previous)) < 0.0:
        return tuple(-float(c) for c in q)  # type: ignore[return-value]
    return tuple(float(c) for c in q)  # type: ignore[return-value]


# --- the product's pose ----------------------------------------------------------------------------

# The mean head of our synthetic renderer (``facemocap.synth``, its neutral identity, outer eye corners
# 90 mm apart) in millimetres, same axes as the seed model (x image-right, y up, z towards the camera,
# nose tip at the origin). Only points that do not move with expression are listed; eyelids, brows,
# lips and the chin are absent. The jaw points (0-2, 14-16) are available but not used by default:
# they follow the visible silhouette, so no fixed 3D point matches them once the head turns.
# Chosen by measurement (docs/capture.md): on 80-120 random synthetic identities with exact labels
# (1.5 px noise) the median rotation error was 5.3 deg with these 13 points, 6.0 with a hand-built
# anthropometric model plus jaw points, 5.9 with this model plus jaw points, 12 for the seed's six.
# Session 16: the renderer's midline came forward (synth/head.py, _MIDFACE); each point moved with it
# (the nose tip by 4.5 mm, so everything else is 4.5 mm further back from it, and the dorsum, base and inner
# corners by their own change), keeping the earlier calibration of the rest.
FACE_MODEL_MM: dict[int, tuple[float, float, float]] = {
    0: (-74.0, 36.5, -109.2), 1: (-73.0, 16.6, -105.7), 2: (-70.6, -3.6, -102.5),
    14: (70.6, -3.6, -102.4), 15: (73.0, 16.6, -105.6), 16: (74.0, 36.5, -109.1),
    27: (0.0, 39.6, -19.2), 28: (0.0, 26.4, -10.5), 29: (0.0, 13.2, -2.1), 30: (0.0, 0.0, 0.0),
    31: (-14.4, -8.5, -22.3), 32: (-7.2, -11.2, -17.9), 33: (0.0, -13.5, -15.3),
    34: (7.2, -11.2, -17.9), 35: (14.4, -8.5, -22.3),
    36: (-45.0, 37.9, -46.8), 39: (-19.4, 36.5, -34.2), 42: (19.4, 36.5, -34.2), 45: (45.0, 37.9, -46.8),
}
DEFAULT_POSE_POINTS = (27, 28, 29, 30, 31, 32, 33, 34, 35, 36, 39, 42, 45)

FRONTAL = np.diag([1.0, -1.0, -1.0])  # camera-from-model rotation of a face looking into the camera


def _ry(a: float) -> np.ndarray:
    return np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])


def _rx(a: float) -> np.ndarray:
    return np.array([[1, 0, 0], [0, np.cos(a), np.sin(a)], [0, -np.sin(a), np.cos(a)]])


def _rz(a: float) -> np.ndarray:
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def rotation_from_euler(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Camera-from-model rotation of a head at yaw/pitch/roll (degrees): the frontal pose, turned by yaw
    about the head's vertical axis, then pitch, then roll about the camera's axis (the image plane), the
    same order as the synthetic renderer (``facemocap.synth``), so its ground truth compares directly."""
    y, p, r = np.radians([yaw, pitch, roll])
    return _rz(r) @ _rx(p) @ _ry(y) @ FRONTAL


def euler_from_rotation(r_cam: np.ndarray) -> tuple[float, float, float]:
    """(yaw, pitch, roll) in degrees of a camera-from-model rotation (inverse of ``rotation_from_euler``)."""
    m = np.asarray(r_cam, np.float64) @ FRONTAL
    yaw = np.degrees(np.arctan2(m[2, 0], m[2, 2]))
    pitch = np.degrees(np.arcsin(np.clip(-m[2, 1], -1.0, 1.0)))
    roll = np.degrees(np.arctan2(-m[0, 1], m[1, 1]))
    return float(yaw), float(pitch), float(roll)


def rotation_error_deg(r_a: np.ndarray, r_b: np.ndarray) -> float:
    """The angle of the rotation between two orientations (degrees): a convention-free pose error."""
    c = (np.trace(np.asarray(r_a).T @ np.asarray(r_b)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def reprojection_rms(model: np.ndarray, image_points: np.ndarray, rvec: np.ndarray, tvec: np.ndarray,
                     k: np.ndarray) -> float:
    projected, _ = cv2.projectPoints(model, rvec, tvec, k, NO_DISTORTION)
    return float(np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - image_points) ** 2, axis=1))))


@dataclass
class PoseOptions:
    points: tuple[int, ...] = DEFAULT_POSE_POINTS   # landmarks used (must be keys of FACE_MODEL_MM)
    focal: float | None = None                       # focal length in px; None: the image width
    # Refining from the previous pose is only trusted if it reprojects this well (RMS px, relative to the
    # face's eye-corner distance); otherwise SQPnP starts afresh.
    max_refined_error: float = 0.08


class PoseEstimator:
    """Stateful head pose for one tracked face: SQPnP to start, then LM refinement from the last pose."""

    def __init__(self, options: PoseOptions | None = None):
        self.options = options or PoseOptions()
        unknown = [i for i in self.options.points if i not in FACE_MODEL_MM]
        if unknown or len(self.options.points) < 4:
            raise ValueError(f"pose points need >= 4 indices from the face model; unknown: {unknown}")
        self._model = np.array([FACE_MODEL_MM[i] for i in self.options.points], dtype=np.float64)
        self._index = list(self.options.points)
        self.reset()

    def reset(self) -> None:
        """Forget the previous pose (call when the track is lost)."""
        self._rvec: np.ndarray | None = None
        self._tvec: np.ndarray | None = None
        self._quaternion: tuple[float, float, float, float] | None = None

    def estimate(self, points68: np.ndarray, image_size: tuple[int, int]) -> Pose:
        pts = np.ascontiguousarray(np.asarray(points68, dtype=np.float64)[self._index])
        k = camera_matrix(image_size, self.options.focal)
        scale = max(float(np.linalg.norm(points68[45] - points68[36])), 1.0)
        rvec = tvec = None
        if self._rvec is not None:
            rvec, tvec = self._rvec.copy(), self._tvec.copy()
            cv2.solvePnPRefineLM(self._model, pts, k, NO_DISTORTION, rvec, tvec)
            error = reprojection_rms(self._model, pts, rvec, tvec, k)
            if tvec[2] <= 0 or error > self.options.max_refined_error * scale:
                rvec = tvec = None
        if rvec is None:
            ok, rvec, tvec = cv2.solvePnP(self._model, pts, k, NO_DISTORTION, flags=cv2.SOLVEPNP_SQPNP)
            if not ok:
                raise ValueError("solvePnP found no pose for these points")
            cv2.solvePnPRefineLM(self._model, pts, k, NO_DISTORTION, rvec, tvec)
            error = reprojection_rms(self._model, pts, rvec, tvec, k)
        rvec, tvec = rvec.reshape(3), tvec.reshape(3)
        self._rvec, self._tvec = rvec.reshape(3, 1).copy(), tvec.reshape(3, 1).copy()
        q = continuous_quaternion(quaternion_from_rvec(rvec), self._quaternion)
        self._quaternion = q
        r_cam, _ = cv2.Rodrigues(rvec)
        return Pose(rvec=rvec.copy(), quaternion=q, euler_deg=euler_from_rotation(r_cam),
                    translation=tvec.copy(), reprojection_error=error)


def project_model(rotation: np.ndarray, translation: np.ndarray, image_size: tuple[int, int],
                  indices: tuple[int, ...] = DEFAULT_POSE_POINTS, focal: float | None = None) -> np.ndarray:
    """Image points of the face model's ``indices`` under a pose (tests and calibration renders)."""
    model = np.array([FACE_MODEL_MM[i] for i in indices], dtype=np.float64)
    rvec, _ = cv2.Rodrigues(np.asarray(rotation, dtype=np.float64))
    projected, _ = cv2.projectPoints(model, rvec, np.asarray(translation, np.float64).reshape(3, 1),
                                     camera_matrix(image_size, focal), NO_DISTORTION)
    return projected.reshape(-1, 2)
