"""The daemon end to end over real sockets, with the PLACEHOLDER model (plumbing, not accuracy)."""

import threading
import time

import numpy as np
import pytest

from facemocap.client import Client, RpcError, StatusCode
from facemocap.server.daemon import Daemon, DaemonOptions
from facemocap.server.landmarks import LandmarkModel
from facemocap.server.pipeline import Pipeline, PipelineOptions
from facemocap.server.placeholder import write_placeholder_model
from facemocap.server.sources import Captured, Source, SourceError


class Frames(Source):
    """A stand-in source: the given images in a loop at ~fps; can be told to fail."""

    kind = "test"

    def __init__(self, images, fps=100.0, retry=True, end_after=None):
        self.images, self.fps, self.retry, self.end_after = images, fps, retry, end_after
        self.i = 0
        self.fail = threading.Event()
        self.opens = 0

    def open(self):
        if self.fail.is_set():
            raise SourceError("test camera unplugged")
        self.opens += 1

    def read(self):
        if self.fail.is_set():
            raise SourceError("test camera unplugged")
        if self.end_after is not None and self.i >= self.end_after:
            return None
        time.sleep(1.0 / self.fps)
        img = self.images[self.i % len(self.images)]
        self.i += 1
        return Captured(img, time.monotonic_ns(), self.i - 1, ground_truth={"i": self.i - 1})


@pytest.fixture(scope="module")
def placeholder_model(tmp_path_factory):
    return LandmarkModel.load(write_placeholder_model(tmp_path_factory.mktemp("m") / "p.onnx"))


def lit(value=200):
    return np.full((120, 160, 3), value, np.uint8)


def make_daemon(source, model=None, **kw):
    """With ``model`` None: no model at all (cascade only), whether or not a packaged one exists."""
    options = PipelineOptions(track_threshold=0.05, acquire_threshold=0.05,
                              model_path=None if model is not None else "/nonexistent/landmarks.onnx")
    pipeline = Pipeline(options, model=model)
    options = DaemonOptions(port=0, retry_initial_s=0.05, retry_max_s=0.1, **kw)
    return Daemon(options, source=source, pipeline=pipeline)


def wait_for(pred, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return False


def test_every_frame_is_published_with_ground_truth_and_info(placeholder_model):
    with make_daemon(Frames([lit(128)]), placeholder_model) as d, Client("127.0.0.1", d.port) as c:
        frames = []
        for f in c.subscribe(policy="queue"):
            frames.append(f)
            if len(frames) == 10:
                break
        assert all(f.face is False for f in frames)          # a blank image: no face, still published
        ids = [f.frame_id for f in frames]
        assert ids == sorted(ids) and len(set(ids)) == 10
        assert frames[-1].ground_truth == {"i": frames[-1].frame_id}
        assert frames[-1].timings_ms["detect"] > 0
        info = c.info()
        assert info["fps"] > 0 and "detect" in info["stages"] and "median_ms" in info["stages"]["total"]
        assert info["source"]["kind"] == "test" and info["model"]["placeholder"] is True
        assert "drops" in info
        assert wait_for(lambda: c.info()["published"] >= 10)
        assert c.health()["status"] == "SERVING"


def test_params_and_calibrate_over_the_wire(placeholder_model):
    with make_daemon(Frames([lit()]), placeholder_model) as d, Client("127.0.0.1", d.port) as c:
        assert c.call("params.get")["filter"] == "one_euro"
        c.call("params.set", {"filter": "kalman"})
        assert wait_for(lambda: c.call("params.get")["filter"] == "kalman")
        with pytest.raises(RpcError) as e:
            c.call("params.set", {"filter": "magic"})
        assert "magic" in e.value.message
        assert c.call("calibrate", {"frames": 3})["calibration"] == "collecting"
        with pytest.raises(RpcError):
            c.call("calibrate", {"frames": "lots"})


def test_preview_jpegs_only_while_asked(placeholder_model):
    with make_daemon(Frames([lit()]), placeholder_model, preview_fps=50) as d, Client("127.0.0.1", d.port) as c:
        for i, f in enumerate(c.subscribe(policy="queue")):
            assert f.preview_jpeg is None
            if i == 5:
                break
        assert d.counters["previews"] == 0
        got = None
        for i, f in enumerate(c.subscribe(policy="queue", preview=True)):
            if f.preview_jpeg:
                got = f.preview_jpeg
                break
            assert i < 50
        assert got[:2] == b"\xff\xd8"                 # a JPEG
        assert d.counters["previews"] > 0


def test_a_failing_source_is_reported_and_reopened():
    src = Frames([lit()])
    with make_daemon(src) as d, Client("127.0.0.1", d.port) as c:
        assert wait_for(lambda: d.counters["published"] > 2)
        src.fail.set()
        assert wait_for(lambda: c.health()["status"] == "NOT_SERVING")
        assert "unplugged" in c.health()["reason"]
        src.fail.clear()
        # back to the cascade-only status (no model here), and frames flow again
        assert wait_for(lambda: c.health()["status"] == "DEGRADED")
        n = d.counters["published"]
        assert wait_for(lambda: d.counters["published"] > n)
        assert d.counters["source_reopens"] >= 1 and src.opens >= 2


def test_an_ended_file_leaves_the_server_up_and_says_so(placeholder_model):
    with make_daemon(Frames([lit()], retry=False, end_after=3), placeholder_model) as d, \
            Client("127.0.0.1", d.port) as c:
        assert wait_for(lambda: c.health()["status"] == "NOT_SERVING")
        assert "ended" in c.health()["reason"]
        assert c.info()["published"] == 3


def test_degraded_without_a_model(tmp_path):
    pipeline = Pipeline(PipelineOptions(model_path=str(tmp_path / "none.onnx")))
    d = Daemon(DaemonOptions(port=0), source=Frames([lit()]), pipeline=pipeline)
    with d, Client("127.0.0.1", d.port) as c:
        assert wait_for(lambda: c.health()["status"] == "DEGRADED")
        assert "none.onnx" in c.health()["reason"]
        with pytest.raises(RpcError):
            c.call("calibrate", {})


def test_stop_sends_goaway_to_subscribers(placeholder_model):
    d = make_daemon(Frames([lit()]), placeholder_model).start()
    c = Client("127.0.0.1", d.port)
    # "queue": the client's "latest" drain loop can spin on a closed socket after GOAWAY (reported)
    stream = c.subscribe(policy="queue")
    next(stream)
    d.stop()
    with pytest.raises(RpcError) as e:
        for _ in range(1000):
            next(stream)
    assert e.value.code == StatusCode.UNAVAILABLE
    c.close()
