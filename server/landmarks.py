"""The 68-point landmark model under onnxruntime.

Everything the runtime must know about a model (input size, channels, normalisation, crop scale,
version, provenance, whether it is a placeholder) is read from the ONNX file's metadata, see
docs/architecture.md. The model sees one crop (``facemocap.server.crop``: centre, side, angle) and
answers 68 points in crop-normalised coordinates plus a confidence that a face fills the crop.

A second, smaller model (``eyes.onnx``, when it is there) re-reads each eye from the full-resolution
image: in the face crop the lids are 1-3 px apart, too few for the face model to see a blink.
"""

from __future__ import annotations

import importlib.resources
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from facemocap.server.crop import (EYE_MIRROR, EYE_POINTS, FLIP_68, crop, crop_for_eye, crop_matrix,
                                   eye_crop_matrix, from_crop)

log = logging.getLogger(__name__)

N_POINTS = 68
MAX_INPUT_SIZE = 1024   # refuse absurd metadata before allocating


class ModelUnavailable(RuntimeError):
    """The landmark model cannot be used (missing, corrupt, unsupported, or onnxruntime failed)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class ModelInfo:
    path: str
    input_size: int
    channels: str                  # "gray" or "bgr"
    mean: float
    std: float
    crop_scale: float
    landmark_order: str
    version: str
    training_data: str
    placeholder: bool
    confidence: str = "face"       # what the confidence output says: CONFIDENCE_MEANINGS

    def describe(self) -> dict:
        return {"path": self.path, "version": self.version, "order": self.landmark_order, "input_size": self.input_size,
                "channels": self.channels, "crop_scale": self.crop_scale, "confidence": self.confidence,
                "training_data": self.training_data, "placeholder": self.placeholder}


# facemocap.confidence: "face", a face fills the crop (the tracker's loss signal); "eye_open", the eye in an
# eye crop is open (its iris in view, not just a wide lid gap); "eye_seen", the crop shows an eye, not the nose or
# skin the far eye of a turned head hides behind (trained on render_dataset --hidden-eyes negative; below
# EYE_SEEN_THRESHOLD the face model's points are kept); "none", trained to a constant and unused.
# Absent: what the models before it meant, the face model's "face" and the eye stage's "none".
CONFIDENCE_MEANINGS = ("face", "eye_open", "eye_seen", "none")
EYE_SEEN_THRESHOLD = 0.5
_DEFAULT_CONFIDENCE = {"ibug68": "face", "eye6": "none"}


@dataclass
class LandmarkResult:
    points: np.ndarray             # (68, 2) float32 image pixels
    point_confidence: np.ndarray   # (68,) float32 in 0..1
    face_confidence: float         # 0..1: a face fills the crop
    eye_open: np.ndarray | None = None   # (2,) the eye stage's probability that each eye is open (points 36-41's
                                         # eye, then 42-47's; NaN for an eye it did not read), None without one


def default_model_path(name: str = "landmarks.onnx") -> Path:
    return Path(str(importlib.resources.files("facemocap") / "models" / name))


def _session(path: Path, threads: int, what: str):
    """(onnxruntime session, its metadata) for a model file; ModelUnavailable with the reason."""
    if not path.is_file():
        raise ModelUnavailable(f"no {what} at {path}")
    try:
        import onnxruntime as ort
    except Exception as e:  # noqa: BLE001 - a broken install must degrade, not crash
        raise ModelUnavailable(f"onnxruntime cannot be imported: {e}") from None
    options = ort.SessionOptions()
    options.intra_op_num_threads = max(1, int(threads))
    options.inter_op_num_threads = 1
    options.log_severity_level = 3
    try:
        session = ort.InferenceSession(str(path), sess_options=options, providers=["CPUExecutionProvider"])
        return session, dict(session.get_modelmeta().custom_metadata_map)
    except Exception as e:  # noqa: BLE001 - corrupt files raise assorted onnxruntime errors
        raise ModelUnavailable(f"{path}: onnxruntime cannot load it ({type(e).__name__}: {e})") from None


OUTPUTS = ("landmarks", "confidence")   # both models' contract (docs/architecture.md)


def _check_outputs(session, info: ModelInfo) -> None:
    names = [o.name for o in session.get_outputs()]
    if any(name not in names for name in OUTPUTS):
        raise ModelUnavailable(f"{info.path}: outputs must be 'landmarks' and 'confidence', got {names}")


def _info_from_metadata(path: str, meta: dict[str, str], order: str = "ibug68") -> ModelInfo:
    def get(key: str, default: str | None = None) -> str:
        value = meta.get(f"facemocap.{key}", default)
        if value is None:
            raise ModelUnavailable(f"{path}: metadata facemocap.{key} is missing")
        return value

    try:
        info = ModelInfo(
            path=path, input_size=int(get("input_size")), channels=get("channels").lower(),
            mean=float(get("mean")), std=float(get("std")), crop_scale=float(get("crop_scale")),
            landmark_order=get("landmark_order", "ibug68"), version=get("version", "unknown"),
            training_data=get("training_data", "unknown"),
            placeholder=get("placeholder", "false").strip().lower() in ("1", "true", "yes"),
            confidence=get("confidence", _DEFAULT_CONFIDENCE.get(order, "face")).strip().lower())
    except ValueError as e:
        raise ModelUnavailable(f"{path}: bad metadata value ({e})") from None
    if not 8 <= info.input_size <= MAX_INPUT_SIZE:
        raise ModelUnavailable(f"{path}: input_size {info.input_size} out of range")
    if info.channels not in ("gray", "bgr"):
        raise ModelUnavailable(f"{path}: channels must be gray or bgr, not {info.channels!r}")
    if info.std <= 0 or info.crop_scale <= 0:
        raise ModelUnavailable(f"{path}: std and crop_scale must be positive")
    if info.landmark_order != order:
        raise ModelUnavailable(f"{path}: landmark order {info.landmark_order!r} is not {order}")
    if info.confidence not in CONFIDENCE_MEANINGS:
        raise ModelUnavailable(f"{path}: confidence must be one of {', '.join(CONFIDENCE_MEANINGS)}, not {info.confidence!r}")
    return info


def _model_input(image: np.ndarray, m: np.ndarray, info: ModelInfo) -> np.ndarray:
    """One crop as the model reads it: cut (then converted to its channels: a small patch, not the
    whole frame) and normalised, (S, S) for gray or (3, S, S) for bgr, float32."""
    patch = crop(image, m, info.input_size)
    if info.channels == "gray" and patch.ndim == 3:
        patch = cv2.cvtColor(patch, cv2.COLOR_BGR2GRAY)
    elif info.channels == "bgr" and patch.ndim == 2:
        patch = cv2.cvtColor(patch, cv2.COLOR_GRAY2BGR)
    x = (patch.astype(np.float32) * (1.0 / 255.0) - info.mean) * (1.0 / info.std)
    return x if x.ndim == 2 else x.transpose(2, 0, 1)


# The eye stage is trusted only where it stays an eye near the face model's: its crops were trained
# with the face model's typical error (0.12 eye widths of shift), so corners that move further, or an
# opening wider than any eye (wide open is ~0.5 of the corner distance), mean the crop was not an eye
# (a bad track, an occluder): the face model's eye points are kept then.
MAX_CORNER_MOVE, MAX_OPENING = 0.4, 0.75


def _plausible_eye(eye: np.ndarray, face_eye: np.ndarray) -> bool:
    (a0, a1, a2, a3, a4, a5), (f0, _, _, f3, _, _) = eye.tolist(), face_eye.tolist()   # 12 floats: math is faster
    width = max(math.dist(f0, f3), 1e-6)
    moved = max(math.dist(a0, f0), math.dist(a3, f3)) / width
    opening = (math.dist(a1, a5) + math.dist(a2, a4)) / 2 / width
    return moved <= MAX_CORNER_MOVE and opening <= MAX_OPENING


class EyeModel:
    """The eye stage: six points per eye from an eye crop of the full image (the right eye mirrored
    into the left eye's layout, ``facemocap.server.crop.EYE_MIRROR``), both eyes in one batch."""

    def __init__(self, session, info: ModelInfo):
        self._session, self.info = session, info
        self._input = session.get_inputs()[0].name
        _check_outputs(session, info)

    @classmethod
    def load(cls, path: str | Path | None = None, threads: int = 1) -> "EyeModel":
        path = Path(path) if path is not None else default_model_path("eyes.onnx")
        session, meta = _session(path, threads, "eye model")
        return cls(session, _info_from_metadata(str(path), meta, order="eye6"))

    def refine(self, image: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """``points`` (68, 2) with the twelve eye points re-read from ``image`` (a copy), and each eye's
        probability of being open (``LandmarkResult.eye_open``) when this model's confidence says that."""
        s, out = self.info.input_size, points.copy()
        batch, matrices = [], []
        for side, mirrored in (("left", False), ("right", True)):
            m = eye_crop_matrix(*crop_for_eye(points[EYE_POINTS[side]].astype(np.float64), self.info.crop_scale),
                                s, mirrored)
            x = _model_input(image, m, self.info)
            batch.append(x[None] if x.ndim == 2 else x)
            matrices.append((side, mirrored, m))
        eyes, conf = self._session.run(list(OUTPUTS), {self._input: np.stack(batch)})
        eyes = eyes.reshape(2, 6, 2)
        eye_open = np.asarray(conf, np.float32).reshape(2) if self.info.confidence == "eye_open" else None
        seen = np.asarray(conf).reshape(2) >= EYE_SEEN_THRESHOLD if self.info.confidence == "eye_seen" else (True, True)
        for k, ((side, mirrored, m), eye) in enumerate(zip(matrices, eyes)):
            p = eye.astype(np.float64) * s
            if mirrored:
                p = p[EYE_MIRROR]
            p = from_crop(p, m)
            if seen[k] and _plausible_eye(p, points[EYE_POINTS[side]]):
                out[EYE_POINTS[side]] = p
            elif eye_open is not None:
                eye_open[k] = np.nan        # not an eye: its answer says nothing
        return out, eye_open


def eye_model_choice(eye_model: str | None) -> Path | bool:
    """A command line's ``--eye-model`` as ``LandmarkModel.load``'s ``eyes``: unset = the packaged eye model if
    present, "none" = the face model's own eye points, else the path."""
    if eye_model is None:
        return True
    return False if eye_model == "none" else Path(eye_model)


class LandmarkModel:
    """One loaded model. ``predict`` is not thread-safe per instance (one capture loop owns it)."""

    def __init__(self, session, info: ModelInfo, eyes: EyeModel | None = None):
        self._session = session
        self.info = info
        self.eyes = eyes
        self._input = session.get_inputs()[0].name
        _check_outputs(session, info)
        self._outputs = list(OUTPUTS)

    @classmethod
    def load(cls, path: str | Path | None = None, threads: int = 1,
             eyes: str | Path | bool = True) -> "LandmarkModel":
        """Load the packaged model (or ``path``); raises ModelUnavailable with the reason.

        ``eyes``: True = the packaged eye model if it is there (without it the face model's own eye
        points are used, and a warning says so; never behind a placeholder face model), False = none,
        or a path (which must load).
        """
        path = Path(path) if path is not None else default_model_path()
        session, meta = _session(path, threads, "landmark model")
        info = _info_from_metadata(str(path), meta)
        eye_model = None
        if eyes is True and info.placeholder:
            pass    # the eye crops come from the face model's eye points: a placeholder's are not on the eyes
        elif eyes is True:
            try:
                eye_model = EyeModel.load(None, threads)
            except ModelUnavailable as e:
                log.warning("no eye stage (blinks follow the face model's eye points only): %s", e.reason)
        elif eyes:
            eye_model = EyeModel.load(eyes, threads)
        model = cls(session, info, eye_model)
        model._check_runs()
        if info.placeholder:
            log.warning("landmark model %s is a PLACEHOLDER (not accurate): %s", path, info.training_data)
        return model

    def _check_runs(self) -> None:
        """One inference on a blank crop, so a model that loads but cannot run fails here, not per frame."""
        try:
            self.predict(np.zeros((self.info.input_size, self.info.input_size, 3), np.uint8),
                         (self.info.input_size / 2, self.info.input_size / 2), self.info.input_size, 0.0)
        except ModelUnavailable:
            raise
        except Exception as e:  # noqa: BLE001
            raise ModelUnavailable(f"{self.info.path}: inference fails ({type(e).__name__}: {e})") from None

    def prepare(self, image: np.ndarray, center: tuple[float, float], size: float, angle: float):
        """The model's input tensor (1, C, S, S) for one crop, and the crop matrix."""
        s = self.info.input_size
        m = crop_matrix(center, size, angle, s)
        x = _model_input(image, m, self.info)
        tensor = x[None, None] if x.ndim == 2 else x[None]
        return np.ascontiguousarray(tensor), m

    def face_confidences(self, image: np.ndarray, crops: list[tuple[tuple[float, float], float]],
                         batch: int = 64) -> np.ndarray:
        """The face confidence of each square, upright crop (center, size): the face network alone,
        in batches (a search over many crops; ``predict`` reads one crop fully)."""
        out = []
        for i in range(0, len(crops), batch):
            x = np.concatenate([self.prepare(image, c, s, 0.0)[0] for c, s in crops[i:i + batch]])
            _, confidence = self._session.run(self._outputs, {self._input: x})
            confidence = np.asarray(confidence, np.float32).reshape(len(x), -1)
            out.append(np.clip(confidence.mean(axis=1), 0.0, 1.0))
        return np.concatenate(out) if out else np.zeros(0, np.float32)

    def predict(self, image: np.ndarray, center: tuple[float, float], size: float, angle: float = 0.0,
                mirror: bool = False) -> LandmarkResult:
        """68 landmarks (image pixels) for the face in the crop (center, size, angle_deg). ``mirror``: also
        read the mirrored crop and average the two answers (one batch; cancels the model's left-right
        biases, for still images where the extra ~0.2 ms does not matter)."""
        tensor, m = self.prepare(image, center, size, angle)
        if mirror:
            tensor = np.ascontiguousarray(np.concatenate([tensor, tensor[..., ::-1]]))
        landmarks, confidence = self._session.run(self._outputs, {self._input: tensor})
        landmarks = np.asarray(landmarks, np.float32).reshape(-1, N_POINTS, 2)
        confidence = np.asarray(confidence, np.float32).reshape(len(landmarks), -1)
        if mirror:   # the mirrored crop's points back into the crop: pixel u -> S - 1 - u, left <-> right
            s = self.info.input_size
            back = landmarks[1][FLIP_68] * [-1.0, 1.0] + [(s - 1) / s, 0.0]
            conf_back = confidence[1][FLIP_68] if confidence.shape[1] == N_POINTS else confidence[1]
            landmarks, confidence = (landmarks[:1] + back) / 2, (confidence[:1] + conf_back) / 2
        landmarks, confidence = landmarks[0], confidence[0]
        points = from_crop(landmarks.astype(np.float64) * self.info.input_size, m)
        eye_open = None
        if self.eyes is not None:
            points, eye_open = self.eyes.refine(image, points)
        points = points.astype(np.float32)
        if confidence.size == N_POINTS:            # a model with per-point confidence
            per_point, face = np.clip(confidence, 0, 1), float(np.clip(confidence.mean(), 0, 1))
        else:                                      # per face (the contract's (N, 1))
            face = float(np.clip(confidence[0], 0.0, 1.0))
            per_point = np.full(N_POINTS, face, np.float32)
        return LandmarkResult(points, per_point.astype(np.float32), face, eye_open)
