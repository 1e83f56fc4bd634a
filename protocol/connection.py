"""The connection state machine, sans-IO (h11's design): bytes in, events out, no sockets, no clocks
except where the caller passes them.

    conn = Connection(SERVER)
    conn.receive_data(chunk)          # b"" means the peer closed
    while (ev := conn.next_event()) is not NEED_DATA: ...
    sock.sendall(conn.send_end(stream_id, StatusCode.OK))

Everything the peer sends is validated here. A violation never raises: ``next_event`` returns a
``Violation(code, message)`` once, the connection stops reading, and the caller sends
``send_goaway(v.code, v.message)`` and closes. Lengths are checked against the limit from the header
*before* a payload is buffered. Send methods return bytes (one header+payload string per frame, so the
caller writes it in one call). Local misuse (sending on a closed stream, an oversized message) raises
``ProtocolUsageError``: that is a bug in our own code, not input. Spec: docs/protocol.md.
"""

from __future__ import annotations

import hmac
import struct
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import msgpack

from facemocap.protocol.status import StatusCode

PROTOCOL_VERSION = 1
SUPPORTED_VERSIONS = (1,)
MAGIC = b"\x89FMP\r\n\x1a\n"   # PNG-style: non-ASCII first byte, CR-LF and ^Z catch text/HTTP clients

HEADER = struct.Struct(">BBHII")   # kind, flags, reserved (0), stream id, payload length
HEADER_SIZE = HEADER.size          # 12
MAX_STREAM_ID = 2**31 - 1


class Kind(int, Enum):
    HELLO = 1      # client → server, stream 0, first frame
    WELCOME = 2    # server → client, stream 0, answer to HELLO
    REQUEST = 3    # client → server, opens stream N (N strictly increasing)
    DATA = 4       # server → client, one message on stream N
    END = 5        # server → client, closes stream N with a status
    CANCEL = 6     # client → server, closes stream N
    CREDIT = 7     # client → server, grants N more messages on a subscription
    PING = 8       # either way, stream 0
    PONG = 9       # either way, stream 0
    GOAWAY = 10    # either way, stream 0: the sender is closing the connection


# The members as module constants too: an Enum attribute lookup costs ~170 ns in Python 3.11, and
# the parser compares kinds several times per frame (a kind added above must be added here).
HELLO, WELCOME, REQUEST, DATA, END, CANCEL, CREDIT, PING, PONG, GOAWAY = Kind

# Which kinds each side may receive, and whether they live on stream 0. Plain ints: an Enum member
# hashes in Python code, and these are looked up for every frame.
_KINDS = {k.value: k for k in Kind}
_CONNECTION_KINDS = frozenset(int(k) for k in (HELLO, WELCOME, PING, PONG, GOAWAY))
_SERVER_RECEIVES = frozenset(int(k) for k in (HELLO, REQUEST, CANCEL, CREDIT, PING, PONG, GOAWAY))
_CLIENT_RECEIVES = frozenset(int(k) for k in (WELCOME, DATA, END, PING, PONG, GOAWAY))


@dataclass(frozen=True)
class Limits:
    """What one side accepts. Each default's precedent is in docs/protocol.md ("Limits")."""

    max_frame_size: int = 4 * 1024 * 1024   # gRPC's default max receive message size (4 MiB)
    max_concurrent_streams: int = 100       # HTTP/2 (RFC 9113 §6.5.2) asks for at least 100
    max_metadata_size: int = 8 * 1024       # gRPC's suggested metadata cap (8 KiB): HELLO and REQUEST
    max_credit: int = 64                    # outstanding credit per subscription (bounds in-flight bytes)

    def to_wire(self) -> dict[str, int]:
        return {"max_frame_size": self.max_frame_size, "max_concurrent_streams": self.max_concurrent_streams,
                "max_metadata_size": self.max_metadata_size, "max_credit": self.max_credit}


# A server only receives small control frames; it advertises this smaller receive limit.
SERVER_LIMITS = Limits(max_frame_size=64 * 1024)
CLIENT_LIMITS = Limits()


class Role(Enum):
    CLIENT = "client"
    SERVER = "server"


CLIENT, SERVER = Role.CLIENT, Role.SERVER


class _Sentinel:
    def __init__(self, name: str):
        self.name = name

    def __repr__(self) -> str:
        return self.name


NEED_DATA = _Sentinel("NEED_DATA")   # feed more bytes
CLOSED = _Sentinel("CLOSED")         # nothing more will come (after Violation, GoAway read-out or EOF)
_SKIP = _Sentinel("_SKIP")


# ---- events ---------------------------------------------------------------------------------------

@dataclass
class Hello:
    versions: list[int]
    token: str | None
    client: str
    limits: dict[str, int]


@dataclass
class Welcome:
    version: int
    server: str
    limits: dict[str, int]
    clock: dict[str, int]      # {"monotonic_ns", "wall_ns"}: one instant on the server's two clocks


@dataclass
class Request:
    stream_id: int
    method: str
    params: dict[str, Any]
    timeout_ms: int | None
    metadata: dict[str, Any]


@dataclass
class Data:
    stream_id: int
    message: Any               # one decoded msgpack object
    size: int = 0              # payload bytes


@dataclass
class End:
    stream_id: int
    code: int
    message: str
    details: Any = None


@dataclass
class Cancel:
    stream_id: int


@dataclass
class Credit:
    stream_id: int
    n: int


@dataclass
class Ping:
    ping_id: int
    t_sent_ns: int             # sender's monotonic clock


@dataclass
class Pong:
    ping_id: int
    t1_ns: int                 # ping sent (pinger's clock)
    t2_ns: int                 # ping received (responder's clock)
    t3_ns: int                 # pong sent (responder's clock)

    def rtt_ns(self, t4_ns: int) -> int:
        """Round trip without the responder's turnaround (NTP's delay)."""
        return (t4_ns - self.t1_ns) - (self.t3_ns - self.t2_ns)

    def offset_ns(self, t4_ns: int) -> int:
        """Responder's clock minus pinger's clock (NTP's offset); t4 = pong received, pinger's clock."""
        return ((self.t2_ns - self.t1_ns) + (self.t3_ns - t4_ns)) // 2


@dataclass
class GoAway:
    code: int
    message: str
    last_stream_id: int


@dataclass
class StreamError:
    """The peer's request on this stream is refused (not the connection): answer with
    ``send_end(stream_id, code, message)``."""

    stream_id: int
    code: int
    message: str


@dataclass
class Violation:
    """The peer broke the protocol. Send ``send_goaway(code, message)`` and close the connection."""

    code: int
    message: str


@dataclass
class ConnectionClosed:
    """The peer closed cleanly at a frame boundary."""


class ProtocolUsageError(RuntimeError):
    """Our own code misused the connection (a bug, not bad input)."""


class _Fail(Exception):
    def __init__(self, code: StatusCode, message: str):
        super().__init__(message)
        self.code = code


def check_token(expected: str | None, given: Any) -> bool:
    """Constant-time token comparison (hmac.compare_digest); no token configured accepts anyone."""
    if expected is None:
        return True
    if not isinstance(given, str):
        return False
    return hmac.compare_digest(expected.encode(), given.encode())


def _pack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def _unpack(payload: bytes) -> Any:
    try:
        return msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception as e:   # ExtraData, FormatError, StackError, UnicodeDecodeError, TypeError, ...
        raise _Fail(StatusCode.INVALID_ARGUMENT, f"payload is not one valid msgpack object ({type(e).__name__})")


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _need_map(v: Any, what: str) -> dict:
    if not isinstance(v, dict) or not all(isinstance(k, str) for k in v):
        raise _Fail(StatusCode.INVALID_ARGUMENT, f"{what} payload must be a map with string keys")
    return v


def _limits_of(v: Any) -> dict[str, int]:
    if v is None:
        return {}
    if not isinstance(v, dict) or not all(isinstance(k, str) and _is_int(x) and x >= 0 for k, x in v.items()):
        raise _Fail(StatusCode.INVALID_ARGUMENT, "limits must map names to non-negative integers")
    return dict(v)


class Connection:
    """One end of one connection. ``role`` says which end; ``limits`` are what *this* end accepts."""

    def __init__(self, role: Role, limits: Limits | None = None):
        self.role = role
        self.limits = limits or (SERVER_LIMITS if role is SERVER else CLIENT_LIMITS)
        self.peer_limits: dict[str, int] = {}
        self.handshake_done = False
        self.closed = False              # input side: no more events after a violation / GOAWAY / EOF
        self.goaway_sent = False
        self.last_stream_id = 0          # highest stream id opened (by the client)
        self.open_streams: set[int] = set()
        # Streams whose DATA payloads are handed over as bytes, not msgpack-decoded here: the caller
        # decodes them with its own typed decoder and owns their validation (the client's frame
        # subscriptions: one typed pass instead of a generic one plus a conversion).
        self.raw_streams: set[int] = set()
        self._receives = _SERVER_RECEIVES if role is SERVER else _CLIENT_RECEIVES
        self._first = HELLO if role is SERVER else WELCOME      # the peer's first frame
        self._buf = bytearray()
        self._pos = 0
        self._magic_ok = False
        self._greeted = False            # the peer's HELLO/WELCOME has been read
        self._eof = False
        self._magic_sent = False
        self._next_ping_id = 1

    # ---- input -----------------------------------------------------------------------------------

    def receive_data(self, data: bytes) -> None:
        """Feed bytes from the socket; ``b""`` means the peer closed its side."""
        if self.closed:
            return
        if data:
            self._buf += data
        else:
            self._eof = True

    def next_event(self) -> Any:
        if self.closed:
            return CLOSED
        try:
            ev = self._parse()
            while ev is _SKIP:     # a frame for a stream we already closed (a race): dropped
                ev = self._parse()
        except _Fail as f:
            self.closed = True
            self._buf.clear()
            return Violation(int(f.code), str(f))
        if isinstance(ev, (GoAway, ConnectionClosed)):
            self.closed = True
        return ev

    @property
    def buffered(self) -> int:
        """Bytes received but not yet turned into events (bounded by one frame's limit)."""
        return len(self._buf) - self._pos

    def _available(self) -> int:
        return len(self._buf) - self._pos

    def _parse(self) -> Any:
        if not self._magic_ok:
            n = min(self._available(), len(MAGIC))
            if bytes(self._buf[self._pos:self._pos + n]) != MAGIC[:n]:
                raise _Fail(StatusCode.INVALID_ARGUMENT, "not a facemocap connection (bad magic)")
            if n < len(MAGIC):
                return self._at_boundary_need_data(n)
            self._pos += len(MAGIC)
            self._magic_ok = True
        buf, pos = self._buf, self._pos
        if len(buf) - pos < HEADER_SIZE:
            return self._at_boundary_need_data(len(buf) - pos)
        kind_n, _flags, reserved, stream_id, length = HEADER.unpack_from(buf, pos)
        kind = self._check_header(kind_n, reserved, stream_id, length)
        end = pos + HEADER_SIZE + length
        if len(buf) < end:
            if self._eof:
                raise _Fail(StatusCode.DATA_LOSS,
                            f"connection closed mid-frame ({len(buf) - pos} of {HEADER_SIZE + length} bytes)")
            return NEED_DATA
        payload = buf[pos + HEADER_SIZE:end]     # a bytearray copy; msgpack reads it as is
        if end == len(buf):
            buf.clear()
            self._pos = 0
        elif end > 65536:
            del buf[:end]
            self._pos = 0
        else:
            self._pos = end
        return self._event(kind, stream_id, payload)

    def _at_boundary_need_data(self, have: int) -> Any:
        if not self._eof:
            return NEED_DATA
        if have == 0 and self._magic_ok:
            return ConnectionClosed()
        if have == 0 and not self._magic_ok and self._pos == 0:
            return ConnectionClosed()
        raise _Fail(StatusCode.DATA_LOSS, f"connection closed mid-frame ({have} bytes of a header)")

    def _check_header(self, kind_n: int, reserved: int, stream_id: int, length: int) -> Kind:
        # Everything here is decided from the 12 header bytes alone, before any payload is buffered.
        if reserved != 0:
            raise _Fail(StatusCode.INVALID_ARGUMENT, "reserved header bits must be zero")
        kind = _KINDS.get(kind_n)
        if kind is None:
            raise _Fail(StatusCode.UNIMPLEMENTED, f"unknown frame kind {kind_n}")
        limit = self.limits.max_frame_size if self._greeted else self.limits.max_metadata_size
        if length > limit:
            raise _Fail(StatusCode.RESOURCE_EXHAUSTED, f"frame of {length} bytes exceeds the limit of {limit}")
        if kind_n not in self._receives:
            raise _Fail(StatusCode.INVALID_ARGUMENT, f"{kind.name} may not be sent to a {self.role.value}")
        first = self._first
        if not self._greeted and kind is not first and kind is not GOAWAY:
            raise _Fail(StatusCode.INVALID_ARGUMENT, f"expected {first.name} first, got {kind.name}")
        if self._greeted and kind is first:
            raise _Fail(StatusCode.INVALID_ARGUMENT, f"duplicate {kind.name}")
        on_connection = kind_n in _CONNECTION_KINDS
        if on_connection != (stream_id == 0):
            raise _Fail(StatusCode.INVALID_ARGUMENT,
                        f"{kind.name} must be on stream 0" if on_connection
                        else f"{kind.name} needs a stream id other than 0")
        if stream_id > MAX_STREAM_ID:
            raise _Fail(StatusCode.INVALID_ARGUMENT, "stream id above 2^31-1")
        if kind is REQUEST:
            if stream_id <= self.last_stream_id:
                raise _Fail(StatusCode.INVALID_ARGUMENT,
                            f"stream id {stream_id} not above the last one ({self.last_stream_id})")
        elif stream_id > self.last_stream_id and not on_connection:
            raise _Fail(StatusCode.INVALID_ARGUMENT, f"{kind.name} on stream {stream_id}, which was never opened")
        return kind

    def _event(self, kind: Kind, sid: int, payload: bytes) -> Any:
        if kind is DATA and payload:     # the hot one first
            msg = payload if sid in self.raw_streams else _unpack(payload)
            if sid not in self.open_streams:
                return _SKIP   # we cancelled it; late data is dropped
            return Data(sid, msg, len(payload))
        if kind is CANCEL:   # the only kind whose payload may be empty
            if payload:
                _unpack(payload)
            if sid in self.open_streams:
                self.open_streams.discard(sid)
                return Cancel(sid)
            return _SKIP   # already closed here: a race, not an error
        if not payload:
            raise _Fail(StatusCode.INVALID_ARGUMENT, f"{kind.name} needs a payload")
        if kind is REQUEST:
            self.last_stream_id = sid
            if len(payload) > self.limits.max_metadata_size:
                return StreamError(sid, int(StatusCode.RESOURCE_EXHAUSTED),
                                   f"request of {len(payload)} bytes exceeds {self.limits.max_metadata_size}")
            v = _need_map(_unpack(payload), "REQUEST")
            method, params, timeout, meta = v.get("method"), v.get("params"), v.get("timeout_ms"), v.get("metadata")
            if not isinstance(method, str) or not method:
                return StreamError(sid, int(StatusCode.INVALID_ARGUMENT), "method must be a non-empty string")
            if params is None:
                params = {}
            if not isinstance(params, dict):
                return StreamError(sid, int(StatusCode.INVALID_ARGUMENT), "params must be a map")
            if timeout is not None and not (_is_int(timeout) and timeout >= 0):
                return StreamError(sid, int(StatusCode.INVALID_ARGUMENT), "timeout_ms must be a non-negative integer")
            if meta is not None and not isinstance(meta, dict):
                return StreamError(sid, int(StatusCode.INVALID_ARGUMENT), "metadata must be a map")
            if len(self.open_streams) >= self.limits.max_concurrent_streams:
                return StreamError(sid, int(StatusCode.RESOURCE_EXHAUSTED),
                                   f"more than {self.limits.max_concurrent_streams} concurrent streams")
            self.open_streams.add(sid)
            return Request(sid, method, params, timeout, meta or {})
        if kind is END:
            v = _need_map(_unpack(payload), "END")
            code, message = v.get("code"), v.get("message", "")
            if not _is_int(code) or code < 0 or not isinstance(message, str):
                raise _Fail(StatusCode.INVALID_ARGUMENT, "END needs an integer code and a string message")
            if sid not in self.open_streams:
                return _SKIP
            self.open_streams.discard(sid)
            self.raw_streams.discard(sid)
            return End(sid, code, message, v.get("details"))
        if kind is CREDIT:
            n = _unpack(payload)
            if not _is_int(n) or not 0 < n <= MAX_STREAM_ID:
                raise _Fail(StatusCode.INVALID_ARGUMENT, "CREDIT payload must be a positive integer")
            if sid not in self.open_streams:
                return _SKIP
            return Credit(sid, n)
        if kind is PING:
            v = _unpack(payload)
            if not (isinstance(v, list) and len(v) >= 2 and all(_is_int(x) for x in v[:2])):
                raise _Fail(StatusCode.INVALID_ARGUMENT, "PING payload must be [id, t_sent_ns]")
            return Ping(v[0], v[1])
        if kind is PONG:
            v = _unpack(payload)
            if not (isinstance(v, list) and len(v) >= 4 and all(_is_int(x) for x in v[:4])):
                raise _Fail(StatusCode.INVALID_ARGUMENT, "PONG payload must be [id, t1, t2, t3]")
            return Pong(*v[:4])
        if kind is GOAWAY:
            v = _need_map(_unpack(payload), "GOAWAY")
            code, message, last = v.get("code"), v.get("message", ""), v.get("last_stream_id", 0)
            if not _is_int(code) or not isinstance(message, str) or not _is_int(last):
                raise _Fail(StatusCode.INVALID_ARGUMENT, "GOAWAY needs code, message, last_stream_id")
            return GoAway(code, message, last)
        if kind is HELLO:
            v = _need_map(_unpack(payload), "HELLO")
            versions, token, client = v.get("versions"), v.get("token"), v.get("client", "")
            if not (isinstance(versions, list) and versions and all(_is_int(x) for x in versions)):
                raise _Fail(StatusCode.INVALID_ARGUMENT, "HELLO needs a non-empty list of integer versions")
            if token is not None and not isinstance(token, str):
                raise _Fail(StatusCode.INVALID_ARGUMENT, "HELLO token must be a string")
            if not isinstance(client, str):
                raise _Fail(StatusCode.INVALID_ARGUMENT, "HELLO client must be a string")
            self.peer_limits = _limits_of(v.get("limits"))
            self._greeted = True
            return Hello(versions, token, client, self.peer_limits)
        if kind is WELCOME:
            v = _need_map(_unpack(payload), "WELCOME")
            version, server, clock = v.get("version"), v.get("server", ""), v.get("clock") or {}
            if version not in SUPPORTED_VERSIONS:
                raise _Fail(StatusCode.FAILED_PRECONDITION, f"server chose unsupported version {version!r}")
            if not isinstance(server, str) or not isinstance(clock, dict):
                raise _Fail(StatusCode.INVALID_ARGUMENT, "WELCOME server must be a string, clock a map")
            self.peer_limits = _limits_of(v.get("limits"))
            self.handshake_done = self._greeted = True
            return Welcome(version, server, self.peer_limits, clock)
        raise AssertionError(kind)  # pragma: no cover - every kind is handled above

    # ---- output ----------------------------------------------------------------------------------

    def _frame(self, kind: Kind, stream_id: int, payload: bytes) -> bytes:
        limit = self.peer_limits.get("max_frame_size", CLIENT_LIMITS.max_frame_size if self.role is SERVER
                                     else SERVER_LIMITS.max_frame_size)
        if not self.handshake_done:
            limit = min(limit, Limits().max_metadata_size)
        if len(payload) > limit:
            raise ProtocolUsageError(f"{kind.name} of {len(payload)} bytes exceeds the peer's limit of {limit}")
        head = HEADER.pack(kind, 0, 0, stream_id, len(payload))
        if not self._magic_sent:
            self._magic_sent = True
            head = MAGIC + head
        return head + payload

    def send_hello(self, token: str | None = None, client: str = "", versions=SUPPORTED_VERSIONS) -> bytes:
        assert self.role is CLIENT
        return self._frame(HELLO, 0, _pack({"versions": list(versions), "token": token, "client": client,
                                            "limits": self.limits.to_wire()}))

    def send_welcome(self, server: str, clock: dict[str, int], version: int = PROTOCOL_VERSION) -> bytes:
        assert self.role is SERVER
        out = self._frame(WELCOME, 0, _pack({"version": version, "server": server,
                                             "limits": self.limits.to_wire(), "clock": clock}))
        self.handshake_done = True
        return out

    def send_request(self, method: str, params: dict | None = None, timeout_ms: int | None = None,
                     metadata: dict | None = None) -> tuple[int, bytes]:
        assert self.role is CLIENT
        if self.closed or self.goaway_sent:
            raise ProtocolUsageError("connection is closing")
        sid = self.last_stream_id + 1
        if sid > MAX_STREAM_ID:
            raise ProtocolUsageError("stream ids exhausted; open a new connection")
        body = {"method": method, "params": params or {}}
        if timeout_ms is not None:
            body["timeout_ms"] = int(timeout_ms)
        if metadata:
            body["metadata"] = metadata
        out = self._frame(REQUEST, sid, _pack(body))
        self.last_stream_id = sid
        self.open_streams.add(sid)
        return sid, out

    def send_data(self, stream_id: int, message: Any) -> bytes:
        return self.send_data_raw(stream_id, _pack(message))

    def send_data_raw(self, stream_id: int, payload: bytes) -> bytes:
        """DATA with an already-encoded msgpack payload (a frame encoded once for all subscribers)."""
        if stream_id not in self.open_streams:
            raise ProtocolUsageError(f"stream {stream_id} is not open")
        return self._frame(DATA, stream_id, payload)

    def send_end(self, stream_id: int, code: int = StatusCode.OK, message: str = "", details: Any = None) -> bytes:
        self.open_streams.discard(stream_id)
        body: dict[str, Any] = {"code": int(code), "message": message}
        if details is not None:
            body["details"] = details
        return self._frame(END, stream_id, _pack(body))

    def send_cancel(self, stream_id: int) -> bytes:
        self.open_streams.discard(stream_id)
        self.raw_streams.discard(stream_id)
        return self._frame(CANCEL, stream_id, b"")

    def send_credit(self, stream_id: int, n: int) -> bytes:
        return self._frame(CREDIT, stream_id, _pack(int(n)))

    def send_ping(self, t_sent_ns: int) -> tuple[int, bytes]:
        pid = self._next_ping_id
        self._next_ping_id += 1
        return pid, self._frame(PING, 0, _pack([pid, int(t_sent_ns)]))

    def send_pong(self, ping: Ping, t_received_ns: int, t_sent_ns: int) -> bytes:
        return self._frame(PONG, 0, _pack([ping.ping_id, ping.t_sent_ns, int(t_received_ns), int(t_sent_ns)]))

    def send_goaway(self, code: int, message: str = "") -> bytes:
        self.goaway_sent = True
        return self._frame(GOAWAY, 0, _pack({"code": int(code), "message": message,
                                             "last_stream_id": self.last_stream_id}))


def choose_version(offered: list[int]) -> int | None:
    common = set(offered) & set(SUPPORTED_VERSIONS)
    return max(common) if common else None
