"""The recording format (``.fmcap``): a header and one msgpack frame per record. Spec: docs/recording.md.

Sans-IO like the wire protocol: :class:`RecordingEncoder` turns a header and frames into bytes and
:class:`RecordingDecoder` turns bytes back into events; nothing here touches a socket. The small file
helpers at the bottom (:func:`open_recording`, :class:`RecordingWriter`) are the only I/O.

Crash safety: every record carries its length and a CRC-32 and is written with one ``write`` call,
so a file cut by a kill (or a full disk) ends in at most one partial record. The reader returns
everything up to the cut and warns; nothing after a good record is ever needed to read it.
"""

from __future__ import annotations

import os
import struct
import time
import warnings
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import msgpack

from facemocap.protocol.frame import SCHEMA_VERSION, Frame, FrameCodec

MAGIC = b"\x89FMCAP\r\n"          # high bit catches 7-bit transfers, CR LF catches newline mangling
FORMAT_VERSION = 1
RECORD_HEADER = struct.Struct(">IBI")  # payload length, kind, CRC-32 of the payload (big-endian)

KIND_HEADER = 1   # msgpack map: RecordingHeader.to_wire()
KIND_FRAME = 2    # msgpack array: the frame exactly as FrameCodec encodes it on the wire
KIND_END = 3      # msgpack map: summary written by a clean close (absent when the recorder was killed)

MAX_HEADER_BYTES = 1 << 20     # 1 MiB: names and daemon info are a few KiB
MAX_RECORD_BYTES = 16 << 20    # 16 MiB: a frame is ~1 KiB, ~100 KiB with a preview JPEG


class RecordingError(ValueError):
    """The bytes are not a readable facemocap recording."""


class NotARecordingError(RecordingError):
    """The file does not start with the recording magic (not a .fmcap file at all)."""


class RecordingTruncatedWarning(UserWarning):
    """The recording ends in the middle of a record, or without its end record (recorder killed)."""


@dataclass
class RecordingHeader:
    """What a reader needs to decode the frames without a daemon, plus provenance."""

    feature_names: list[str]
    stage_names: list[str]
    frame_schema: int = SCHEMA_VERSION
    created_unix_ns: int = 0
    # One simultaneous reading of the daemon's monotonic clock and the wall clock, so that
    # t_capture_ns (daemon monotonic) maps to wall-clock time: unix = t - monotonic_ns + unix_ns.
    clock_monotonic_ns: int | None = None
    clock_unix_ns: int | None = None
    source: dict[str, Any] = field(default_factory=dict)  # e.g. the daemon's `info` answer
    extra: dict[str, Any] = field(default_factory=dict)   # keys this version does not know, kept

    def to_wire(self) -> dict[str, Any]:
        return {**self.extra, "format": "facemocap.recording", "version": FORMAT_VERSION,
                "frame_schema": self.frame_schema, "feature_names": list(self.feature_names),
                "stage_names": list(self.stage_names), "created_unix_ns": int(self.created_unix_ns),
                "clock": None if self.clock_monotonic_ns is None else
                {"monotonic_ns": int(self.clock_monotonic_ns), "unix_ns": int(self.clock_unix_ns or 0)},
                "source": self.source}

    @classmethod
    def from_wire(cls, m: Any) -> "RecordingHeader":
        if not isinstance(m, dict) or m.get("format") != "facemocap.recording":
            raise RecordingError("the first record is not a facemocap recording header")
        if not isinstance(m.get("version"), int) or m["version"] > FORMAT_VERSION:
            raise RecordingError(f"recording format version {m.get('version')!r} is newer than this "
                                 f"facemocap reads ({FORMAT_VERSION}); upgrade facemocap")
        names, stages = m.get("feature_names"), m.get("stage_names")
        if not (isinstance(names, list) and all(isinstance(n, str) for n in names)
                and isinstance(stages, list) and all(isinstance(n, str) for n in stages)):
            raise RecordingError("recording header: feature_names/stage_names must be lists of strings")
        clock = m.get("clock") if isinstance(m.get("clock"), dict) else {}
        known = {"format", "version", "frame_schema", "feature_names", "stage_names",
                 "created_unix_ns", "clock", "source"}
        return cls(feature_names=names, stage_names=stages,
                   frame_schema=int(m.get("frame_schema", SCHEMA_VERSION)),
                   created_unix_ns=int(m.get("created_unix_ns") or 0),
                   clock_monotonic_ns=clock.get("monotonic_ns"), clock_unix_ns=clock.get("unix_ns"),
                   source=m.get("source") if isinstance(m.get("source"), dict) else {},
                   extra={k: v for k, v in m.items() if k not in known})

    def codec(self) -> FrameCodec:
        return FrameCodec(self.feature_names, self.stage_names)

    def unix_ns(self, t_monotonic_ns: int) -> int | None:
        """Wall-clock time of a daemon timestamp, when the header carries a clock anchor."""
        if self.clock_monotonic_ns is None or self.clock_unix_ns is None:
            return None
        return t_monotonic_ns - self.clock_monotonic_ns + self.clock_unix_ns


@dataclass
class RecordingEnd:
    """The summary a clean close writes. Its absence means the recorder did not close the file."""

    frames: int
    info: dict[str, Any] = field(default_factory=dict)


def _pack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def _record(kind: int, payload: bytes) -> bytes:
    if len(payload) > MAX_RECORD_BYTES:
        raise RecordingError(f"record of {len(payload)} bytes exceeds the {MAX_RECORD_BYTES}-byte limit")
    return RECORD_HEADER.pack(len(payload), kind, zlib.crc32(payload)) + payload


class RecordingEncoder:
    """Bytes for a recording: ``start()`` once, ``frame()`` per frame, ``end()`` on a clean close."""

    def __init__(self, header: RecordingHeader):
        self.header = header
        self.codec = header.codec()
        self.frames = 0

    def start(self) -> bytes:
        return MAGIC + _record(KIND_HEADER, _pack(self.header.to_wire()))

    def frame(self, frame: Frame) -> bytes:
        return self.frame_payload(self.codec.encode(frame))

    def frame_payload(self, payload: bytes) -> bytes:
        """A frame already encoded by a codec with the header's names (no re-encode)."""
        self.frames += 1
        return _record(KIND_FRAME, payload)

    def end(self, **info: Any) -> bytes:
        return _record(KIND_END, _pack({"frames": self.frames, **info}))


class RecordingDecoder:
    """Feed bytes, get ``RecordingHeader`` then ``Frame``s then maybe ``RecordingEnd``.

    Raises :class:`NotARecordingError` / :class:`RecordingError` on bytes that are not a
    recording or a corrupt record; ``truncated_bytes`` tells how much is left over after the
    last complete record (non-zero at end of file means the file was cut).
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._pos = 0            # absolute offset of _buf[0] in the stream, for messages
        self._magic_ok = False
        self.header: RecordingHeader | None = None
        self.codec: FrameCodec | None = None
        self.ended: RecordingEnd | None = None
        self.frames = 0

    @property
    def truncated_bytes(self) -> int:
        return len(self._buf)

    def feed(self, data: bytes) -> list[RecordingHeader | Frame | RecordingEnd]:
        self._buf += data
        out: list[RecordingHeader | Frame | RecordingEnd] = []
        if not self._magic_ok:
            n = min(len(self._buf), len(MAGIC))
            if self._buf[:n] != MAGIC[:n]:
                raise NotARecordingError("not a facemocap recording (.fmcap): wrong magic bytes at the start")
            if len(self._buf) < len(MAGIC):
                return out
            del self._buf[:len(MAGIC)]
            self._pos += len(MAGIC)
            self._magic_ok = True
        while len(self._buf) >= RECORD_HEADER.size:
            length, kind, crc = RECORD_HEADER.unpack_from(self._buf)
            limit = MAX_HEADER_BYTES if self.header is None else MAX_RECORD_BYTES
            if length > limit:  # checked before buffering the payload
                raise RecordingError(f"record at byte {self._pos} claims {length} bytes (limit {limit}): "
                                     "corrupt file")
            end = RECORD_HEADER.size + length
            if len(self._buf) < end:
                break
            payload = bytes(self._buf[RECORD_HEADER.size:end])
            if zlib.crc32(payload) != crc:
                raise RecordingError(f"record at byte {self._pos} fails its CRC check: corrupt file")
            event = self._event(kind, payload)
            del self._buf[:end]
            self._pos += end
            if event is not None:
                out.append(event)
        return out

    def _event(self, kind: int, payload: bytes) -> RecordingHeader | Frame | RecordingEnd | None:
        try:
            obj = msgpack.unpackb(payload, raw=False, strict_map_key=False)
        except (ValueError, msgpack.UnpackException) as e:
            raise RecordingError(f"record at byte {self._pos}: bad msgpack ({e})") from None
        if self.header is None:
            if kind != KIND_HEADER:
                raise RecordingError("the first record of a recording must be its header")
            self.header = RecordingHeader.from_wire(obj)
            self.codec = self.header.codec()
            return self.header
        if kind == KIND_FRAME:
            try:
                frame = self.codec.from_wire(obj)
            except (ValueError, TypeError) as e:
                raise RecordingError(f"frame record at byte {self._pos}: {e}") from None
            self.frames += 1
            return frame
        if kind == KIND_END:
            self.ended = RecordingEnd(frames=int(obj.get("frames", self.frames)) if isinstance(obj, dict)
                                      else self.frames, info=obj if isinstance(obj, dict) else {})
            return self.ended
        return None  # a record kind from a newer writer: skipped (append-only evolution)


# ------------------------------------------------------------------ files

READ_CHUNK = 1 << 16


class Recording:
    """A recording file opened for reading. Iterate to get frames with their original timestamps.

    >>> with open_recording("take.fmcap") as rec:
    ...     rec.header.feature_names
    ...     for frame in rec: ...

    When the file was cut (recorder killed, disk full) iteration stops at the last complete frame
    and issues a :class:`RecordingTruncatedWarning`; ``truncated`` and ``complete`` tell afterwards.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._file: BinaryIO = open(self.path, "rb")
        self._decoder = RecordingDecoder()
        self._pending: list[Frame] = []
        self.truncated = False
        try:
            while self._decoder.header is None:
                chunk = self._file.read(READ_CHUNK)
                if not chunk:
                    if self._decoder._magic_ok or self._decoder.truncated_bytes:
                        raise RecordingError(f"{self.path}: recording ends before its header is complete")
                    raise NotARecordingError(f"{self.path}: empty file, not a facemocap recording")
                self._pending += [e for e in self._decoder.feed(chunk) if isinstance(e, Frame)]
        except RecordingError as e:
            self._file.close()
            if str(self.path) in str(e):
                raise
            raise type(e)(f"{self.path}: {e}") from None
        self.header: RecordingHeader = self._decoder.header

    @property
    def complete(self) -> bool:
        """True once iteration reached a clean end record."""
        return self._decoder.ended is not None

    @property
    def end(self) -> RecordingEnd | None:
        return self._decoder.ended

    def __iter__(self) -> Iterator[Frame]:
        yield from self._pending
        self._pending = []
        while self._decoder.ended is None:
            chunk = self._file.read(READ_CHUNK)
            if not chunk:
                break
            try:
                events = self._decoder.feed(chunk)
            except RecordingError as e:
                raise type(e)(f"{self.path}: {e} (after {self._decoder.frames} good frames)") from None
            for event in events:
                if isinstance(event, Frame):
                    yield event
        if self._decoder.ended is None:
            self.truncated = True
            cut = self._decoder.truncated_bytes
            how = (f"ends inside a record ({cut} bytes of an incomplete frame dropped)" if cut
                   else "has no end record")
            warnings.warn(RecordingTruncatedWarning(
                f"{self.path} {how}: the recorder did not close it (killed?); "
                f"read {self._decoder.frames} complete frames up to the cut"), stacklevel=2)

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_recording(path: str | os.PathLike) -> Recording:
    """Open a ``.fmcap`` file; raises :class:`NotARecordingError` for anything else."""
    return Recording(path)


def read_recording(path: str | os.PathLike) -> tuple[RecordingHeader, list[Frame]]:
    """Header and all frames of a recording (warns if it was cut)."""
    with open_recording(path) as rec:
        return rec.header, list(rec)


class RecordingWriter:
    """Writes a recording file, one unbuffered ``write`` per record (crash-safe, see module doc).

    >>> with RecordingWriter("take.fmcap", RecordingHeader(names, stages)) as w:
    ...     w.write(frame)
    """

    def __init__(self, path: str | os.PathLike, header: RecordingHeader, *, fsync: bool = False):
        self.path = Path(path)
        if not header.created_unix_ns:
            header.created_unix_ns = time.time_ns()
        self._encoder = RecordingEncoder(header)
        self._fsync = fsync
        self._file: BinaryIO = open(self.path, "wb", buffering=0)
        self._write(self._encoder.start())
        self.first_t_ns: int | None = None
        self.last_t_ns: int | None = None

    @property
    def frames(self) -> int:
        return self._encoder.frames

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:  # raw files may write less than asked (rare; pipes, signals)
            view = view[self._file.write(view):]

    def write(self, frame: Frame) -> None:
        self._write(self._encoder.frame(frame))
        if self.first_t_ns is None:
            self.first_t_ns = frame.t_capture_ns
        self.last_t_ns = frame.t_capture_ns

    def close(self, **info: Any) -> None:
        if self._file.closed:
            return
        span = {} if self.first_t_ns is None else {"first_t_capture_ns": self.first_t_ns,
                                                  "last_t_capture_ns": self.last_t_ns}
        self._write(self._encoder.end(**span, **info))
        if self._fsync:
            os.fsync(self._file.fileno())
        self._file.close()

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
