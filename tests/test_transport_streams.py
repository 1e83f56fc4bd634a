"""Real-socket tests of subscriptions: flow control, slow and dead subscribers, many subscribers,
limits, timeouts, reconnect and the asyncio client."""

from __future__ import annotations

import asyncio
import socket
import struct
import threading
import time

import pytest

from facemocap.client import AsyncClient, Client, Subscription
from facemocap.protocol import StatusCode
from facemocap.protocol.connection import (CLIENT, CLOSED, NEED_DATA, Connection, Data, End, GoAway, Limits,
                                           Violation, Welcome)
from facemocap.protocol.frame import FrameCodec
from facemocap.server.transport import (DUMMY_FEATURES, DUMMY_STAGES, DummyPublisher, FrameServer, RpcError,
                                        ServerOptions, dummy_frame)


def make_server(**opts) -> FrameServer:
    def boom(params):
        raise KeyError("oops")

    return FrameServer(ServerOptions(port=0, **opts), codec=FrameCodec(DUMMY_FEATURES, DUMMY_STAGES),
                       methods={"params.set": lambda p: p, "boom": boom,
                                "unserialisable": lambda p: object()}).start()


@pytest.fixture
def server():
    s = make_server()
    yield s
    s.close()


def wait_until(cond, timeout=5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


def subs_of(server):
    return server.stats()["subscriptions"]


class RawClient:
    """A socket driven directly by the sans-IO Connection: lets a test misbehave on purpose."""

    def __init__(self, port: int, hello: bool = True, versions=(1,), token=None, limits=None):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.conn = Connection(CLIENT, limits)
        self.events: list = []
        if hello:
            self.sock.sendall(self.conn.send_hello(token=token, client="raw", versions=versions))

    def welcome(self):
        return self.until(lambda e: isinstance(e, (Welcome, GoAway, Violation)))

    def until(self, pred, timeout=5.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for i, e in enumerate(self.events):
                if pred(e):
                    del self.events[: i + 1]
                    return e
            self.sock.settimeout(max(0.01, end - time.monotonic()))
            try:
                data = self.sock.recv(1 << 16)
            except socket.timeout:
                break
            self.conn.receive_data(data)
            while (ev := self.conn.next_event()) not in (NEED_DATA, CLOSED):
                self.events.append(ev)
            if not data:
                break
        return next((e for e in self.events if pred(e)), None)

    def request(self, method, params=None) -> int:
        sid, data = self.conn.send_request(method, params or {})
        self.sock.sendall(data)
        return sid

    def close(self):
        self.sock.close()


def test_credit_gates_sending_and_latest_keeps_only_the_newest(server):
    raw = RawClient(server.port)
    assert isinstance(raw.welcome(), Welcome)
    sid = raw.request("frames.subscribe", {"credits": 0})
    assert wait_until(lambda: len(subs_of(server)) == 1)
    for i in range(5):
        server.publish(dummy_frame(i))
    assert wait_until(lambda: subs_of(server)[0]["dropped"] == 4)
    assert raw.until(lambda e: isinstance(e, Data), timeout=0.2) is None     # no credit: nothing sent
    raw.sock.sendall(raw.conn.send_credit(sid, 1))
    d = raw.until(lambda e: isinstance(e, Data))
    assert d.message[1] == 4                       # the newest frame, not the oldest
    s = subs_of(server)[0]
    assert (s["sent"], s["dropped"], s["credits"]) == (1, 4, 0)
    raw.close()


def test_latest_never_sends_an_older_frame_after_a_newer_one(server):
    raw = RawClient(server.port)
    raw.welcome()
    sid = raw.request("frames.subscribe", {"credits": 1})
    assert wait_until(lambda: len(subs_of(server)) == 1)
    for i in range(10):
        server.publish(dummy_frame(i))
    assert wait_until(lambda: subs_of(server)[0]["dropped"] == 8)     # 0 sent, 1..8 superseded, 9 waits
    raw.sock.sendall(raw.conn.send_credit(sid, 5))
    ids = [raw.until(lambda e: isinstance(e, Data)).message[1] for _ in range(2)]
    assert ids == [0, 9]
    raw.close()


def test_frame_larger_than_the_client_accepts_ends_that_stream(server):
    raw = RawClient(server.port, limits=Limits(max_frame_size=200))
    raw.welcome()
    sid = raw.request("frames.subscribe", {"credits": 1})
    assert wait_until(lambda: len(subs_of(server)) == 1)
    server.publish(dummy_frame(0))
    end = raw.until(lambda e: isinstance(e, End))
    assert end.stream_id == sid and end.code == StatusCode.RESOURCE_EXHAUSTED
    raw.close()


def test_credit_grants_are_clamped(server):
    raw = RawClient(server.port)
    raw.welcome()
    sid = raw.request("frames.subscribe", {"credits": 0})
    raw.sock.sendall(raw.conn.send_credit(sid, 2**31 - 1))
    assert wait_until(lambda: subs_of(server) and subs_of(server)[0]["credits"] == 64)
    raw.close()


def test_queue_policy_is_lossless_and_in_order(server):
    with Client(port=server.port) as c, DummyPublisher(server, fps=100):
        ids = [f.frame_id for _, f in zip(range(60), c.subscribe(policy="queue"))]
    assert ids == list(range(ids[0], ids[0] + 60))


def test_queue_overflow_ends_with_resource_exhausted(server):
    raw = RawClient(server.port)
    raw.welcome()
    sid = raw.request("frames.subscribe", {"policy": "queue", "credits": 1, "queue_size": 5})
    assert wait_until(lambda: len(subs_of(server)) == 1)
    for i in range(7):       # 1 sent on credit, 5 queued, the 7th overflows
        server.publish(dummy_frame(i))
    end = raw.until(lambda e: isinstance(e, End))
    assert end.stream_id == sid and end.code == StatusCode.RESOURCE_EXHAUSTED and "queue" in end.message
    assert wait_until(lambda: not subs_of(server))
    raw.close()


def test_max_rate_skips_frames_by_publish_time(server):
    with Client(port=server.port) as c:
        it = c.subscribe(policy="queue", max_rate=20.0)
        stop = threading.Event()

        def publish():   # publish timestamps 10 ms apart: 100 fps of stream time, as fast as possible
            i = 0
            while not stop.is_set():
                f = dummy_frame(i)
                f.t_published_ns = 1_000_000_000 + i * 10_000_000
                server.publish(f)
                i += 1
                time.sleep(0.005)

        t = threading.Thread(target=publish)
        t.start()
        try:
            ids = [f.frame_id for _, f in zip(range(10), it)]
        finally:
            stop.set()
            t.join()
    gaps = {b - a for a, b in zip(ids, ids[1:])}
    assert gaps == {5}, ids                      # 20 per second of stream time = every 5th frame


def test_subscriber_that_stops_reading_costs_bounded_memory_and_delays_nobody(server):
    stalled = RawClient(server.port)
    stalled.welcome()
    sid = stalled.request("frames.subscribe", {"credits": 64})
    stalled.sock.sendall(stalled.conn.send_credit(sid, 10**6))       # and never reads a byte
    got: list[int] = []
    done = threading.Event()

    def healthy():
        with Client(port=server.port) as c:
            for f in c.subscribe():
                got.append(f.frame_id)
                if done.is_set():
                    return

    t = threading.Thread(target=healthy)
    t.start()
    assert wait_until(lambda: len(subs_of(server)) == 2)
    n = 3000
    big = dummy_frame(0)
    big.ground_truth = {"pad": b"\0" * 4000}       # ~5 KB frames fill socket buffers quickly
    for i in range(n):
        f = dummy_frame(i)
        f.ground_truth = big.ground_truth
        server.publish(f)
        if i % 50 == 0:
            time.sleep(0.005)
    assert wait_until(lambda: got and got[-1] == n - 1, timeout=10), got[-5:]
    done.set()
    server.publish(dummy_frame(n))
    t.join(5)
    s = next(s for s in subs_of(server) if s["stream"] == sid and s["policy"] == "latest")
    assert s["sent"] <= 64 + 64                   # never more than it granted (clamped to max_credit)
    # the rest overwrote its one-frame slot (or, on a starved machine, never left publish()'s hand-off)
    assert s["dropped"] + server.stats()["publish_overruns"] >= n - 128 - 1
    assert s["buffered_bytes"] <= 256 * 1024 + 8 * 1024   # the server's send buffer stays under its cap
    stalled.close()


def test_32_subscribers_at_once(server):
    n_subs, n_frames = 32, 20
    results: dict[int, list[int]] = {}
    errors: list[BaseException] = []
    ready = threading.Barrier(n_subs + 1)

    def run(k):
        try:
            with Client(port=server.port) as c:
                it = c.subscribe(policy="queue")
                c.health()
                ready.wait(10)
                results[k] = [f.frame_id for _, f in zip(range(n_frames), it)]
        except BaseException as e:  # reported below
            errors.append(e)

    threads = [threading.Thread(target=run, args=(k,)) for k in range(n_subs)]
    for t in threads:
        t.start()
    ready.wait(10)
    # each subscribe REQUEST goes out at the thread's first next(); wait until all are registered
    assert wait_until(lambda: len(subs_of(server)) == n_subs)
    for i in range(n_frames):
        server.publish(dummy_frame(i))
        time.sleep(0.005)
    for t in threads:
        t.join(20)
    assert not errors, errors
    assert all(results[k] == list(range(n_frames)) for k in range(n_subs))
    assert server.stats()["connections_total"] >= n_subs


def test_subscriber_disconnecting_mid_stream_is_cleaned_up(server):
    with Client(port=server.port) as good, DummyPublisher(server, fps=200):
        it = good.subscribe()
        next(it)
        raw = RawClient(server.port)
        raw.welcome()
        raw.request("frames.subscribe", {"credits": 8})
        assert raw.until(lambda e: isinstance(e, Data)) is not None
        raw.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))   # RST, mid-stream
        raw.close()
        assert wait_until(lambda: len(subs_of(server)) == 1)
        before = next(it).frame_id
        assert next(it).frame_id > before
        assert server.stats()["protocol_errors"] == 0


def test_cancel_and_multiplexed_calls_on_one_connection(server):
    with Client(port=server.port) as c, DummyPublisher(server, fps=200):
        it = c.subscribe()
        for i, f in zip(range(5), it):
            assert c.call("params.set", {"i": i}) == {"i": i}     # unary calls beside the stream
        assert len(subs_of(server)) == 1
        it.close()                                               # sends CANCEL
        assert wait_until(lambda: not subs_of(server))
        assert c.health()["status"] == "UNKNOWN"


def test_handler_failures_are_statuses(server):
    with Client(port=server.port) as c:
        with pytest.raises(RpcError) as e:
            c.call("boom")
        assert e.value.code == StatusCode.UNKNOWN and "KeyError" in e.value.message
        with pytest.raises(RpcError) as e:
            c.call("unserialisable")
        assert e.value.code == StatusCode.INTERNAL


def test_health_watch_streams_changes(server):
    with Client(port=server.port) as c:
        it = c.watch_health()
        assert next(it)["status"] == "UNKNOWN"
        server.set_health("DEGRADED", "camera at 12 fps")
        assert next(it) == {"status": "DEGRADED", "reason": "camera at 12 fps"}
        server.set_health("SERVING")
        assert next(it) == {"status": "SERVING", "reason": ""}
        it.close()


def test_handshake_timeout_and_version_mismatch():
    server = make_server(handshake_timeout_s=0.2)
    try:
        silent = RawClient(server.port, hello=False)
        ev = silent.welcome()
        assert isinstance(ev, GoAway) and ev.code == StatusCode.DEADLINE_EXCEEDED
        future = RawClient(server.port, versions=(7,))
        ev = future.welcome()
        assert isinstance(ev, GoAway) and ev.code == StatusCode.FAILED_PRECONDITION
    finally:
        server.close()


def test_idle_connections_are_closed_with_goaway():
    server = make_server(idle_timeout_s=0.3)
    try:
        raw = RawClient(server.port)
        assert isinstance(raw.welcome(), Welcome)
        ev = raw.until(lambda e: isinstance(e, GoAway), timeout=5)
        assert ev is not None and ev.code == StatusCode.UNAVAILABLE and "idle" in ev.message
    finally:
        server.close()


def test_connection_limit():
    server = make_server(max_connections=2)
    try:
        a, b = Client(port=server.port), Client(port=server.port)
        with pytest.raises(RpcError) as e:
            Client(port=server.port)
        assert e.value.code == StatusCode.RESOURCE_EXHAUSTED
        a.close()
        assert wait_until(lambda: server.stats()["connections"] == 1)
        Client(port=server.port).close()
        b.close()
    finally:
        server.close()


def test_subscribe_reconnects_with_backoff():
    first = make_server()
    port = first.port
    stats = Subscription()
    got: list[int] = []
    with Client(port=port, reconnect=True) as c:
        it = c.subscribe(stats=stats)
        with DummyPublisher(first, fps=100):
            got.append(next(it).frame_id)
        first.close()
        second = FrameServer(ServerOptions(port=port), codec=FrameCodec(DUMMY_FEATURES, DUMMY_STAGES)).start()
        try:
            with DummyPublisher(second, fps=100):
                # Frames the first server sent before it closed may still be unread in the socket
                # (seen under heavy load): they come first. The frame after the reconnect is the second's.
                for _ in range(50):
                    got.append(next(it).frame_id)
                    if stats.reconnects:
                        break
        finally:
            second.close()
    assert stats.reconnects == 1 and len(got) >= 2


def test_async_client():
    server = make_server()

    async def main():
        async with AsyncClient(port=server.port) as c:
            assert (await c.health())["status"] == "UNKNOWN"
            assert await c.call("params.set", {"x": 1}) == {"x": 1}
            with pytest.raises(RpcError) as e:
                await c.call("nope")
            assert e.value.code == StatusCode.UNIMPLEMENTED
            frames = []
            async for f in c.subscribe():
                frames.append(f)
                if len(frames) == 5:
                    break
            assert c.rtt_ns is not None and c.rtt_ns > 0
            return frames

    try:
        with DummyPublisher(server, fps=200):
            frames = asyncio.run(main())
    finally:
        server.close()
    assert [f.landmarks.shape for f in frames] == [(68, 2)] * 5
    assert [f.frame_id for f in frames] == sorted(f.frame_id for f in frames)


def test_client_measures_rtt_and_clock_offset(server):
    with Client(port=server.port) as c:
        rtt = c.ping()
        assert 0 < rtt < 5e9 and c.rtt_ns <= rtt
        assert c.clock_offset_ns == 0      # loopback: the same monotonic clock, no noisy estimate applied


def test_async_subscribe_reconnects_with_backoff():
    first = make_server()
    port = first.port
    stats = Subscription()

    async def main():
        got = []
        async with AsyncClient(port=port) as c:
            frames = c.subscribe(reconnect=True, stats=stats)
            with DummyPublisher(first, fps=100):
                got.append((await anext(frames)).frame_id)
            await asyncio.get_running_loop().run_in_executor(None, first.close)
            second = FrameServer(ServerOptions(port=port), codec=FrameCodec(DUMMY_FEATURES, DUMMY_STAGES)).start()
            try:
                with DummyPublisher(second, fps=100):
                    got.append((await anext(frames)).frame_id)
                    await frames.aclose()
                    assert await c.health() == {"status": "UNKNOWN", "reason": "no status set yet"}
            finally:
                await asyncio.get_running_loop().run_in_executor(None, second.close)
        return got

    got = asyncio.run(main())
    assert stats.reconnects == 1 and len(got) == 2


def test_keepalive_pings_keep_a_quiet_connection_open(monkeypatch):
    from facemocap.client import library
    monkeypatch.setattr(library, "KEEPALIVE_S", 0.1)
    server = make_server(idle_timeout_s=0.5)
    try:
        with Client(port=server.port) as c:
            it = c.watch_health()                       # nothing flows on this stream until a change
            assert next(it)["status"] == "UNKNOWN"
            threading.Timer(1.5, server.set_health, ("SERVING",)).start()
            assert next(it)["status"] == "SERVING"      # still connected after 3 idle timeouts
            assert c.rtt_ns is not None
    finally:
        server.close()
