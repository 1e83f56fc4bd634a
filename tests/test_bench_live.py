"""The bench's driver against a real server on loopback (quick mode, so ``facemocap bench`` cannot rot).

The server publishes the transport's test pattern at 60 fps; nothing here asserts a latency figure
(those are measurements, in docs/benchmarks.md), only that every figure is measured and consistent.
"""

from __future__ import annotations

import json
import os

import pytest

pytest.importorskip("hdrh", reason="hdrhistogram is in the test extra: pip install -e '.[test]'")

from facemocap.client import bench  # noqa: E402
from facemocap.protocol.frame import FrameCodec  # noqa: E402
from facemocap.server.transport import (  # noqa: E402
    DUMMY_FEATURES, DUMMY_STAGES, DummyPublisher, FrameServer, ServerOptions)

PCT = {"p50", "p90", "p99", "max"}


@pytest.fixture
def test_pattern_server():
    server = FrameServer(ServerOptions(host="127.0.0.1", port=0),
                         codec=FrameCodec(DUMMY_FEATURES, DUMMY_STAGES),
                         methods={"info": lambda params: {"source": {"fps": 60.0}}}).start()
    with DummyPublisher(server, fps=60.0):
        yield server
    server.close()


@pytest.mark.slow
def test_every_scenario_is_measured(test_pattern_server, tmp_path):
    opts = bench.BenchOptions(connect=("127.0.0.1", test_pattern_server.port), daemon_pid=os.getpid(),
                              subscribers=[2], scenario_subscribers=2, duration_s=0.4, warmup_s=0.1)
    report = bench.run_bench(opts)
    configs = report["configurations"]
    assert [(c["scenario"], c["subscribers"]) for c in configs] == [
        ("steady", 2), ("steady", 2), ("stalled", 2), ("steady", 2), ("churn", 2), ("steady", 2), ("queue", 2)]
    for c in configs:
        assert not c["errors"], c["errors"]
        assert set(c["e2e_ms"]) == PCT and set(c["transport_ms"]) == PCT
        assert c["received"] > 0 and len(c["drops"]["per_subscriber"]) == 2
        e2e, tr = c["e2e_ms"], c["transport_ms"]
        assert 0 < e2e["p50"] <= e2e["p90"] <= e2e["p99"] <= e2e["max"]
        assert tr["p50"] <= e2e["p50"] + 1e-3        # published → decoded is part of capture → decoded
        assert c["fps"] > 0 and c["source_fps"] == 60.0
        assert c["daemon"]["cpu_percent"] is not None and c["daemon"]["rss_mb"] > 0
        assert c["subscribers_cpu_percent"] >= 0    # measured (CPU time ticks are 10 ms: may read 0 here)
        assert c["stages_ms"] and set(c["stages_ms"]) <= set(DUMMY_STAGES)
    assert configs[4]["churn_visits"] >= 1
    assert configs[6]["policy"] == "queue" and configs[6]["drops"]["total"] == 0   # lossless
    for c in configs:
        assert ("e2e_p99_vs_steady" in c) == (c["scenario"] != "steady")
    path = tmp_path / "bench.json"
    path.write_text(json.dumps(report))
    assert json.loads(path.read_text())["configurations"][0]["subscribers"] == 2
    assert "steady" in bench.format_table(report)


def test_unreachable_daemon_is_an_error_not_a_hang(tmp_path):
    port = bench.free_port()           # nothing listens there
    with pytest.raises(RuntimeError, match="could not connect|no frame"):
        bench.run_bench(bench.BenchOptions(connect=("127.0.0.1", port), subscribers=[1],
                                           scenarios=["steady"], duration_s=0.2, warmup_s=0.0))


@pytest.mark.slow
def test_cli_starts_the_daemon_and_writes_json(tmp_path, capsys):
    """``facemocap bench`` as a user runs it: it starts ``facemocap serve`` itself and stops it.
    On a small looping clip, which the daemon opens at once (the synthetic face pre-renders its loop)."""
    import cv2
    import numpy as np

    from facemocap.cli import main
    clip = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"MJPG"), 30, (160, 120))
    for i in range(10):
        writer.write(np.full((120, 160, 3), 20 * i, np.uint8))
    writer.release()
    out = tmp_path / "bench.json"
    assert main(["bench", "--source", f"video:{clip}", "--serve-arg=--loop", "--subscribers", "1",
                 "--scenarios", "steady", "--duration", "1", "--warmup", "0.2", "--settle", "0",
                 "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    (config,) = report["configurations"]
    assert config["subscribers"] == 1 and config["received"] > 0 and not config["errors"]
    assert config["source_fps"] == 30.0
    assert config["fps"] > 0 if config["received"] >= 2 else config["fps"] is None   # a rate needs 2 frames
    assert config["daemon"]["rss_mb"] > 0
    assert report["daemon_info"]["source"]["kind"] == "video"
    assert "steady" in capsys.readouterr().out
