"""Real-socket tests of server/transport.py with the client library (loopback, port 0)."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from facemocap.client import Client, Subscription
from facemocap.protocol import StatusCode
from facemocap.protocol.connection import CLIENT, Connection, GoAway, MAGIC, NEED_DATA, Violation
from facemocap.protocol.frame import FrameCodec
from facemocap.server.transport import (DUMMY_FEATURES, DUMMY_STAGES, DummyPublisher, FrameServer, RpcError,
                                        ServerOptions, dummy_frame)


def make_server(**opts) -> FrameServer:
    def slow(params):
        time.sleep(params.get("s", 1.0))
        return "late"

    def fail(params):
        raise RpcError(StatusCode.FAILED_PRECONDITION, "no face to calibrate on")

    server = FrameServer(ServerOptions(port=0, **opts), codec=FrameCodec(DUMMY_FEATURES, DUMMY_STAGES),
                         methods={"info": lambda p: {"source": "dummy"}, "params.set": lambda p: {"echo": p},
                                  "slow": slow, "calibrate": fail})
    return server.start()


@pytest.fixture
def server():
    s = make_server()
    s.set_health("SERVING")
    yield s
    s.close()


def wait_until(cond, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return False


def test_unary_methods_info_describe_health(server):
    with Client(port=server.port) as c:
        info = c.info()
        assert info["source"] == "dummy" and info["transport"]["connections"] == 1
        d = c.describe()
        assert d["frame"]["feature_names"] == DUMMY_FEATURES
        assert {"info", "describe", "health.check", "health.watch", "frames.subscribe", "params.set"} <= set(d["methods"])
        assert c.health() == {"status": "SERVING", "reason": ""}
        assert c.call("params.set", {"smoothing": 0.5}) == {"echo": {"smoothing": 0.5}}


def test_errors_map_to_status_codes(server):
    with Client(port=server.port) as c:
        with pytest.raises(RpcError) as e:
            c.call("nope")
        assert e.value.code == StatusCode.UNIMPLEMENTED
        with pytest.raises(RpcError) as e:
            c.call("calibrate")
        assert e.value.code == StatusCode.FAILED_PRECONDITION and "no face" in e.value.message
        with pytest.raises(RpcError) as e:
            c.call("frames.subscribe", {"policy": "bogus"})
        assert e.value.code == StatusCode.INVALID_ARGUMENT
        # the connection survives stream errors
        assert c.health()["status"] == "SERVING"


def test_deadline_exceeded_and_connection_still_usable(server):
    with Client(port=server.port) as c:
        with pytest.raises(RpcError) as e:
            c.call("slow", {"s": 1.0}, timeout=0.1)
        assert e.value.code == StatusCode.DEADLINE_EXCEEDED
        assert c.call("params.set", {"x": 1}) == {"echo": {"x": 1}}


def test_subscribe_yields_typed_frames(server):
    with Client(port=server.port) as c, DummyPublisher(server, fps=100):
        frames = []
        for f in c.subscribe():
            frames.append(f)
            if len(frames) == 10:
                break
    assert all(f.landmarks.shape == (68, 2) and f.landmarks.dtype == np.float32 for f in frames)
    ids = [f.frame_id for f in frames]
    assert ids == sorted(ids) and len(set(ids)) == 10
    assert all(f.t_received_ns >= f.t_published_ns > 0 for f in frames)
    assert set(frames[0].features) == set(DUMMY_FEATURES)


class PreviewPublisher(DummyPublisher):
    """Dummy frames that carry a preview JPEG (as the daemon's would while wants_preview)."""

    def _run(self):
        while not self._stop.is_set():
            frame = dummy_frame(self.published)
            frame.preview_jpeg = b"\xff\xd8jpeg"
            self.server.publish(frame)
            self.published += 1
            self._stop.wait(0.01)


def test_field_selection_and_preview_flag(server):
    with Client(port=server.port) as c, PreviewPublisher(server):
        it = c.subscribe(fields=["pose"])
        f = next(it)
        assert f.pose is not None and f.landmarks is None and f.features == {} and f.preview_jpeg is None
        assert not server.wants_preview
        it.close()
        it = c.subscribe(preview=True)
        f = next(it)
        assert f.preview_jpeg == b"\xff\xd8jpeg" and f.landmarks is not None
        assert server.wants_preview
        it.close()
        assert wait_until(lambda: not server.wants_preview)


def test_garbage_closes_only_that_connection(server):
    with Client(port=server.port) as good:
        with socket.create_connection(("127.0.0.1", server.port)) as bad:
            bad.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")
            bad.settimeout(5)
            data = b""
            while chunk := bad.recv(4096):
                data += chunk
        conn = Connection(CLIENT)
        conn.receive_data(data)
        ev = conn.next_event()
        assert isinstance(ev, GoAway) and ev.code == StatusCode.INVALID_ARGUMENT
        assert good.health()["status"] == "SERVING"
        assert server.stats()["protocol_errors"] >= 1


def test_shutdown_sends_goaway():
    server = make_server()
    c = Client(port=server.port)
    it = c.subscribe()
    with DummyPublisher(server, fps=100):
        next(it)
    server.close()
    with pytest.raises(RpcError) as e:
        for _ in range(1000):     # frames already sent before the GOAWAY are still delivered (a loaded
            next(it)              # machine leaves some in the socket), then the stream ends with it
    assert e.value.code == StatusCode.UNAVAILABLE and "shutting down" in e.value.message
    c.close()


def test_latest_subscription_ends_after_goaway_with_frames_still_buffered():
    # Regression: frames and the GOAWAY arriving in one read left the "latest" drain loop spinning
    # on a socket that stays readable (EOF) while the failed connection read nothing more.
    import threading

    server = make_server()
    c = Client(port=server.port)
    it = c.subscribe(policy="latest")
    outcome: list = []
    with DummyPublisher(server, fps=200):
        next(it)
        time.sleep(0.3)               # frames wait in the socket, unread
    server.close()                    # GOAWAY lands behind them

    def drain():
        try:
            for _ in it:
                pass
            outcome.append("ended")
        except RpcError as e:
            outcome.append(e.code)

    t = threading.Thread(target=drain, daemon=True)
    t.start()
    t.join(10)
    assert not t.is_alive(), "the subscription loop hung after GOAWAY"
    assert outcome == [StatusCode.UNAVAILABLE]
    c.close()


def test_remote_bind_needs_flag_and_token():
    with pytest.raises(ValueError, match="allow_remote"):
        FrameServer(ServerOptions(host="0.0.0.0", port=0))
    with pytest.raises(ValueError, match="token"):
        FrameServer(ServerOptions(host="0.0.0.0", port=0, allow_remote=True))


def test_token_is_checked_in_the_handshake():
    server = make_server(token="s3cret")
    try:
        with pytest.raises(RpcError) as e:
            Client(port=server.port)
        assert e.value.code == StatusCode.UNAUTHENTICATED
        with pytest.raises(RpcError) as e:
            Client(port=server.port, token="wrong")
        assert e.value.code == StatusCode.UNAUTHENTICATED
        with Client(port=server.port, token="s3cret") as c:
            assert c.health()["status"] == "UNKNOWN"
    finally:
        server.close()


def test_unreachable_daemon_is_unavailable():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    with pytest.raises(RpcError) as e:
        Client(port=port, timeout=1.0)
    assert e.value.code == StatusCode.UNAVAILABLE


def test_a_frame_that_cannot_be_encoded_is_counted_not_fatal(server):
    with Client(port=server.port) as c, DummyPublisher(server, fps=100):
        it = c.subscribe()
        next(it)
        bad = dummy_frame(10**6)
        bad.landmarks = np.zeros((5, 2), np.float32)      # wrong shape: the codec refuses it
        server.publish(bad)
        assert wait_until(lambda: server.stats()["encode_errors"] == 1)
        assert next(it).frame_id != 10**6
    with pytest.raises(ValueError):
        server.set_health("FINE")


def test_describe_has_the_clock_anchor_and_limits(server):
    with Client(port=server.port) as c:
        before = time.monotonic_ns()
        d = c.describe()
        after = time.monotonic_ns()
        assert before <= d["clock"]["monotonic_ns"] <= after          # same host: same monotonic clock
        assert abs(d["clock"]["wall_ns"] - time.time_ns()) < 60e9
        assert d["limits"]["max_frame_size"] == 64 * 1024 and d["limits"]["max_connections"] == 256
        assert d["frame"]["fields"][9] == "landmarks" and len(d["frame"]["pose"]) == 14
        assert c.welcome.clock["monotonic_ns"] <= d["clock"]["monotonic_ns"]
