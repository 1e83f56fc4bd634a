"""Benchmarks of the protocol: frame encode/decode, the server's publish() cost, and loopback fan-out
(published → decoded in each subscriber) with 16 and 128 subscribers at 60 fps.

    .venv/bin/python -m pytest -q tests/benchmarks/test_bench_protocol.py --benchmark-only

The fan-out benchmarks run the server in this process and the subscribers in separate processes
(asyncio clients, as real apps are separate processes); each subscriber timestamps every frame it has
decoded on the shared monotonic clock, and the latency figures land in the benchmark's ``extra_info``
(p50/p99/max µs, frames received and dropped per subscriber). With --benchmark-disable (``make test``)
they run for a fraction of a second as a smoke test.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from facemocap.client import Client
from facemocap.protocol.frame import Frame, FrameCodec, Pose
from facemocap.server.transport import FrameServer, ServerOptions

FEATURES = [f"feature{i:02d}" for i in range(22)]           # as many as server/features.py publishes
STAGES = ["detect", "track", "landmarks", "filter", "pose", "features"]


def realistic_frame(i: int) -> Frame:
    rng = np.random.default_rng(i)
    return Frame(frame_id=i, t_capture_ns=time.monotonic_ns(), t_processed_ns=time.monotonic_ns(), face=True,
                 image_size=(640, 480), box=(200.0, 120.0, 440.0, 360.0), face_confidence=0.97,
                 landmarks=(rng.random((68, 2), dtype=np.float32) * 400 + 100),
                 confidence=rng.random(68, dtype=np.float32),
                 pose=Pose(rng.normal(size=3), (0.99, 0.01, 0.1, 0.02), (11.5, -3.2, 1.1),
                           np.array([10.0, -5.0, 620.0]), 1.3),
                 features={n: float(v) for n, v in zip(FEATURES, rng.random(len(FEATURES)))},
                 events=[], timings_ms={s: 0.5 for s in STAGES})


def test_bench_frame_encode(benchmark):
    codec = FrameCodec(FEATURES, STAGES)
    f = realistic_frame(1)
    data = benchmark(codec.encode, f)
    assert 600 < len(data) < 1400
    benchmark.extra_info["bytes"] = len(data)


def test_bench_frame_decode(benchmark):
    codec = FrameCodec(FEATURES, STAGES)
    data = codec.encode(realistic_frame(1))
    g = benchmark(codec.decode, data)
    assert g.landmarks.shape == (68, 2) and len(g.features) == len(FEATURES)


def test_bench_frame_encode_decode(benchmark):
    codec = FrameCodec(FEATURES, STAGES)
    f = realistic_frame(1)
    g = benchmark(lambda: codec.decode(codec.encode(f)))
    np.testing.assert_array_equal(g.landmarks, f.landmarks)


def test_bench_parse_one_data_frame(benchmark):
    """The sans-IO receive path for one face frame: header checks, payload cap, msgpack → Data event."""
    from facemocap.protocol.connection import CLIENT, MAGIC, NEED_DATA, SERVER, Connection, Data
    codec = FrameCodec(FEATURES, STAGES)
    server, client = Connection(SERVER), Connection(CLIENT)
    client.receive_data(server.send_welcome("bench", {}))
    client.next_event()
    server.open_streams.add(1)
    sid, _ = client.send_request("frames.subscribe")
    wire = server.send_data_raw(sid, codec.encode(realistic_frame(1)))
    assert not wire.startswith(MAGIC)

    def parse():
        client.receive_data(wire)
        ev = client.next_event()
        assert client.next_event() is NEED_DATA
        return ev

    ev = benchmark(parse)
    assert isinstance(ev, Data) and ev.message[1] == 1


def test_bench_publish_cost_in_the_capture_thread(benchmark):
    """What publish() costs the capture loop while 16 subscribers (another process) are attached."""
    server = FrameServer(ServerOptions(port=0), codec=FrameCodec(FEATURES, STAGES)).start()
    subs = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, str(server.port), "16", "0", "600", "iterator", "auto"],
                            stdout=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while len(server.stats()["subscriptions"]) < 16 and time.monotonic() < deadline:
            server.publish(realistic_frame(0))
            time.sleep(0.01)
        assert len(server.stats()["subscriptions"]) == 16
        frames = [realistic_frame(i) for i in range(64)]
        it = iter(range(10 ** 9))
        before = server.stats()["subscriptions"][0]["sent"]

        def publish():
            f = frames[next(it) % 64]
            f.t_published_ns = 0
            server.publish(f)

        benchmark(publish)
        time.sleep(0.2)
        assert server.stats()["subscriptions"][0]["sent"] > before     # the frames really went out
    finally:
        subs.kill()
        subs.wait()
        server.close()


# A subscriber process: N asyncio clients on one loop, each recording published → decoded latency,
# either through ``async for frame in subscribe()`` or through a ``listen()`` callback.
SUBSCRIBER = r"""
import asyncio, json, sys, time
from facemocap.client import AsyncClient, Subscription, run
port, n, warmup, duration, mode, loop = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]), sys.argv[5], sys.argv[6]

async def one(start, lat, stats):
    # Each subscriber measures `duration` seconds from the later of `start` and its own first frame, so one that
    # connected late on a loaded machine is measured as long as the others, not failed for a short window.
    end = [None]

    def take(f):                            # False once this subscriber's window is over
        if f.t_received_ns < start:
            return True
        if end[0] is None:
            end[0] = f.t_received_ns + duration * 1e9
        if f.t_received_ns >= end[0]:
            return False
        lat.append(f.t_received_ns - f.t_published_ns)
        return True

    async with AsyncClient(port=port, timeout=30) as c:
        if mode == "iterator":
            async for f in c.subscribe(stats=stats):
                if not take(f):
                    return
        else:
            def on_frame(f):
                if not take(f):
                    listener.cancel()
            listener = await c.listen(on_frame, stats=stats)
            await listener.wait()

async def main():
    start = time.monotonic_ns() + int(warmup * 1e9)
    lats, stats = [[] for _ in range(n)], [Subscription() for _ in range(n)]
    await asyncio.gather(*(one(start, lats[k], stats[k]) for k in range(n)))
    print(json.dumps({"latency_ns": lats, "received": [len(l) for l in lats],
                      "dropped": [s.dropped for s in stats]}))

run(main(), loop)
"""


def _fanout(benchmark, n_subscribers: int, processes: int, fps: float = 60.0, mode: str = "iterator",
            loop: str = "auto") -> dict:
    duration = 0.3 if benchmark.disabled else 10.0
    warmup = 1.0 if benchmark.disabled else 2.0
    server = FrameServer(ServerOptions(port=0, event_loop=loop), codec=FrameCodec(FEATURES, STAGES)).start()
    stop = threading.Event()
    published = [0]

    def capture_loop():                     # stands in for the daemon: 60 fps, never waits for anyone
        period, next_t, i = 1.0 / fps, time.monotonic(), 0
        frames = [realistic_frame(k) for k in range(64)]
        while not stop.is_set():
            f = frames[i % 64]
            f.frame_id, f.t_published_ns = i, 0
            server.publish(f)
            i += 1
            next_t += period
            stop.wait(max(0.0, next_t - time.monotonic()))
        published[0] = i

    def run() -> dict:
        per = [n_subscribers // processes + (k < n_subscribers % processes) for k in range(processes)]
        procs = [subprocess.Popen([sys.executable, "-c", SUBSCRIBER, str(server.port), str(n), str(warmup),
                                   str(duration), mode, loop], stdout=subprocess.PIPE, text=True) for n in per]
        t = threading.Thread(target=capture_loop)
        t.start()
        try:
            outs = [json.loads(p.communicate(timeout=duration + warmup + 120)[0]) for p in procs]
        finally:
            stop.set()
            t.join()
        return {"latency_ns": [x for o in outs for x in o["latency_ns"]],
                "dropped": [x for o in outs for x in o["dropped"]]}

    try:
        result = benchmark.pedantic(run, rounds=1, iterations=1)
        transport = server.stats()
    finally:
        server.close()
    all_lat = np.concatenate([np.asarray(l, np.float64) for l in result["latency_ns"]]) / 1e3
    received = [len(l) for l in result["latency_ns"]]
    summary = {"subscribers": n_subscribers, "fps": fps, "duration_s": duration, "delivery": mode, "event_loop": loop,
               "p50_us": float(np.percentile(all_lat, 50)), "p99_us": float(np.percentile(all_lat, 99)),
               "max_us": float(all_lat.max()), "frames_per_subscriber_min": min(received),
               "frames_expected_per_subscriber": int(duration * fps), "dropped_total": int(sum(result["dropped"])),
               # the server's side: publish() → fan-out start, and one frame's fan-out to everyone (µs)
               "server_handoff_us": transport["handoff_us"], "server_fanout_us": transport["fanout_us"],
               "publish_overruns": transport["publish_overruns"]}
    benchmark.extra_info.update(summary)
    print(json.dumps(summary))
    assert len(received) == n_subscribers and min(received) > 0
    return summary


def test_bench_fanout_1_subscriber_60fps(benchmark):
    _fanout(benchmark, 1, processes=1)      # the floor: one hop, nobody ahead in the fan-out


# Both ends on uvloop when installed ("auto", the default) or on asyncio's own loop (as on Windows);
# frames taken with ``async for`` or by an ``AsyncClient.listen`` callback (no task hand-off).
@pytest.mark.parametrize("loop", ["auto", "asyncio"])
@pytest.mark.parametrize("mode", ["iterator", "callback"])
def test_bench_fanout_16_subscribers_60fps(benchmark, mode, loop):
    _fanout(benchmark, 16, processes=2, mode=mode, loop=loop)


@pytest.mark.parametrize("mode", ["iterator", "callback"])
def test_bench_fanout_128_subscribers_60fps(benchmark, mode):
    _fanout(benchmark, 128, processes=4, mode=mode)
