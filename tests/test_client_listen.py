"""AsyncClient.listen: frames delivered by callback from the event loop (client/library.py, Listener)."""

from __future__ import annotations

import asyncio

import pytest

from facemocap.client import AsyncClient, Listener, Subscription
from facemocap.eventloop import loop_name, new_event_loop
from facemocap.protocol import StatusCode
from facemocap.protocol.frame import FrameCodec
from facemocap.server.transport import (DUMMY_FEATURES, DUMMY_STAGES, DummyPublisher, FrameServer, RpcError,
                                        ServerOptions)


@pytest.fixture
def server():
    s = FrameServer(ServerOptions(port=0), codec=FrameCodec(DUMMY_FEATURES, DUMMY_STAGES)).start()
    yield s
    s.close()


def subscriptions(server) -> int:
    return len(server.stats()["subscriptions"])


async def until(cond, timeout=5.0) -> bool:
    end = asyncio.get_running_loop().time() + timeout
    while not cond():
        if asyncio.get_running_loop().time() > end:
            return False
        await asyncio.sleep(0.005)
    return True


def run(server, main, fps=200.0):
    with DummyPublisher(server, fps=fps):
        return asyncio.run(main())


class CancelAfter:
    """An on_frame that keeps ``key(frame)`` and cancels its listener after ``n`` frames."""

    def __init__(self, n, key=lambda f: f):
        self.n, self.key, self.items, self.listener = n, key, [], None

    def __call__(self, frame):
        self.items.append(self.key(frame))
        if len(self.items) == self.n:
            self.listener.cancel()


def test_listen_calls_back_with_typed_frames_until_cancelled(server):
    stats = Subscription()

    async def main():
        on_frame = CancelAfter(10)
        async with AsyncClient(port=server.port) as c:
            listener = on_frame.listener = await c.listen(on_frame, stats=stats)
            assert isinstance(listener, Listener) and listener.stats is stats
            await asyncio.wait_for(listener.wait(), 10)
            assert listener.done
            assert await until(lambda: subscriptions(server) == 0)   # the cancel reached the server
            assert (await c.health())["status"] == "UNKNOWN"          # the connection is still usable
        return on_frame.items

    frames = run(server, main)
    assert len(frames) == 10                      # nothing after cancel()
    assert all(f.landmarks.shape == (68, 2) and f.t_received_ns > 0 for f in frames)
    ids = [f.frame_id for f in frames]
    assert ids == sorted(set(ids))
    assert stats.yielded == 10 and stats.received >= 10


def test_queue_policy_calls_back_for_every_frame_in_order(server):
    async def main():
        on_frame = CancelAfter(30, key=lambda f: f.frame_id)
        async with AsyncClient(port=server.port) as c:
            on_frame.listener = await c.listen(on_frame, policy="queue")
            await asyncio.wait_for(on_frame.listener.wait(), 10)
        return on_frame.items

    ids = run(server, main, fps=500.0)
    assert ids == list(range(ids[0], ids[0] + 30))


def test_a_callback_that_raises_ends_the_stream_and_wait_raises_it(server):
    async def main():
        seen = []
        async with AsyncClient(port=server.port) as c:
            def on_frame(f):
                seen.append(f.frame_id)
                if len(seen) == 3:
                    raise ZeroDivisionError("consumer bug")

            listener = await c.listen(on_frame)
            with pytest.raises(ZeroDivisionError, match="consumer bug"):
                await asyncio.wait_for(listener.wait(), 10)
            assert await until(lambda: subscriptions(server) == 0)
            await asyncio.sleep(0.05)
        return seen

    assert len(run(server, main)) == 3


def test_a_frame_the_client_cannot_decode_ends_the_listener_with_data_loss(server):
    async def main():
        async with AsyncClient(port=server.port) as c:
            # A client that expects one feature more than the server sends: every frame is malformed to it.
            c._codec = FrameCodec([*DUMMY_FEATURES, "extra"], DUMMY_STAGES)
            listener = await c.listen(lambda f: None)
            with pytest.raises(RpcError) as e:
                await asyncio.wait_for(listener.wait(), 10)
            assert e.value.code == StatusCode.DATA_LOSS and "features" in e.value.message
            assert await until(lambda: subscriptions(server) == 0)
            # The same check guards the iterator.
            with pytest.raises(RpcError) as e:
                async for _ in c.subscribe():
                    pass
            assert e.value.code == StatusCode.DATA_LOSS

    run(server, main)


def test_server_shutdown_ends_the_listener_with_unavailable():
    server = FrameServer(ServerOptions(port=0), codec=FrameCodec(DUMMY_FEATURES, DUMMY_STAGES)).start()

    async def main():
        got = []
        async with AsyncClient(port=server.port) as c:
            listener = await c.listen(got.append)
            assert await until(lambda: len(got) > 0)
            await asyncio.get_running_loop().run_in_executor(None, server.close)
            with pytest.raises(RpcError) as e:
                await asyncio.wait_for(listener.wait(), 10)
            assert e.value.code == StatusCode.UNAVAILABLE

    try:
        run(server, main)
    finally:
        server.close()


# ---- the event loop choice (facemocap/eventloop.py): uvloop where installed, asyncio's own everywhere

@pytest.mark.parametrize("kind", ["asyncio", "uvloop"])
def test_server_and_client_work_on_either_event_loop(kind):
    if kind == "uvloop":
        pytest.importorskip("uvloop", reason="uvloop is not installed (it has no Windows build)")
    from facemocap.client import run

    server = FrameServer(ServerOptions(port=0, event_loop=kind),
                         codec=FrameCodec(DUMMY_FEATURES, DUMMY_STAGES)).start()

    async def main():
        assert loop_name(asyncio.get_running_loop()) == kind
        async with AsyncClient(port=server.port) as c:
            info = await c.info()
            got = []
            listener = await c.listen(got.append)
            assert await until(lambda: len(got) >= 3)
            listener.cancel()
            async for f in c.subscribe():
                got.append(f)
                break
        return info, got

    try:
        with DummyPublisher(server, fps=200):
            info, got = run(main(), kind)
    finally:
        server.close()
    assert info["transport"]["event_loop"] == kind
    assert len(got) >= 4


def test_event_loop_choice_is_checked():
    with pytest.raises(ValueError, match="event loop must be one of"):
        new_event_loop("trio")
    with pytest.raises(ValueError):
        FrameServer(ServerOptions(port=0, event_loop="trio")).start()
    loop = new_event_loop("asyncio")
    try:
        assert loop_name(loop) == "asyncio"
    finally:
        loop.close()
