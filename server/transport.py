"""The server side of the protocol (docs/protocol.md): an asyncio server in a background thread.

    server = FrameServer(ServerOptions(port=DEFAULT_PORT), codec=FrameCodec(feature_names, stage_names),
                         methods={"params.get": get_params, "calibrate": calibrate})
    server.start()                 # returns once listening; server.port is the bound port
    server.publish(frame)          # from the capture loop: thread-safe, never blocks
    server.close()                 # END UNAVAILABLE on open streams, GOAWAY, close

The daemon's methods are plain functions ``fn(params: dict) -> msgpack-able``, run in a worker thread
(so a slow one never stalls frames); they raise ``RpcError(code, message)`` for a non-OK status.
The server answers ``describe``, ``info`` (the daemon's ``info`` merged with transport stats),
``health.check``, ``health.watch`` and ``frames.subscribe`` itself.

Fan-out: each published frame is encoded once per distinct field selection and shared; every
subscriber gets its own 12-byte header and one write. A subscriber is sent frames only while it has
credit (and its socket buffer is below a cap); otherwise "latest" overwrites a one-frame slot and counts
a drop, "queue" appends to a bounded queue whose overflow ends the stream with RESOURCE_EXHAUSTED.
So a subscriber that stops reading costs at most one frame (or its queue) of memory, and nobody else
waits for it.

``dummy_frame`` / ``DummyPublisher`` below are a *test pattern* for tests and demos of the transport:
they are not face tracking.
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import math
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from facemocap import __version__
from facemocap.eventloop import loop_name, new_event_loop
from facemocap.protocol import DEFAULT_PORT
from facemocap.protocol.connection import (
    PROTOCOL_VERSION, SERVER, SERVER_LIMITS, Cancel, Connection, ConnectionClosed, Credit, GoAway, Hello,
    Limits, NEED_DATA, CLOSED, Ping, Pong, ProtocolUsageError, Request, StreamError, Violation, check_token,
    choose_version)
from facemocap.protocol.frame import (
    F_PREVIEW, FIELD_NAMES, N_LANDMARKS, POSE_NAMES, SCHEMA_VERSION, SELECTABLE_FIELDS, Frame, FrameCodec, Pose,
    pack_wire)
from facemocap.protocol.status import RpcError, StatusCode

__all__ = ["FrameServer", "ServerOptions", "RpcError", "StatusCode", "HEALTH_STATES", "dummy_frame", "DUMMY_FEATURES",
           "DUMMY_STAGES",
           "DummyPublisher"]

log = logging.getLogger(__name__)

HEALTH_STATES = ("SERVING", "NOT_SERVING", "DEGRADED", "UNKNOWN")
POLICIES = ("latest", "queue")


@dataclass
class ServerOptions:
    """Where to listen and the server's limits (precedents in docs/protocol.md, "Limits")."""

    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    token: str | None = None             # shared secret checked in HELLO (constant-time)
    allow_remote: bool = False           # binding anything but loopback needs this *and* a token
    max_connections: int = 256           # nginx's worker_connections default is 512; we serve far fewer
    handshake_timeout_s: float = 5.0     # gRPC-Go's ConnectionTimeout is 120 s; a local client needs < 1 ms
    idle_timeout_s: float = 60.0         # no bytes for this long: GOAWAY UNAVAILABLE (clients ping every 15 s)
    max_queue: int = 1024                # largest "queue" policy length a subscriber may ask for
    max_queue_bytes: int = 16 * 1024 * 1024   # and its byte cap (NATS: 64 MiB pending per slow consumer)
    write_buffer_cap: int = 256 * 1024   # a socket with more unsent bytes is treated as out of credit
    limits: Limits = SERVER_LIMITS
    name: str = f"facemocap {__version__}"
    event_loop: str = "auto"             # "auto" = uvloop when installed, else asyncio (facemocap/eventloop.py)

    def validate(self) -> None:
        if not _is_loopback(self.host):
            if not self.allow_remote:
                raise ValueError(f"refusing to bind {self.host!r}: only loopback unless allow_remote=True "
                                 "(--allow-remote) and a token are given")
            if not self.token:
                raise ValueError(f"binding {self.host!r} needs a token (clients must present it)")
        if not 0 <= int(self.port) <= 65535:
            raise ValueError(f"port {self.port} out of range")


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _clock() -> dict[str, int]:
    """One instant on both server clocks: maps frame timestamps (monotonic) to wall time."""
    return {"monotonic_ns": time.monotonic_ns(), "wall_ns": time.time_ns()}


# ---- subscriptions --------------------------------------------------------------------------------

class _Subscription:
    def __init__(self, conn: "_ServerConnection", stream_id: int, policy: str, credits: int,
                 fields: frozenset[str] | None, max_rate: float | None, preview: bool, queue_size: int,
                 max_queue_bytes: int):
        self.conn, self.stream_id, self.policy = conn, stream_id, policy
        self.credits = credits
        self.key = (fields, preview)                 # frames with the same key share one encoding
        self.interval_ns = int(1e9 / max_rate) if max_rate else 0
        self.next_due_ns = 0
        self.preview = preview
        self.queue_size, self.max_queue_bytes = queue_size, max_queue_bytes
        self.slot: bytes | None = None               # "latest": the newest frame not yet sent
        self.queue: deque[bytes] = deque()           # "queue": frames not yet sent
        self.queue_bytes = 0
        self.sent = self.dropped = self.skipped = 0
        self.open = True

    def rate_allows(self, t_ns: int) -> bool:
        if not self.interval_ns:
            return True
        if t_ns < self.next_due_ns:
            return False
        # Keep to a grid of max_rate (jitter below one interval does not lower the rate); after a
        # longer gap start a new grid, so a pause never banks a burst.
        late = t_ns - self.next_due_ns
        self.next_due_ns = (self.next_due_ns if late < self.interval_ns else t_ns) + self.interval_ns
        return True

    def offer(self, payload: bytes) -> None:
        if self.policy == "latest":
            if self.slot is not None:
                self.dropped += 1        # superseded before the subscriber had credit for it
            self.slot = payload
            self.flush()
        else:
            self.queue.append(payload)
            self.queue_bytes += len(payload)
            self.flush()
            if len(self.queue) > self.queue_size or self.queue_bytes > self.max_queue_bytes:
                self.conn.end_stream(self.stream_id, StatusCode.RESOURCE_EXHAUSTED,
                                     f"queue of {self.queue_size} frames overflowed: subscriber too slow")

    def flush(self) -> None:
        """Send what is waiting, oldest first, as far as credit and the socket allow."""
        while self.open and self.credits > 0 and self.conn.writable:
            if self.queue:
                payload = self.queue.popleft()
                self.queue_bytes -= len(payload)
            elif self.slot is not None:
                payload, self.slot = self.slot, None
            else:
                return
            try:
                data = self.conn.proto.send_data_raw(self.stream_id, payload)
            except ProtocolUsageError as e:      # larger than this client accepts
                self.conn.end_stream(self.stream_id, StatusCode.RESOURCE_EXHAUSTED, str(e))
                return
            self.credits -= 1
            self.sent += 1
            self.conn.write(data)

    def stats(self) -> dict[str, Any]:
        return {"peer": self.conn.peer, "stream": self.stream_id, "policy": self.policy, "sent": self.sent,
                "dropped": self.dropped, "skipped": self.skipped, "queued": len(self.queue),
                "credits": self.credits, "preview": self.preview, "buffered_bytes": self.conn.buffered_bytes(),
                "fields": None if self.key[0] is None else sorted(self.key[0])}


# ---- one connection -------------------------------------------------------------------------------

class _ServerConnection(asyncio.Protocol):
    def __init__(self, server: "FrameServer"):
        self.server = server
        self.proto = Connection(SERVER, server.options.limits)
        self.transport: asyncio.Transport | None = None
        self.peer = "?"
        self.writable = True
        self.closing = False
        self.last_rx = time.monotonic()
        self.tasks: dict[int, asyncio.Task] = {}
        self.subs: dict[int, _Subscription] = {}
        self.watches: set[int] = set()
        self._handshake_timer: asyncio.TimerHandle | None = None

    # asyncio.Protocol
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]
        sock = transport.get_extra_info("socket")
        if sock is not None:
            try:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)   # see protocol-lessons (Nagle)
            except OSError:
                pass
        peer = transport.get_extra_info("peername")
        self.peer = f"{peer[0]}:{peer[1]}" if isinstance(peer, tuple) else str(peer)
        self.transport.set_write_buffer_limits(high=self.server.options.write_buffer_cap)
        srv = self.server
        if len(srv._conns) >= srv.options.max_connections:
            self.fail(StatusCode.RESOURCE_EXHAUSTED, f"server has {srv.options.max_connections} connections")
            return
        srv._conns.add(self)
        srv._connections_total += 1
        self._handshake_timer = srv._loop.call_later(srv.options.handshake_timeout_s, self._handshake_expired)

    def connection_lost(self, exc: Exception | None) -> None:
        self.closing = True
        if self._handshake_timer:
            self._handshake_timer.cancel()
        for task in self.tasks.values():
            task.cancel()
        for sub in list(self.subs.values()):
            self.server._remove_sub(sub)
        self.subs.clear()
        self.server._watches.discard(self)
        self.server._conns.discard(self)

    def pause_writing(self) -> None:
        self.writable = False

    def resume_writing(self) -> None:
        self.writable = True
        for sub in list(self.subs.values()):
            sub.flush()

    def data_received(self, data: bytes) -> None:
        t_rx = time.monotonic_ns()
        self.last_rx = time.monotonic()
        self.proto.receive_data(data)
        self._process(t_rx)

    def eof_received(self) -> bool | None:
        self.proto.receive_data(b"")
        self._process(time.monotonic_ns())
        return None

    def buffered_bytes(self) -> int:
        """Bytes written but not yet taken by the kernel (bounded by write_buffer_cap + one frame)."""
        return self.transport.get_write_buffer_size() if self.transport is not None else 0

    # output
    def write(self, data: bytes) -> None:
        if not self.closing and self.transport is not None:
            self.transport.write(data)

    def end_stream(self, sid: int, code: int, message: str = "", details: Any = None) -> None:
        """END a stream if it is still open here (a client CANCEL may have closed it already)."""
        sub = self.subs.pop(sid, None)
        if sub is not None:
            self.server._remove_sub(sub)
        self.watches.discard(sid)
        if sid in self.proto.open_streams:
            self.write(self.proto.send_end(sid, code, message, details))

    def fail(self, code: int, message: str) -> None:
        """GOAWAY with a status, then close (the transport flushes what is buffered first)."""
        if self.closing or self.transport is None:
            return
        if code != StatusCode.UNAVAILABLE:
            self.server._protocol_errors += 1
            log.info("closing %s: %s %s", self.peer, StatusCode(code).name, message)
        for sid in list(self.proto.open_streams):
            self.end_stream(sid, StatusCode.UNAVAILABLE if code == StatusCode.UNAVAILABLE else StatusCode.ABORTED,
                            message)
        self.write(self.proto.send_goaway(code, message))
        self.closing = True
        self.transport.close()

    # input
    def _handshake_expired(self) -> None:
        if not self.proto.handshake_done:
            self.fail(StatusCode.DEADLINE_EXCEEDED,
                      f"no handshake within {self.server.options.handshake_timeout_s:g} s")

    def _process(self, t_rx: int) -> None:
        while not self.closing:
            ev = self.proto.next_event()
            if ev is NEED_DATA or ev is CLOSED:
                return
            if isinstance(ev, Credit):          # the most frequent event: first
                sub = self.subs.get(ev.stream_id)
                if sub is not None:
                    sub.credits = min(sub.credits + ev.n, self.proto.limits.max_credit)
                    sub.flush()
            elif isinstance(ev, Request):
                self.server._on_request(self, ev)
            elif isinstance(ev, Hello):
                self._on_hello(ev)
            elif isinstance(ev, Cancel):
                self._on_cancel(ev.stream_id)
            elif isinstance(ev, Ping):
                self.write(self.proto.send_pong(ev, t_rx, time.monotonic_ns()))
            elif isinstance(ev, StreamError):
                self.write(self.proto.send_end(ev.stream_id, ev.code, ev.message))
            elif isinstance(ev, Violation):
                self.fail(ev.code, ev.message)
            elif isinstance(ev, (GoAway, ConnectionClosed)):
                self.closing = True
                if self.transport is not None:
                    self.transport.close()
            elif isinstance(ev, Pong):
                pass   # the server does not ping in version 1; an unsolicited PONG is harmless

    def _on_hello(self, ev: Hello) -> None:
        if self._handshake_timer:
            self._handshake_timer.cancel()
        version = choose_version(ev.versions)
        if version is None:
            self.fail(StatusCode.FAILED_PRECONDITION,
                      f"no common protocol version: client offers {ev.versions}, server speaks [{PROTOCOL_VERSION}]")
        elif not check_token(self.server.options.token, ev.token):
            self.fail(StatusCode.UNAUTHENTICATED, "missing or wrong token")
        else:
            self.write(self.proto.send_welcome(self.server.options.name, _clock(), version))

    def _on_cancel(self, sid: int) -> None:
        task = self.tasks.pop(sid, None)
        if task is not None:
            task.cancel()
        sub = self.subs.pop(sid, None)
        if sub is not None:
            self.server._remove_sub(sub)
        self.watches.discard(sid)


# ---- the server -----------------------------------------------------------------------------------

class FrameServer:
    """Accepts connections, answers methods and fans published frames out. See the module docstring."""

    def __init__(self, options: ServerOptions | None = None, codec: FrameCodec | None = None,
                 methods: dict[str, Callable[[dict], Any]] | None = None,
                 schemas: dict[str, dict] | None = None):
        self.options = options or ServerOptions()
        self.options.validate()
        self.codec = codec or FrameCodec([], [])
        self.methods = dict(methods or {})
        self.schemas = dict(schemas or {})
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._server: asyncio.AbstractServer | None = None
        self._conns: set[_ServerConnection] = set()
        self._subs: list[_Subscription] = []
        self._watches: set[_ServerConnection] = set()
        self._health = ("UNKNOWN", "no status set yet")
        self._pending: deque[Frame] = deque()
        self._pending_max = 120                   # 2 s at 60 fps: more means the loop is stalled
        self._lock = threading.Lock()
        self._wake_scheduled = False
        self._published = self._overruns = self._overruns_seen = self._encode_errors = 0
        self._protocol_errors = self._connections_total = 0
        self._preview_subs = 0
        # Recent per-frame timings (µs) for stats(): publish() → fan-out start, and the fan-out itself.
        self._handoff_us: deque[float] = deque(maxlen=1024)
        self._fanout_us: deque[float] = deque(maxlen=1024)
        self._janitor: asyncio.Task | None = None
        self.port: int = 0

    # -- lifecycle (any thread) --
    def start(self) -> "FrameServer":
        ready = threading.Event()
        failure: list[BaseException] = []
        loop = new_event_loop(self.options.event_loop)    # here: a bad choice raises to the caller

        def run() -> None:
            self._loop = loop
            try:
                self._server = loop.run_until_complete(loop.create_server(
                    # reuse_address: asyncio's default (on for POSIX; on Windows SO_REUSEADDR would let others steal the port)
                    lambda: _ServerConnection(self), self.options.host, self.options.port,
                    backlog=self.options.max_connections))
                self.port = self._server.sockets[0].getsockname()[1]
                self._janitor = loop.create_task(self._sweep_idle())
            except BaseException as e:  # bind failure: reported to start()'s caller
                failure.append(e)
                ready.set()
                loop.close()
                return
            ready.set()
            try:
                loop.run_forever()
            finally:
                loop.run_until_complete(loop.shutdown_asyncgens())
                loop.close()

        self._thread = threading.Thread(target=run, name="facemocap-transport", daemon=True)
        self._thread.start()
        ready.wait()
        if failure:
            raise OSError(f"cannot listen on {self.options.host}:{self.options.port}: {failure[0]}") from failure[0]
        log.info("listening on %s:%d", self.options.host, self.port)
        return self

    def close(self, timeout: float = 5.0) -> None:
        """END UNAVAILABLE on every open stream, GOAWAY UNAVAILABLE to every client, then close."""
        loop = self._loop
        if loop is None or loop.is_closed() or not loop.is_running():
            return
        try:
            asyncio.run_coroutine_threadsafe(self._shutdown(), loop).result(timeout)
        except Exception as e:  # a stuck loop must not hang the daemon's exit
            log.warning("transport shutdown: %s", e)
        loop.call_soon_threadsafe(loop.stop)
        if self._thread is not None:
            self._thread.join(timeout)

    def __enter__(self) -> "FrameServer":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.close()

    async def _shutdown(self) -> None:
        if self._janitor:
            self._janitor.cancel()
        if self._server:
            self._server.close()
        for conn in list(self._conns):
            conn.fail(StatusCode.UNAVAILABLE, "server shutting down")
        await asyncio.sleep(0)   # let transports flush their GOAWAYs
        for _ in range(50):      # transports close after their buffers drain
            if not self._conns:
                break
            await asyncio.sleep(0.01)

    async def _sweep_idle(self) -> None:
        idle = self.options.idle_timeout_s
        while True:
            await asyncio.sleep(min(1.0, idle / 4))
            now = time.monotonic()
            for conn in list(self._conns):
                if now - conn.last_rx > idle:
                    conn.fail(StatusCode.UNAVAILABLE, f"idle for more than {idle:g} s (send PING to stay connected)")

    # -- the daemon's side (any thread) --
    def publish(self, frame: Frame) -> None:
        """Hand a frame to the subscribers. Thread-safe and never blocks; the server owns ``frame`` after
        this call (it sets ``t_published_ns`` if it is 0)."""
        if frame.t_published_ns == 0:
            frame.t_published_ns = time.monotonic_ns()
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        with self._lock:
            if len(self._pending) >= self._pending_max:
                self._pending.popleft()
                self._overruns += 1
            self._pending.append(frame)
            if self._wake_scheduled:
                return
            self._wake_scheduled = True
        try:
            loop.call_soon_threadsafe(self._drain_published)
        except RuntimeError:   # loop closed meanwhile
            pass

    def set_health(self, status: str, reason: str = "") -> None:
        """SERVING | NOT_SERVING | DEGRADED | UNKNOWN, with a human-readable reason. Thread-safe."""
        if status not in HEALTH_STATES:
            raise ValueError(f"health must be one of {HEALTH_STATES}, got {status!r}")
        changed = self._health != (status, reason)
        self._health = (status, reason)
        if changed and self._loop is not None and not self._loop.is_closed():
            try:
                self._loop.call_soon_threadsafe(self._notify_health)
            except RuntimeError:
                pass

    @property
    def health(self) -> tuple[str, str]:
        return self._health

    @property
    def wants_preview(self) -> bool:
        """True while at least one subscriber asked for preview JPEGs (encode them only then)."""
        return self._preview_subs > 0

    def stats(self) -> dict[str, Any]:
        """Transport counters (also under "transport" in ``info``). Safe from any thread."""
        subs = list(self._subs)
        return {"event_loop": loop_name(self._loop) if self._loop is not None else None,
                "connections": len(self._conns), "connections_total": self._connections_total,
                "published": self._published, "publish_overruns": self._overruns,
                "encode_errors": self._encode_errors, "protocol_errors": self._protocol_errors,
                "handoff_us": _percentiles(self._handoff_us), "fanout_us": _percentiles(self._fanout_us),
                "subscriptions": [s.stats() for s in subs]}

    # -- loop thread --
    def _drain_published(self) -> None:
        with self._lock:
            frames = list(self._pending)
            self._pending.clear()
            self._wake_scheduled = False
            overruns = self._overruns
        if overruns != self._overruns_seen:
            self._overruns_seen = overruns
            for sub in [s for s in self._subs if s.policy == "queue"]:
                sub.conn.end_stream(sub.stream_id, StatusCode.DATA_LOSS, "server fell behind; frames were lost")
        for frame in frames:
            self._fanout(frame)

    def _fanout(self, frame: Frame) -> None:
        self._published += 1
        if not self._subs:
            return
        t0 = time.monotonic_ns()
        self._handoff_us.append((t0 - frame.t_published_ns) / 1e3)
        self._send_to_subscribers(frame)
        self._fanout_us.append((time.monotonic_ns() - t0) / 1e3)

    def _send_to_subscribers(self, frame: Frame) -> None:
        try:
            wire = self.codec.to_wire(frame)
        except (ValueError, TypeError) as e:
            self._encode_errors += 1
            if self._encode_errors == 1 or self._encode_errors % 1000 == 0:
                log.error("cannot encode frame %s (%d so far): %s", frame.frame_id, self._encode_errors, e)
            return
        encoded: dict[Any, bytes] = {}
        t = frame.t_published_ns
        for sub in list(self._subs):
            if not sub.open:
                continue
            if not sub.rate_allows(t):
                sub.skipped += 1
                continue
            payload = encoded.get(sub.key)
            if payload is None:
                payload = encoded[sub.key] = _encode_selection(wire, *sub.key)
            sub.offer(payload)

    def _remove_sub(self, sub: _Subscription) -> None:
        if sub.open:
            sub.open = False
            if sub.preview:
                self._preview_subs -= 1
            try:
                self._subs.remove(sub)
            except ValueError:
                pass

    def _notify_health(self) -> None:
        msg = self._health_message()
        for conn in list(self._watches):
            for sid in list(conn.watches):
                if sid in conn.proto.open_streams:
                    conn.write(conn.proto.send_data(sid, msg))

    def _health_message(self) -> dict[str, str]:
        return {"status": self._health[0], "reason": self._health[1]}

    # -- methods --
    def _on_request(self, conn: _ServerConnection, req: Request) -> None:
        sid, method = req.stream_id, req.method
        try:
            if method == "frames.subscribe":
                self._subscribe(conn, sid, req.params)
                return
            if method == "health.watch":
                conn.watches.add(sid)
                self._watches.add(conn)
                conn.write(conn.proto.send_data(sid, self._health_message()))
                return
            if method == "describe":
                self._reply(conn, sid, self._describe())
                return
            if method == "health.check":
                self._reply(conn, sid, self._health_message())
                return
            if method != "info" and method not in self.methods:
                raise RpcError(StatusCode.UNIMPLEMENTED, f"unknown method {method!r} (see describe)")
        except RpcError as e:
            conn.end_stream(sid, e.code, e.message, e.details)
            return
        conn.tasks[sid] = self._loop.create_task(self._run_unary(conn, req))

    def _reply(self, conn: _ServerConnection, sid: int, result: Any) -> None:
        try:
            data = conn.proto.send_data(sid, result)
        except (TypeError, ValueError, OverflowError) as e:
            conn.end_stream(sid, StatusCode.INTERNAL, f"result is not msgpack-serialisable: {e}")
            return
        except ProtocolUsageError as e:
            conn.end_stream(sid, StatusCode.RESOURCE_EXHAUSTED, str(e))
            return
        conn.write(data + conn.proto.send_end(sid, StatusCode.OK))

    async def _run_unary(self, conn: _ServerConnection, req: Request) -> None:
        sid = req.stream_id
        timeout = None if req.timeout_ms is None else req.timeout_ms / 1000
        try:
            if req.method == "info":
                call = self._info(req.params)
            else:
                call = self._loop.run_in_executor(None, self.methods[req.method], req.params)
            result = await asyncio.wait_for(call, timeout)
        except asyncio.CancelledError:
            return                                   # client cancelled: it expects nothing more
        except (asyncio.TimeoutError, TimeoutError):
            conn.end_stream(sid, StatusCode.DEADLINE_EXCEEDED, f"{req.method} took longer than {req.timeout_ms} ms")
        except RpcError as e:
            conn.end_stream(sid, e.code, e.message, e.details)
        except Exception as e:   # a bug in a handler: the client gets a status, the server keeps going
            log.exception("method %s failed", req.method)
            conn.end_stream(sid, StatusCode.UNKNOWN, f"{type(e).__name__}: {e}")
        else:
            if sid in conn.proto.open_streams:
                self._reply(conn, sid, result)
        finally:
            conn.tasks.pop(sid, None)

    async def _info(self, params: dict) -> dict[str, Any]:
        info: dict[str, Any] = {}
        if "info" in self.methods:
            got = await self._loop.run_in_executor(None, self.methods["info"], params)
            if isinstance(got, dict):
                info.update(got)
            else:
                info["daemon"] = got
        info["transport"] = self.stats()
        info.setdefault("server", self.options.name)
        info.setdefault("protocol", PROTOCOL_VERSION)
        info.setdefault("health", self._health_message())
        return info

    def _subscribe(self, conn: _ServerConnection, sid: int, p: dict) -> None:
        policy = p.get("policy", "latest")
        if policy not in POLICIES:
            raise RpcError(StatusCode.INVALID_ARGUMENT, f"policy must be one of {POLICIES}")
        credits = p.get("credits", 1)
        if not _is_int(credits) or credits < 0:
            raise RpcError(StatusCode.INVALID_ARGUMENT, "credits must be a non-negative integer")
        fields = p.get("fields")
        if fields is not None:
            if not isinstance(fields, list) or not all(isinstance(f, str) for f in fields):
                raise RpcError(StatusCode.INVALID_ARGUMENT, "fields must be a list of names")
            unknown = sorted(set(fields) - set(SELECTABLE_FIELDS))
            if unknown:
                raise RpcError(StatusCode.INVALID_ARGUMENT,
                               f"unknown fields {unknown}; selectable: {sorted(SELECTABLE_FIELDS)}")
            fields = frozenset(fields)
        max_rate = p.get("max_rate")
        if max_rate is not None and (not isinstance(max_rate, (int, float)) or isinstance(max_rate, bool)
                                     or not math.isfinite(max_rate) or max_rate <= 0):
            raise RpcError(StatusCode.INVALID_ARGUMENT, "max_rate must be a positive number (frames per second)")
        preview = p.get("preview", False)
        if not isinstance(preview, bool):
            raise RpcError(StatusCode.INVALID_ARGUMENT, "preview must be true or false")
        queue_size = p.get("queue_size", 256)
        if not _is_int(queue_size) or not 1 <= queue_size <= self.options.max_queue:
            raise RpcError(StatusCode.INVALID_ARGUMENT, f"queue_size must be 1..{self.options.max_queue}")
        sub = _Subscription(conn, sid, policy, min(credits, conn.proto.limits.max_credit), fields, max_rate,
                            preview, queue_size, self.options.max_queue_bytes)
        conn.subs[sid] = sub
        self._subs.append(sub)
        if preview:
            self._preview_subs += 1

    def _describe(self) -> dict[str, Any]:
        methods = {
            "describe": {"kind": "unary", "doc": "This document: methods, frame schema, names, clock anchor."},
            "info": {"kind": "unary", "doc": "Daemon information merged with transport statistics."},
            "health.check": {"kind": "unary", "result": {"status": HEALTH_STATES, "reason": "str"},
                             "doc": "Current health."},
            "health.watch": {"kind": "server_stream", "result": {"status": HEALTH_STATES, "reason": "str"},
                             "doc": "Current health, then every change."},
            "frames.subscribe": {
                "kind": "server_stream", "result": "frame",
                "params": {"policy": {"enum": list(POLICIES), "default": "latest"},
                           "credits": {"type": "int", "default": 1},
                           "fields": {"type": "list[str] | null", "enum": sorted(SELECTABLE_FIELDS)},
                           "max_rate": {"type": "float | null", "unit": "frames per second"},
                           "preview": {"type": "bool", "default": False},
                           "queue_size": {"type": "int", "default": 256, "max": self.options.max_queue}},
                "doc": "Frames as they are published; send CREDIT to receive more."},
        }
        for name, fn in self.methods.items():
            entry = {"kind": "unary", "doc": (fn.__doc__ or "").strip().split("\n")[0]}
            entry.update(self.schemas.get(name, {}))
            methods[name] = entry if name != "info" else {**methods["info"], **entry, "kind": "unary"}
        return {
            "protocol": PROTOCOL_VERSION, "server": self.options.name, "clock": _clock(),
            "methods": methods,
            "frame": {"schema": SCHEMA_VERSION, "fields": list(FIELD_NAMES), "selectable": sorted(SELECTABLE_FIELDS),
                      "landmarks": {"count": N_LANDMARKS, "dtype": "<f4", "shape": [N_LANDMARKS, 2],
                                    "order": "ibug68", "units": "image pixels"},
                      "pose": list(POSE_NAMES),
                      "feature_names": list(self.codec.feature_names),
                      "stage_names": list(self.codec.stage_names)},
            "limits": {**self.options.limits.to_wire(), "max_connections": self.options.max_connections,
                       "handshake_timeout_s": self.options.handshake_timeout_s,
                       "idle_timeout_s": self.options.idle_timeout_s, "max_queue": self.options.max_queue},
            "health": self._health_message(),
        }


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _percentiles(values: deque[float]) -> dict[str, float] | None:
    v = sorted(list(values))
    if not v:
        return None
    return {"p50": round(v[len(v) // 2], 1), "p99": round(v[min(len(v) - 1, int(len(v) * 0.99))], 1),
            "max": round(v[-1], 1), "n": len(v)}


def _encode_selection(wire: list[Any], fields: frozenset[str] | None, preview: bool) -> bytes:
    if fields is not None or not preview:
        wire = list(wire)
        if fields is not None:
            for name, pos in SELECTABLE_FIELDS.items():
                if name not in fields:
                    wire[pos] = None
        if not preview:
            wire[F_PREVIEW] = None
    return pack_wire(wire)


# ---- a test pattern (NOT face tracking) ------------------------------------------------------------

DUMMY_FEATURES = ["jawOpen", "eyeBlinkLeft", "eyeBlinkRight"]
DUMMY_STAGES = ["dummy"]


def dummy_frame(frame_id: int, t_capture_ns: int | None = None) -> Frame:
    """A moving test pattern for transport tests and demos: 68 points on a circle, a slowly turning
    'pose'. It says nothing about any face; use the capture daemon for that."""
    phase = frame_id / 60.0
    angles = np.linspace(0, 2 * np.pi, N_LANDMARKS, endpoint=False) + phase
    pts = np.stack([320 + 100 * np.cos(angles), 240 + 100 * np.sin(angles)], axis=1).astype(np.float32)
    yaw = 20.0 * math.sin(phase)
    half = math.radians(yaw) / 2
    return Frame(frame_id=frame_id, t_capture_ns=t_capture_ns or time.monotonic_ns(), t_processed_ns=0,
                 face=True, image_size=(640, 480), box=(220.0, 140.0, 420.0, 340.0), face_confidence=1.0,
                 landmarks=pts, confidence=np.ones(N_LANDMARKS, np.float32),
                 pose=Pose(np.array([0.0, math.radians(yaw), 0.0]), (math.cos(half), 0.0, math.sin(half), 0.0),
                           (yaw, 0.0, 0.0), np.array([0.0, 0.0, 600.0]), 0.0),
                 features={"jawOpen": 0.5 + 0.5 * math.sin(phase * 3), "eyeBlinkLeft": 0.0, "eyeBlinkRight": 0.0},
                 timings_ms={"dummy": 0.0})


class DummyPublisher:
    """Publishes ``dummy_frame``s at ``fps`` from a thread (a stand-in capture loop for tests/demos)."""

    def __init__(self, server: FrameServer, fps: float = 60.0):
        self.server, self.fps = server, fps
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="dummy-publisher", daemon=True)
        self.published = 0

    def _run(self) -> None:
        period = 1.0 / self.fps
        next_t = time.monotonic()
        while not self._stop.is_set():
            self.server.publish(dummy_frame(self.published))
            self.published += 1
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.monotonic()

    def __enter__(self) -> "DummyPublisher":
        self._thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._stop.set()
        self._thread.join(2.0)
