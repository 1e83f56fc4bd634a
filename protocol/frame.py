"""The frame message: what the daemon publishes for every captured frame, face or no face.

On the wire a frame is a msgpack *array* (positional, not a map: half the bytes and ~10x faster
than a dict of pairs, see shared notes), versioned by ``SCHEMA_VERSION``. Evolution is append-only
(Neovim's rule for msgpack-rpc APIs): released positions never change meaning; new fields are
appended and decoders ignore positions they do not know and treat missing trailing ones as absent.
Names of features and pipeline stages are not repeated per frame: they travel once in ``describe``
and the codec maps positions to names.
"""

from __future__ import annotations

import operator
import re
import struct
from dataclasses import dataclass, field, fields
from typing import Annotated, Any

import msgspec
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

    def to_wire(self) -> bytes:
        """14 float64 little-endian: rvec, quaternion (w, x, y, z), Euler, translation, reprojection error."""
        try:     # the usual (3,) arrays: tolist is one C call each
            return _POSE.pack(*self.rvec.tolist(), *self.quaternion, *self.euler_deg, *self.translation.tolist(),
                              self.reprojection_error)
        except (AttributeError, struct.error):      # lists, tuples, (3, 1) arrays; struct checks the count
            return _POSE.pack(*_floats(self.rvec), *self.quaternion, *self.euler_deg, *_floats(self.translation),
                              self.reprojection_error)

    @classmethod
    def from_wire(cls, b: bytes) -> "Pose":
        if type(b) is not bytes or len(b) != _POSE.size:
            raise ValueError(f"pose: expected {_POSE.size} bytes of float64")
        v, a = _POSE.unpack(b), np.frombuffer(b, "<f8")     # a: read-only, like the decoded landmarks
        return cls(a[0:3], v[3:7], v[7:10], a[10:13], v[13])


_POSE = struct.Struct("<14d")


def _floats(v) -> list:
    """A vector's numbers for struct (tolist: one C call for an array; struct checks the count)."""
    return v.ravel().tolist() if type(v) is np.ndarray else list(v)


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


_F32 = np.dtype("<f4")
_NAN = float("nan")
_LANDMARKS_SHAPE, _CONFIDENCE_SHAPE = (N_LANDMARKS, 2), (N_LANDMARKS,)


def _f32_bytes(a: np.ndarray | None, shape: tuple[int, ...]) -> bytes | None:
    if a is None:
        return None
    if type(a) is not np.ndarray or a.dtype is not _F32:    # numpy keeps one float32 dtype object
        a = np.ascontiguousarray(a, dtype=_F32)
    if a.shape != shape:
        raise ValueError(f"expected shape {shape}, got {a.shape}")
    return a.tobytes()


def _exactly(n: int):
    return msgspec.Meta(min_length=n, max_length=n)


class _Wire(msgspec.Struct, array_like=True):
    """The frame array's schema 1, checked in C by msgspec (types, lengths) in about a microsecond.
    array_like: positional on the wire; trailing positions may be missing (defaults) or extra (ignored),
    which is exactly the append-only evolution rule."""

    schema: int
    frame_id: int
    t_capture_ns: int
    t_processed_ns: int
    t_published_ns: int
    face: bool
    image_size: tuple[int, int] | None = None      # nil: not selected by the subscription
    box: tuple[float, float, float, float] | None = None
    face_confidence: float | None = None
    landmarks: Annotated[bytes, _exactly(4 * 2 * N_LANDMARKS)] | None = None
    confidence: Annotated[bytes, _exactly(4 * N_LANDMARKS)] | None = None
    pose: Annotated[bytes, _exactly(14 * 8)] | None = None
    features: bytes | None = None        # lengths of these two depend on the names: each FrameCodec
    events: list[str] | None = None
    timings: bytes | None = None         # ... decodes into a subclass that fixes them (_wire_type)
    ground_truth: dict[str, Any] | None = None
    preview: bytes | None = None


class _NamedFloats:
    """A name -> float map on the wire as float32 little-endian bytes in the names' order (the names
    travel once, in ``describe``): one struct call each way instead of a msgpack float per value."""

    def __init__(self, names: list[str], missing: float):
        self.names, self.missing = list(names), missing
        self.struct = struct.Struct(f"<{len(self.names)}f")
        # every name's value in one C call (itemgetter of one name returns the value, not a tuple)
        getter = operator.itemgetter(*self.names) if self.names else (lambda d: ())
        self._all = getter if len(self.names) != 1 else (lambda d: (getter(d),))

    def pack(self, values: dict[str, float]) -> bytes | None:
        if not values:
            return None
        try:
            return self.struct.pack(*self._all(values))
        except KeyError:                                      # a name without a value: the missing marker
            get, missing = values.get, self.missing
            return self.struct.pack(*[get(n, missing) for n in self.names])

    def unpack(self, b: bytes | None) -> dict[str, float]:
        return {} if b is None else dict(zip(self.names, self.struct.unpack(b)))


class _FromWire:
    """A field of a decoded frame that is built from its (already validated) wire value on first
    access and then kept in the instance (like functools.cached_property: a non-data descriptor, so
    later reads and writes go straight to the instance dict): a subscriber that reads only the pose
    never pays for the feature map."""

    def __init__(self, wire_name: str, build):
        self.wire_name, self.build = wire_name, build

    def __set_name__(self, owner, name: str) -> None:
        self.name = name

    def __get__(self, frame, owner=None):
        if frame is None:
            return self
        d = frame.__dict__
        v = d[self.name] = self.build(d["_codec"], getattr(d["_wire"], self.wire_name))
        return v


def _scalar(wire_name: str) -> property:
    """A scalar field of a decoded frame, kept in its wire struct: read by a C-level attrgetter (no
    copy when decoding, no Python call when reading), written back to the struct."""
    return property(operator.attrgetter("_wire." + wire_name), lambda f, v: setattr(f._wire, wire_name, v))


class _DecodedFrame(Frame):
    """What ``FrameCodec.from_wire`` returns: a ``Frame`` whose every field was checked on arrival
    (by msgspec, against ``_Wire``). Scalars are read from the wire struct; the arrays, the pose and
    the name -> value maps are built when first used (``_FromWire``). Copying, pickling or
    ``dataclasses.replace`` give a plain ``Frame``."""

    frame_id = _scalar("frame_id")
    t_capture_ns = _scalar("t_capture_ns")
    t_processed_ns = _scalar("t_processed_ns")
    t_published_ns = _scalar("t_published_ns")
    face = _scalar("face")
    image_size = _scalar("image_size")
    box = _scalar("box")
    face_confidence = _scalar("face_confidence")
    events = _scalar("events")
    ground_truth = _scalar("ground_truth")
    preview_jpeg = _scalar("preview")
    landmarks = _FromWire("landmarks", lambda c, b: None if b is None else np.frombuffer(b, _F32).reshape(N_LANDMARKS, 2))
    confidence = _FromWire("confidence", lambda c, b: None if b is None else np.frombuffer(b, _F32))
    pose = _FromWire("pose", lambda c, b: None if b is None else Pose.from_wire(b))
    features = _FromWire("features", lambda c, b: c._features.unpack(b))
    timings_ms = _FromWire("timings", lambda c, b: c._timings.unpack(b))

    def __new__(cls, *args, **kwargs):       # a dataclass constructor call (replace) makes a plain Frame
        return Frame(*args, **kwargs)

    def __reduce__(self):                    # copy and pickle: a plain Frame with the same values
        return Frame, tuple(getattr(self, f.name) for f in fields(Frame))


_new_decoded = object.__new__


def _numpy_to_python(obj: Any) -> Any:
    """msgspec's hook for what it does not encode itself: numpy scalars and arrays (e.g. in ground_truth)."""
    if isinstance(obj, (np.generic, np.ndarray)):
        return obj.tolist()
    raise TypeError(f"cannot encode {type(obj).__name__} in a frame")


# msgpack bytes of a frame array: msgspec's encoder (~4x faster than msgpack.packb here), made once
# (a reused Encoder skips the per-call set-up of msgspec.msgpack.encode; each codec keeps a Decoder).
pack_wire = msgspec.msgpack.Encoder(enc_hook=_numpy_to_python).encode


def _wire_type(n_features: int, n_stages: int) -> type[_Wire]:
    """_Wire with the byte lengths of one schema's features and timings, so msgspec checks them too
    (a redefined field keeps its position)."""
    f32s = lambda n: Annotated[bytes, _exactly(4 * n)] | None
    return type("_Wire", (_Wire,), {"__annotations__": {"features": f32s(n_features), "timings": f32s(n_stages)},
                                    "features": None, "timings": None})


def _bad_frame(e: msgspec.DecodeError) -> ValueError:
    """msgspec names the position (`$[12]`); say which field that is."""
    m = re.search(r"\$\[(\d+)\]", str(e))
    name = FIELD_NAMES[int(m.group(1))] if m and int(m.group(1)) < N_FIELDS else None
    return ValueError(f"bad frame: {name + ': ' if name else ''}{e}")


class FrameCodec:
    """Encodes/decodes frames for one daemon's schema (its feature and stage names from ``describe``)."""

    def __init__(self, feature_names: list[str], stage_names: list[str]):
        self.feature_names = list(feature_names)
        self.stage_names = list(stage_names)
        self._features = _NamedFloats(self.feature_names, _NAN)     # NaN = not available
        self._timings = _NamedFloats(self.stage_names, 0.0)         # a stage that did not run took 0 ms
        self._wire_type = _wire_type(len(self.feature_names), len(self.stage_names))
        self._decode_wire = msgspec.msgpack.Decoder(self._wire_type).decode

    def to_wire(self, f: Frame) -> list[Any]:
        lm, cf, pose = f.landmarks, f.confidence, f.pose
        # numpy scalars (an np.int64 id, np.float64 box corners) are converted by pack_wire's hook;
        # tuples go out as msgpack arrays. The arrays' usual case is tested inline (a call costs more).
        return [SCHEMA_VERSION, f.frame_id, f.t_capture_ns, f.t_processed_ns, f.t_published_ns, bool(f.face),
                f.image_size, f.box, f.face_confidence,
                lm.tobytes() if type(lm) is np.ndarray and lm.dtype is _F32 and lm.shape == _LANDMARKS_SHAPE
                else _f32_bytes(lm, _LANDMARKS_SHAPE),
                cf.tobytes() if type(cf) is np.ndarray and cf.dtype is _F32 and cf.shape == _CONFIDENCE_SHAPE
                else _f32_bytes(cf, _CONFIDENCE_SHAPE),
                None if pose is None else pose.to_wire(), self._features.pack(f.features), f.events,
                self._timings.pack(f.timings_ms), f.ground_truth, f.preview_jpeg]

    def encode(self, f: Frame) -> bytes:
        return pack_wire(self.to_wire(f))

    def from_wire(self, v: Any) -> Frame:
        """A typed frame from a decoded msgpack array; ValueError names the first bad field."""
        try:
            # builtin_types: bytes arrive as bytes (msgpack bin); a str is an error, not base64
            return self._frame(msgspec.convert(v, self._wire_type, builtin_types=(bytes,)))
        except msgspec.ValidationError as e:
            raise _bad_frame(e) from None

    def decode(self, payload: bytes) -> Frame:
        """A typed frame from msgpack bytes (parsed and checked in one pass); ValueError if bad."""
        try:
            return self._frame(self._decode_wire(payload))
        except msgspec.DecodeError as e:     # ValidationError is a DecodeError
            raise _bad_frame(e) from None

    def _frame(self, w: _Wire) -> Frame:
        if w.schema != SCHEMA_VERSION:
            raise ValueError(f"unsupported frame schema {w.schema!r}")
        if w.image_size is None:                 # not selected: the Frame defaults
            w.image_size = (0, 0)
        if w.events is None:
            w.events = []
        f = _new_decoded(_DecodedFrame)
        f.__dict__ = {"_codec": self, "_wire": w, "t_received_ns": 0}
        return f
