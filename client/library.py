"""The Python client library: blocking ``Client`` and asyncio ``AsyncClient`` (docs/protocol.md).

    with Client(port=DEFAULT_PORT) as c:
        print(c.info()["transport"]["connections"])
        c.call("params.set", {"smoothing": 0.5}, timeout=2.0)
        for frame in c.subscribe():              # typed Frame objects; numpy landmarks
            print(frame.frame_id, frame.pose)

Both share ``_Core``, which turns protocol events into per-call state without doing any IO; the two
classes only move bytes. Under the default "latest" policy ``subscribe`` grants the server a small
credit window, drains whatever has arrived and yields only the newest frame, so a slow consumer sees
fresh frames, never a backlog (``Subscription.dropped`` counts what it skipped). Every failure is an
``RpcError`` with a gRPC status code: UNAVAILABLE when the daemon cannot be reached or went away.
"""

from __future__ import annotations

import asyncio
import ipaddress
import random
import select
import socket
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, AsyncIterator, Callable, Iterator

from facemocap import __version__
from facemocap.protocol import DEFAULT_PORT
from facemocap.protocol.connection import (
    CLIENT, CLOSED, NEED_DATA, Connection, ConnectionClosed, Data, End, GoAway, Ping, Pong,
    ProtocolUsageError, Violation, Welcome)
from facemocap.protocol.frame import Frame, FrameCodec
from facemocap.protocol.status import RETRYABLE, RpcError, StatusCode

__all__ = ["Client", "AsyncClient", "Listener", "RpcError", "StatusCode", "Subscription"]

KEEPALIVE_S = 15.0        # ping interval; the server's idle timeout is 60 s
PING_TIMEOUT_S = 20.0     # gRPC's keepalive timeout: no PONG for this long means the peer is gone
DEFAULT_WINDOW = 8        # credit window; granted back in halves (one CREDIT per 4 frames)


class _Call:
    """Client-side state of one stream."""

    def __init__(self, stream_id: int, method: str):
        self.stream_id = stream_id
        self.method = method
        self.items: deque[Any] = deque()
        self.t_last_rx = 0
        self.error: RpcError | None = None      # set with the END (or the connection's failure)
        self.done = False
        self.waiter: asyncio.Future | None = None   # AsyncClient: set while a task waits for news
        self.listener: Listener | None = None       # AsyncClient.listen: called back instead of woken


@dataclass
class Subscription:
    """Counters of one ``subscribe`` iterator (``Client.subscribe(...).stats``)."""

    received: int = 0     # frames that arrived
    yielded: int = 0      # frames handed to the caller
    dropped: int = 0      # arrived but superseded by a newer one before the caller asked (latest policy)
    reconnects: int = 0


class _Core:
    """All client logic that is not IO: handshake, calls, pings, failures."""

    def __init__(self, token: str | None, name: str):
        self.proto = Connection(CLIENT)
        self.token, self.name = token, name
        self.calls: dict[int, _Call] = {}
        self.welcome: Welcome | None = None
        self.failure: RpcError | None = None
        self.rtt_ns: int | None = None
        self.clock_offset_ns = 0
        # Over loopback both ends read the same monotonic clock: the offset is exactly 0, and an
        # estimate from pings would only add up to RTT/2 of noise (negative latencies under load).
        self.same_host = False
        self.last_rtt_ns: int | None = None
        self._pings: dict[int, int] = {}

    def hello(self) -> bytes:
        return self.proto.send_hello(self.token, self.name)

    def feed(self, data: bytes, t_rx: int) -> tuple[bytes, set[_Call]]:
        """Bytes from the socket → (bytes to send back, calls that changed)."""
        self.proto.receive_data(data)
        out: list[bytes] = []
        touched: set[_Call] = set()
        while True:
            ev = self.proto.next_event()
            if ev is NEED_DATA or ev is CLOSED:
                break
            if isinstance(ev, Data):
                call = self.calls.get(ev.stream_id)
                if call is not None:
                    call.items.append(ev.message)
                    call.t_last_rx = t_rx
                    touched.add(call)
                if data and not self.proto.buffered:    # the usual end of a read: skip the empty parse
                    break
            elif isinstance(ev, End):
                call = self.calls.pop(ev.stream_id, None)
                if call is not None:
                    call.done = True
                    if ev.code != StatusCode.OK:
                        call.error = RpcError(ev.code, ev.message, ev.details)
                    touched.add(call)
            elif isinstance(ev, Welcome):
                self.welcome = ev
            elif isinstance(ev, Ping):
                out.append(self.proto.send_pong(ev, t_rx, time.monotonic_ns()))
            elif isinstance(ev, Pong):
                t1 = self._pings.pop(ev.ping_id, None)
                if t1 is not None:
                    rtt = ev.rtt_ns(t_rx)
                    if not self.same_host and (self.rtt_ns is None or rtt <= self.rtt_ns):   # the fastest round trip is the best clock sample
                        self.clock_offset_ns = ev.offset_ns(t_rx)
                    self.rtt_ns = rtt if self.rtt_ns is None else min(rtt, self.rtt_ns)
                    self.last_rtt_ns = rtt
            elif isinstance(ev, GoAway):
                touched |= self.fail(RpcError(ev.code or StatusCode.UNAVAILABLE, ev.message or "server closed"))
            elif isinstance(ev, Violation):
                out.append(self.proto.send_goaway(ev.code, ev.message))
                touched |= self.fail(RpcError(ev.code, f"protocol violation by the server: {ev.message}"))
            elif isinstance(ev, ConnectionClosed):
                touched |= self.fail(RpcError(StatusCode.UNAVAILABLE, "server closed the connection"))
        return b"".join(out), touched

    def fail(self, err: RpcError) -> set[_Call]:
        """The connection is over: every open call ends with ``err``."""
        if self.failure is None:
            self.failure = err
        touched = set(self.calls.values())
        for call in touched:
            call.done = True
            call.error = call.error or err
        self.calls.clear()
        return touched

    def start(self, method: str, params: dict | None, timeout: float | None) -> tuple[_Call, bytes]:
        if self.failure is not None:
            raise self.failure
        try:
            sid, data = self.proto.send_request(method, params or {},
                                                None if timeout is None else max(0, int(timeout * 1000)))
        except ProtocolUsageError as e:
            raise RpcError(StatusCode.UNAVAILABLE, str(e)) from None
        if method == "frames.subscribe":   # its DATA stays bytes: the frame codec decodes it in one typed pass
            self.proto.raw_streams.add(sid)
        call = _Call(sid, method)
        self.calls[sid] = call
        return call, data

    def cancel(self, call: _Call) -> bytes:
        if call.done or self.failure is not None:
            return b""
        call.done = True
        self.calls.pop(call.stream_id, None)
        return self.proto.send_cancel(call.stream_id)

    def ping(self) -> bytes:
        t = time.monotonic_ns()
        pid, data = self.proto.send_ping(t)
        self._pings[pid] = t
        return data

    def ping_overdue(self, now_ns: int) -> bool:
        return any(now_ns - t > PING_TIMEOUT_S * 1e9 for t in self._pings.values())


def _result(call: _Call) -> Any:
    if call.error is not None:
        raise call.error
    return call.items[0] if call.items else None


class _Flow:
    """The client's half of credit flow control for one subscription (shared by both clients)."""

    def __init__(self, policy: str, window: int, sub: Subscription):
        self.latest = policy == "latest"
        self.batch = max(1, window // 2)      # grant in batches: half the CREDIT frames, same freshness
        self.sub = sub
        self.owed = 0

    def next_frame(self, codec: FrameCodec, call: _Call) -> tuple[Frame, int]:
        """The frame to hand out now, decoded (one typed pass over the raw DATA payload), and the
        credit to send back (0 while a batch is still filling, or once the stream has ended).
        Under "latest" the newest frame that has arrived (older ones are dropped), else the oldest."""
        sub = self.sub
        if self.latest:
            n = len(call.items)
            payload = call.items[-1]
            call.items.clear()
            sub.dropped += n - 1
        else:
            n = 1
            payload = call.items.popleft()
        sub.received += n
        sub.yielded += 1
        try:
            frame = codec.decode(payload)
        except ValueError as e:
            raise RpcError(StatusCode.DATA_LOSS, f"malformed frame from the server: {e}") from None
        frame.t_received_ns = time.monotonic_ns()   # before the credit: the frame's latency excludes it
        self.owed += n
        if self.owed < self.batch or call.done:
            return frame, 0
        grant, self.owed = self.owed, 0
        return frame, grant


def _subscribe_params(policy: str, fields: list[str] | None, max_rate: float | None, preview: bool,
                      window: int, queue_size: int | None) -> dict[str, Any]:
    if policy not in ("latest", "queue"):
        raise ValueError("policy must be 'latest' or 'queue'")
    p: dict[str, Any] = {"policy": policy, "credits": window, "preview": bool(preview)}
    if fields is not None:
        p["fields"] = list(fields)
    if max_rate is not None:
        p["max_rate"] = float(max_rate)
    if queue_size is not None:
        p["queue_size"] = int(queue_size)
    return p


def _is_loopback(address: str) -> bool:
    try:
        return ipaddress.ip_address(address.split("%")[0]).is_loopback
    except ValueError:
        return False


def _backoff(attempt: int) -> float:
    """Jittered exponential backoff, 0.1 s doubling to 5 s. gRPC's connection backoff has the same
    shape (±20 % jitter) starting at 1 s up to 120 s; a local daemon restarts in seconds, so we start
    and cap lower."""
    return min(5.0, 0.1 * 2 ** attempt) * random.uniform(0.8, 1.2)


class _ConnectionFacts:
    """What both clients report from their connection's core (``self._core``)."""

    _core: "_Core | None"

    @property
    def rtt_ns(self) -> int | None:
        """Fastest ping round trip seen (without the server's turnaround)."""
        return self._core.rtt_ns if self._core else None

    @property
    def clock_offset_ns(self) -> int:
        """Server monotonic clock minus ours: 0 over loopback (one clock), else the NTP-style ping estimate."""
        return self._core.clock_offset_ns if self._core else 0

    @property
    def welcome(self) -> Welcome | None:
        return self._core.welcome if self._core else None


# ---- blocking client ------------------------------------------------------------------------------

class Client(_ConnectionFacts):
    """A blocking connection to a facemocap daemon. Not thread-safe: one thread per Client.

    Connects in the constructor (``RpcError(UNAVAILABLE)`` if the daemon is not there). With
    ``reconnect=True`` it instead retries with backoff until the daemon appears, and ``subscribe``
    resubscribes after a lost connection."""

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT, token: str | None = None,
                 timeout: float = 5.0, reconnect: bool = False, name: str = f"facemocap-python/{__version__}"):
        self.host, self.port, self.token, self.timeout, self.reconnect = host, port, token, timeout, reconnect
        self.name = name
        self._sock: socket.socket | None = None
        self._core: _Core | None = None
        self._codec: FrameCodec | None = None
        self._describe: dict | None = None
        self._last_ping = time.monotonic()
        self._connect_with_retry()

    # -- connection --
    def _connect(self) -> None:
        self.close()
        core = _Core(self.token, self.name)
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.timeout)
        except OSError as e:
            raise RpcError(StatusCode.UNAVAILABLE, f"cannot connect to {self.host}:{self.port}: {e}") from None
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        core.same_host = _is_loopback(sock.getpeername()[0])
        self._sock, self._core = sock, core
        self._send(core.hello() + core.ping())
        deadline = time.monotonic() + self.timeout
        while core.welcome is None and core.failure is None:
            if not self._pump(deadline):
                self.close()
                raise RpcError(StatusCode.DEADLINE_EXCEEDED, f"no handshake from {self.host}:{self.port}")
        if core.failure is not None:
            err = core.failure
            self.close()
            raise err
        self._last_ping = time.monotonic()

    def _connect_with_retry(self) -> None:
        attempt = 0
        while True:
            try:
                self._connect()
                return
            except RpcError as e:
                if not self.reconnect or e.code not in RETRYABLE:
                    raise
                time.sleep(_backoff(attempt))
                attempt += 1

    def close(self) -> None:
        if self._sock is not None:
            try:
                if self._core is not None and self._core.failure is None:
                    self._sock.sendall(self._core.proto.send_goaway(StatusCode.OK, "client closing"))
            except OSError:
                pass
            self._sock.close()
            self._sock = None

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        return self._sock is not None and self._core is not None and self._core.failure is None

    def ping(self, timeout: float | None = None) -> int:
        """Send one PING now and wait for its PONG; returns that round trip in ns."""
        core = self._require()
        pid = core.proto._next_ping_id
        self._send(core.ping())
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while pid in core._pings:
            if not self._pump(deadline):
                raise RpcError(StatusCode.DEADLINE_EXCEEDED, "no PONG")
            if core.failure is not None:
                raise core.failure
        return core.last_rtt_ns

    def _require(self) -> _Core:
        if self._core is None or self._sock is None:
            self._connect_with_retry()
        assert self._core is not None
        if self._core.failure is not None:
            raise self._core.failure
        return self._core

    def _send(self, data: bytes) -> None:
        if not data or self._sock is None:
            return
        try:
            self._sock.sendall(data)
        except OSError as e:
            self._lost(f"send failed: {e}")

    def _lost(self, why: str) -> None:
        if self._core is not None:
            self._core.fail(RpcError(StatusCode.UNAVAILABLE, f"connection to {self.host}:{self.port} lost: {why}"))
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def _pump(self, deadline: float | None, wait: bool = True) -> bool:
        """Read once (up to ``deadline``; not at all if ``wait`` is False and nothing is there) and
        dispatch. False when the deadline passed with nothing read."""
        core, sock = self._core, self._sock
        if core is None or sock is None or core.failure is not None:
            return True
        now = time.monotonic()
        if now - self._last_ping > KEEPALIVE_S:
            self._last_ping = now
            self._send(core.ping())
            if core.ping_overdue(time.monotonic_ns()):
                self._lost(f"no PONG within {PING_TIMEOUT_S:g} s")
                return True
        if not wait:
            wait_s = 0.0
        elif deadline is None:
            wait_s = KEEPALIVE_S
        else:
            wait_s = max(0.0, min(deadline - now, KEEPALIVE_S))
        try:
            ready, _, _ = select.select([sock], [], [], wait_s)
            if not ready:
                return deadline is None or time.monotonic() < deadline
            data = sock.recv(1 << 20)
        except OSError as e:
            self._lost(str(e))
            return True
        out, _ = core.feed(data, time.monotonic_ns())
        self._send(out)
        if not data:
            self._lost("closed by the server")
        return True

    # -- calls --
    def call(self, method: str, params: dict | None = None, timeout: float | None = None) -> Any:
        """A unary call; ``timeout`` (default: the client's) is also sent as the call's deadline."""
        timeout = self.timeout if timeout is None else timeout
        core = self._require()
        call, data = core.start(method, params, timeout)
        self._send(data)
        deadline = time.monotonic() + timeout
        while not call.done:
            if not self._pump(deadline):
                self._send(core.cancel(call))
                raise RpcError(StatusCode.DEADLINE_EXCEEDED, f"{method}: no answer within {timeout:g} s")
        return _result(call)

    def info(self) -> dict:
        return self.call("info")

    def describe(self) -> dict:
        self._describe = self.call("describe")
        return self._describe

    def health(self) -> dict:
        return self.call("health.check")

    @property
    def codec(self) -> FrameCodec:
        """Frame codec built from the server's feature and stage names (one ``describe``)."""
        if self._codec is None:
            d = self._describe or self.describe()
            self._codec = FrameCodec(d["frame"]["feature_names"], d["frame"]["stage_names"])
        return self._codec

    def watch_health(self) -> Iterator[dict]:
        """health.watch: the current status, then every change."""
        core = self._require()
        call, data = core.start("health.watch", {}, None)
        self._send(data)
        try:
            while True:
                while not call.items and not call.done:
                    self._pump(None)
                if call.items:
                    yield call.items.popleft()
                elif call.done:
                    if call.error is not None:
                        raise call.error
                    return
        finally:
            if self.connected:
                self._send(core.cancel(call))

    def subscribe(self, policy: str = "latest", fields: list[str] | None = None, max_rate: float | None = None,
                  preview: bool = False, window: int = DEFAULT_WINDOW, queue_size: int | None = None,
                  reconnect: bool | None = None, stats: Subscription | None = None) -> Iterator[Frame]:
        """Frames as typed ``Frame`` objects. "latest" (default): the newest frame each time you ask.
        "queue": every frame in order; the server ends the stream with RESOURCE_EXHAUSTED if you fall
        more than ``queue_size`` behind. ``reconnect`` (default: the client's) resubscribes after the
        connection is lost. Pass a ``Subscription`` as ``stats`` to read counters."""
        params = _subscribe_params(policy, fields, max_rate, preview, window, queue_size)
        reconnect = self.reconnect if reconnect is None else reconnect
        sub = stats if stats is not None else Subscription()
        attempt = 0
        while True:
            try:
                yield from self._subscription(params, policy, sub)
                return
            except RpcError as e:
                if not reconnect or e.code != StatusCode.UNAVAILABLE:
                    raise
            while True:   # reconnect with backoff
                time.sleep(_backoff(attempt))
                attempt += 1
                try:
                    self._connect()
                    self._codec = self._describe = None
                    sub.reconnects += 1
                    attempt = 0
                    break
                except RpcError as e:
                    if e.code not in RETRYABLE:
                        raise

    def _subscription(self, params: dict, policy: str, sub: Subscription) -> Iterator[Frame]:
        codec = self.codec
        core = self._require()
        call, data = core.start("frames.subscribe", params, None)
        flow = _Flow(policy, params["credits"], sub)
        self._send(data)
        try:
            while True:
                while not call.items and not call.done:
                    self._pump(None)
                if policy == "latest":
                    # Drain what has arrived, to yield the newest (not once the connection failed:
                    # its socket stays readable at EOF but nothing more will be read from it).
                    while call.items and core.failure is None and self._readable():
                        self._pump(None, wait=False)
                if call.items:
                    frame, grant = flow.next_frame(codec, call)
                    if grant:
                        self._send(core.proto.send_credit(call.stream_id, grant))
                    yield frame
                elif call.done:
                    if call.error is not None:
                        raise call.error
                    return
        finally:
            if self.connected and not call.done:
                self._send(core.cancel(call))

    def _readable(self) -> bool:
        if self._sock is None:
            return False
        try:
            return bool(select.select([self._sock], [], [], 0)[0])
        except OSError:
            return False


# ---- asyncio client -------------------------------------------------------------------------------

class _AsyncProtocol(asyncio.Protocol):
    """One connection's socket callbacks, bound to that connection's core (a reconnect makes a new pair)."""

    def __init__(self, client: "AsyncClient", core: _Core):
        self.client, self.core = client, core
        self.transport: asyncio.Transport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]
        sock = transport.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def data_received(self, data: bytes) -> None:
        self.client._on_bytes(self.core, data)

    def eof_received(self) -> bool | None:
        self.client._on_bytes(self.core, b"")
        return None

    def connection_lost(self, exc: Exception | None) -> None:
        self.client._on_lost(self.core, exc)


def _news(call: _Call) -> asyncio.Future:
    """A future that ``_wake`` resolves when the call gets items or ends (cheaper than an Event)."""
    call.waiter = asyncio.get_running_loop().create_future()
    return call.waiter


def _wake(call: _Call) -> None:
    if call.listener is not None:
        call.listener._news()
        return
    w = call.waiter
    if w is not None and not w.done():      # done: the waiting task was cancelled
        w.set_result(None)


class Listener:
    """A subscription that calls ``on_frame(frame)`` on the event loop as each frame arrives
    (``AsyncClient.listen``), like MediaPipe Tasks' LIVE_STREAM result callback.

    The frame is decoded and handed over inside the socket's read callback: no task wake-up, future
    or generator step per frame, the ~20 µs per frame and subscriber that ``async for`` costs
    (docs/benchmarks.md, session 3). Latest-wins is then automatic: a callback that takes longer
    than a frame interval delays the reads, the credits run out and the server keeps only the
    newest frame for this subscriber. ``on_frame`` must not block; to await, hand the frame to a
    task of your own. If it raises, the stream is cancelled and ``wait()`` raises that exception.
    """

    def __init__(self, client: "AsyncClient", core: _Core, call: _Call, codec: FrameCodec, flow: _Flow,
                 on_frame: Callable[[Frame], Any]):
        self.stats = flow.sub
        self._client, self._core, self._call = client, core, call
        self._codec, self._flow, self._on_frame = codec, flow, on_frame
        self._ended: asyncio.Future = asyncio.get_running_loop().create_future()

    @property
    def done(self) -> bool:
        return self._ended.done()

    async def wait(self) -> None:
        """Until the stream ends: returns after ``cancel()`` or a clean end, else raises its error
        (an ``RpcError``, or what ``on_frame`` raised)."""
        await asyncio.shield(self._ended)

    def cancel(self) -> None:
        """Stop the stream (no more callbacks); ``wait()`` then returns."""
        self._end(None)

    def _news(self) -> None:
        """New items or the end, from ``_wake`` inside the client's read callback."""
        call = self._call
        if self._ended.done():
            return
        try:
            while call.items and not self._ended.done():    # "latest" takes the newest at once
                frame, grant = self._flow.next_frame(self._codec, call)
                if grant:
                    self._client._credit_later(self._core, call, grant)
                self._on_frame(frame)
            if call.done:
                self._end(call.error)
        except Exception as e:      # a malformed frame (DATA_LOSS) or the caller's callback
            self._end(e)

    def _end(self, error: BaseException | None) -> None:
        if self._ended.done():
            return
        if self._client._core is self._core:
            self._client._write(self._core.cancel(self._call))      # no-op once the call has ended
        if error is None:
            self._ended.set_result(None)
        else:
            self._ended.set_exception(error)


class AsyncClient(_ConnectionFacts):
    """The asyncio twin of ``Client``: ``async with AsyncClient(port=...) as c: await c.info()``."""

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT, token: str | None = None,
                 timeout: float = 5.0, name: str = f"facemocap-python-async/{__version__}"):
        self.host, self.port, self.token, self.timeout, self.name = host, port, token, timeout, name
        self._core: _Core | None = None
        self._proto: _AsyncProtocol | None = None
        self._welcome: asyncio.Event | None = None
        self._codec: FrameCodec | None = None
        self._keepalive: asyncio.Task | None = None

    async def connect(self) -> "AsyncClient":
        await self.close()
        loop = asyncio.get_running_loop()
        core = self._core = _Core(self.token, self.name)
        self._welcome = asyncio.Event()
        try:
            _, self._proto = await asyncio.wait_for(
                loop.create_connection(lambda: _AsyncProtocol(self, core), self.host, self.port), self.timeout)
        except (OSError, asyncio.TimeoutError) as e:
            raise RpcError(StatusCode.UNAVAILABLE, f"cannot connect to {self.host}:{self.port}: {e}") from None
        peer = self._proto.transport.get_extra_info("peername") if self._proto.transport else None
        core.same_host = bool(peer) and _is_loopback(peer[0])
        self._write(self._core.hello() + self._core.ping())
        try:
            await asyncio.wait_for(self._welcome.wait(), self.timeout)
        except asyncio.TimeoutError:
            await self.close()
            raise RpcError(StatusCode.DEADLINE_EXCEEDED, f"no handshake from {self.host}:{self.port}") from None
        if self._core.failure is not None:
            await self.close()
            raise self._core.failure
        self._keepalive = loop.create_task(self._ping_loop())
        return self

    async def close(self) -> None:
        if self._keepalive is not None:
            self._keepalive.cancel()
        if self._proto is not None and self._proto.transport is not None:
            if self._core is not None and self._core.failure is None:
                self._write(self._core.proto.send_goaway(StatusCode.OK, "client closing"))
            self._proto.transport.close()
        self._proto = None

    async def __aenter__(self) -> "AsyncClient":
        return await self.connect()

    async def __aexit__(self, *exc: Any) -> None:
        await self.close()

    def _write(self, data: bytes) -> None:
        if data and self._proto is not None and self._proto.transport is not None:
            self._proto.transport.write(data)

    def _on_bytes(self, core: _Core, data: bytes) -> None:
        out, touched = core.feed(data, time.monotonic_ns())
        if core is self._core:
            self._write(out)
            if (core.welcome is not None or core.failure is not None) and self._welcome is not None:
                self._welcome.set()
        for call in touched:
            _wake(call)

    def _on_lost(self, core: _Core, exc: Exception | None) -> None:
        for call in core.fail(RpcError(StatusCode.UNAVAILABLE, f"connection lost: {exc or 'closed'}")):
            _wake(call)
        if core is self._core and self._welcome is not None:
            self._welcome.set()

    async def _ping_loop(self) -> None:
        while True:
            await asyncio.sleep(KEEPALIVE_S)
            core = self._core
            if core is None or core.failure is not None:
                return
            if core.ping_overdue(time.monotonic_ns()):
                self._on_lost(core, TimeoutError(f"no PONG within {PING_TIMEOUT_S:g} s"))
                if self._proto and self._proto.transport:
                    self._proto.transport.close()
                return
            self._write(core.ping())

    def _start(self, method: str, params: dict | None, timeout: float | None) -> _Call:
        if self._core is None:
            raise RpcError(StatusCode.FAILED_PRECONDITION, "not connected (use `async with` or connect())")
        call, data = self._core.start(method, params, timeout)
        self._write(data)
        return call

    async def call(self, method: str, params: dict | None = None, timeout: float | None = None) -> Any:
        timeout = self.timeout if timeout is None else timeout
        call = self._start(method, params, timeout)
        try:
            await asyncio.wait_for(self._until_done(call), timeout)
        except asyncio.TimeoutError:
            self._write(self._core.cancel(call))
            raise RpcError(StatusCode.DEADLINE_EXCEEDED, f"{method}: no answer within {timeout:g} s") from None
        except asyncio.CancelledError:
            self._write(self._core.cancel(call))
            raise
        return _result(call)

    @staticmethod
    async def _until_done(call: _Call) -> None:
        while not call.done:
            await _news(call)

    async def info(self) -> dict:
        return await self.call("info")

    async def describe(self) -> dict:
        return await self.call("describe")

    async def health(self) -> dict:
        return await self.call("health.check")

    async def codec(self) -> FrameCodec:
        if self._codec is None:
            d = await self.describe()
            self._codec = FrameCodec(d["frame"]["feature_names"], d["frame"]["stage_names"])
        return self._codec

    async def listen(self, on_frame: Callable[[Frame], Any], policy: str = "latest",
                     fields: list[str] | None = None, max_rate: float | None = None, preview: bool = False,
                     window: int = DEFAULT_WINDOW, queue_size: int | None = None,
                     stats: Subscription | None = None) -> Listener:
        """Subscribe with a callback instead of an iterator (see ``Listener``): the lowest-latency
        way to consume frames in Python. Same options as ``subscribe``, except reconnecting: when
        the connection is lost, ``wait()`` raises UNAVAILABLE and you listen again."""
        params = _subscribe_params(policy, fields, max_rate, preview, window, queue_size)
        codec, call, flow = await self._open_frames(params, stats if stats is not None else Subscription())
        call.listener = Listener(self, self._core, call, codec, flow, on_frame)
        return call.listener

    async def _open_frames(self, params: dict, sub: Subscription) -> tuple[FrameCodec, _Call, _Flow]:
        """A new frames.subscribe stream: the codec, its call and its credit flow (listen and subscribe)."""
        codec = await self.codec()
        call = self._start("frames.subscribe", params, None)
        return codec, call, _Flow(params["policy"], params["credits"], sub)

    def _credit_later(self, core: _Core, call: _Call, n: int) -> None:
        """CREDIT n, written after this loop pass: the other subscriptions woken by the same frame
        decode it first instead of waiting behind this send (tens of µs)."""
        asyncio.get_running_loop().call_soon(self._write, core.proto.send_credit(call.stream_id, n))

    async def subscribe(self, policy: str = "latest", fields: list[str] | None = None,
                        max_rate: float | None = None, preview: bool = False, window: int = DEFAULT_WINDOW,
                        queue_size: int | None = None, reconnect: bool = False,
                        stats: Subscription | None = None) -> AsyncIterator[Frame]:
        """Async iterator of frames; same semantics as ``Client.subscribe`` (``reconnect`` included)."""
        params = _subscribe_params(policy, fields, max_rate, preview, window, queue_size)
        sub = stats if stats is not None else Subscription()
        attempt = 0
        while True:
            call = None
            try:
                # One generator for the whole stream (not one wrapping another): every frame passes
                # through a single async-generator frame.
                codec, call, flow = await self._open_frames(params, sub)
                while True:
                    while not call.items and not call.done:
                        await _news(call)
                    if call.items:
                        frame, grant = flow.next_frame(codec, call)
                        if grant:
                            self._credit_later(self._core, call, grant)
                        yield frame
                    elif call.error is not None:
                        raise call.error
                    else:
                        return
            except RpcError as e:
                if not reconnect or e.code != StatusCode.UNAVAILABLE:
                    raise
            finally:   # the caller stopped early (or an error): cancel the stream if it is still open
                if call is not None and self._core is not None and self._core.failure is None and not call.done:
                    self._write(self._core.cancel(call))
            while True:   # reconnect with backoff
                await asyncio.sleep(_backoff(attempt))
                attempt += 1
                try:
                    await self.connect()
                    self._codec = None
                    sub.reconnects += 1
                    attempt = 0
                    break
                except RpcError as e:
                    if e.code not in RETRYABLE:
                        raise
