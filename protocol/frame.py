"""The frame message: what the daemon publishes for every captured frame, face or no face.

On the wire a frame is a msgpack *array* (positional, not a map: half the bytes and ~10x faster
than a dict of pairs, see shared notes), versioned by ``SCHEMA_VERSION``. Evolution is append-only
(Neovim's rule for msgpack-rpc APIs): released positions never change meaning; new fields are
appended and decoders ignore positions they do not know and treat missing trailing ones as absent.
Names of features and pipeline stages are not repeated per frame: they travel once in ``describe``
and the codec maps positions to names.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

SCHEMA_VERSION = 1
N_LANDMARKS = 68

# Positions in the frame array (schema 1). Append only.
F_SCHEMA, F_ID, F_T_CAPTURE, F_T_PROCESSED, F_T_PUBLISHED, F_FACE, F_IMAGE_SIZE, F_BOX, \
    F_FACE_CONFIDENCE, F_LANDMARKS, F_CONFIDENCE, F_POSE, F_FEATURES, F_EVENTS, F_TIMINGS, \
    F_GROUND_TRUTH, F_PREVIEW = range(17)
N_FIELDS = 17

# Position names, in order (for describe and other implementations). Append only.
FIELD_NAMES = ("schema", "frame_id", "t_capture_ns", "t_processed_ns", "t_published_ns", "face", "image_size",
               "box", "face_confidence", "landmarks", "confidence", "pose", "features", "events", "timings",
               "ground_truth", "preview")
POSE_NAMES = ("rvec_x", "rvec_y", "rvec_z", "qw", "qx", "qy", "qz", "yaw_deg", "pitch_deg", "roll_deg",
              "tx", "ty", "tz", "reprojection_error")

# Names a subscriber may select (frames.subscribe "fields"); schema, id, timestamps and the face flag
# are always sent. The preview JPEG is selected by the subscription's "preview" flag instead.
SELECTABLE_FIELDS = {"image_size": F_IMAGE_SIZE, "box": F_BOX, "face_confidence": F_FACE_CONFIDENCE,
                     "landmarks": F_LANDMARKS, "confidence": F_CONFIDENCE, "pose": F_POSE,
                     "features": F_FEATURES, "events": F_EVENTS, "timings": F_TIMINGS,
                     "ground_truth": F_GROUND_TRUTH}


@dataclass
class Pose:
    """Head pose from PnP, camera frame (OpenCV axes: x right, y down, z forward)."""

    rvec: np.ndarray                                  # (3,) Rodrigues rotation vector
    quaternion: tuple[float, float, float, float]     # (w, x, y, z), hemisphere kept continuous
    euler_deg: tuple[float, float, float]             # (yaw, pitch, roll) in degrees
    translation: np.ndarray                           # (3,) in the 3D model's units (mm)
    reprojection_error: float                         # RMS, pixels

    def to_wire(self) -> list[float]:
        return [*np.asarray(self.rvec, np.float64).tolist(), *map(float, self.quaternion),
                *map(float, self.euler_deg), *np.asarray(self.translation, np.float64).tolist(),
                float(self.reprojection_error)]

    @classmethod
    def from_wire(cls, v: list[float]) -> "Pose":
        if len(v) < 14:
            raise ValueError("pose needs 14 numbers")
        return cls(np.asarray(v[0:3], np.float64), tuple(v[3:7]), tuple(v[7:10]),
                   np.asarray(v[10:13], np.float64), float(v[13]))


@dataclass
class Frame:
    """One published frame. Arrays are numpy; landmarks are image pixels (x, y)."""

    frame_id: int
    t_capture_ns: int                     # monotonic ns (time.monotonic_ns on the daemon)
    t_processed_ns: int = 0
    t_published_ns: int = 0
    face: bool = False
    image_size: tuple[int, int] = (0, 0)  # (width, height)
    box: tuple[float, float, float, float] | None = None   # x0, y0, x1, y1
    face_confidence: float | None = None
    landmarks: np.ndarray | None = None   # (68, 2) float32
    confidence: np.ndarray | None = None  # (68,) float32, per point 0..1
    pose: Pose | None = None
    features: dict[str, float] = field(default_factory=dict)
    events: list[str] = field(default_factory=list)        # e.g. "blink", "wink_left"
    timings_ms: dict[str, float] = field(default_factory=dict)  # per pipeline stage
    ground_truth: dict[str, Any] | None = None              # synthetic source only
    preview_jpeg: bytes | None = None                       # only for subscribers who ask
    # Local only, never on the wire: the receiver's time.monotonic_ns() when the client library
    # decoded it. Same host: same clock as the daemon's. Other host: add Client.clock_offset_ns.
    t_received_ns: int = 0


def _f32_bytes(a: np.ndarray | None, shape: tuple[int, ...]) -> bytes | None:
    if a is None:
        return None
    a = np.ascontiguousarray(a, dtype="<f4")
    if a.shape != shape:
        raise ValueError(f"expected shape {shape}, got {a.shape}")
    return a.tobytes()


_F32 = np.dtype("<f4")
_NAN = float("nan")


def _f32_array(b: Any, shape: tuple[int, ...]) -> np.ndarray | None:
    if b is None:
        return None
    n = 4 * shape[0] * (shape[1] if len(shape) > 1 else 1)
    if not isinstance(b, (bytes, bytearray, memoryview)) or len(b) != n:
        raise ValueError(f"expected {n} bytes of float32")
    return np.frombuffer(b, dtype=_F32).reshape(shape)


class FrameCodec:
    """Encodes/decodes frames for one daemon's schema (its feature and stage names from ``describe``)."""

    def __init__(self, feature_names: list[str], stage_names: list[str]):
        self.feature_names = list(feature_names)
        self.stage_names = list(stage_names)

    def to_wire(self, f: Frame) -> list[Any]:
        get = f.features.get
        feats = [float(get(n, _NAN)) for n in self.feature_names] if f.features else None
        get = f.timings_ms.get
        times = [float(get(n, 0.0)) for n in self.stage_names] if f.timings_ms else None
        return [SCHEMA_VERSION, int(f.frame_id), int(f.t_capture_ns), int(f.t_processed_ns),
                int(f.t_published_ns), bool(f.face), list(f.image_size),
                None if f.box is None else [float(x) for x in f.box],
                None if f.face_confidence is None else float(f.face_confidence),
                _f32_bytes(f.landmarks, (N_LANDMARKS, 2)), _f32_bytes(f.confidence, (N_LANDMARKS,)),
                None if f.pose is None else f.pose.to_wire(), feats, list(f.events), times,
                f.ground_truth, f.preview_jpeg]

    def encode(self, f: Frame) -> bytes:
        return msgpack.packb(self.to_wire(f), use_bin_type=True)

    def from_wire(self, v: Any) -> Frame:
        if not isinstance(v, (list, tuple)) or len(v) < F_FACE + 1:
            raise ValueError("frame must be an array of at least 6 fields")
        if v[F_SCHEMA] != SCHEMA_VERSION:
            raise ValueError(f"unsupported frame schema {v[F_SCHEMA]!r}")
        if len(v) < N_FIELDS:
            v = list(v) + [None] * (N_FIELDS - len(v))  # missing trailing fields are absent
        # Positions beyond N_FIELDS come from a newer schema and are ignored.
        (_, frame_id, t_capture, t_processed, t_published, face, size, box, face_conf, landmarks, conf, pose,
         feats, events, times, ground_truth, preview) = v[:N_FIELDS]
        return Frame(
            int(frame_id), int(t_capture), int(t_processed), int(t_published), bool(face),
            tuple(size) if size else (0, 0),
            None if box is None else tuple(map(float, box)),
            face_conf,
            _f32_array(landmarks, (N_LANDMARKS, 2)),
            _f32_array(conf, (N_LANDMARKS,)),
            None if pose is None else Pose.from_wire(pose),
            {} if feats is None else dict(zip(self.feature_names, map(float, feats))),
            list(events or []),
            {} if times is None else dict(zip(self.stage_names, map(float, times))),
            ground_truth, preview)

    def decode(self, payload: bytes) -> Frame:
        return self.from_wire(msgpack.unpackb(payload, raw=False, strict_map_key=True))
