"""The latency bench's own logic: HDR recording, coordinated-omission correction, report schema."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

pytest.importorskip("hdrh", reason="hdrhistogram is in the test extra: pip install -e '.[test]'")

from facemocap.client import bench, bench_peers  # noqa: E402
from facemocap.client.latency import SubscriberRecorder, merged, new_histogram, record_us, summary_ms  # noqa: E402

MS = 1_000_000  # ns


def feed(rec: SubscriberRecorder, ids, interval_ms=16.0, e2e_ms=2.0, transport_ms=0.5):
    for i in ids:
        t_cap = int(i * interval_ms * MS)
        t_recv = t_cap + int(e2e_ms * MS)
        rec.record(i, t_cap, t_recv - int(transport_ms * MS), t_recv, {"detect": 0.25, "landmarks": 1.5})


def test_steady_stream_percentiles_are_the_latency():
    rec = SubscriberRecorder()
    feed(rec, range(200))
    e2e, tr = summary_ms(merged([rec.to_dict()["e2e"]])), summary_ms(merged([rec.to_dict()["transport"]]))
    assert e2e["p50"] == pytest.approx(2.0, rel=1e-3) and e2e["max"] == pytest.approx(2.0, rel=1e-3)
    assert tr["p99"] == pytest.approx(0.5, rel=1e-3)
    assert rec.received == 200 and rec.missed == 0
    assert rec.source_rate_fps() == pytest.approx(62.5)


def test_missed_frames_are_counted_with_their_staleness():
    # frames 10..19 never arrive; frame 20 arrives 2 ms after its capture.
    rec = SubscriberRecorder()
    feed(rec, [*range(10), *range(20, 100)])
    hist = merged([rec.to_dict()["e2e"]])
    assert rec.missed == 10 and rec.received == 90
    assert hist.get_total_count() == 100           # every captured frame counted once
    # frame 10 was captured 10 intervals before frame 20 was seen: 2 + 10 × 16 ms
    assert summary_ms(hist)["max"] == pytest.approx(162.0, rel=1e-3)
    assert hist.get_count_at_value(82_000) == 1     # frame 15: 2 + 5 × 16 ms
    # a naive histogram of received frames only would report p99 = 2 ms: the correction shows the stall
    assert summary_ms(hist)["p99"] > 100
    # transport is for delivered frames only
    assert merged([rec.to_dict()["transport"]]).get_total_count() == 90


def test_out_of_order_frame_is_counted_not_recorded():
    rec = SubscriberRecorder()
    feed(rec, [0, 1, 2])
    feed(rec, [1])
    assert rec.out_of_order == 1 and rec.received == 3


def test_stage_times_recorded_only_when_asked():
    quiet, loud = SubscriberRecorder(), SubscriberRecorder(record_stages=True)
    feed(quiet, range(20))
    feed(loud, range(20))
    assert quiet.to_dict()["stages"] == {}
    stages = loud.to_dict()["stages"]
    assert set(stages) == {"detect", "landmarks"}
    assert summary_ms(merged([stages["landmarks"]]))["p50"] == pytest.approx(1.5, rel=1e-3)


def test_merging_subscribers_and_clamping():
    a, b = new_histogram(), new_histogram()
    record_us(a, 1000)
    record_us(b, 3000)
    record_us(b, 10**12)          # beyond the range: clamped to 60 s, not silently lost
    record_us(b, -5)              # clock oddity: clamped to 1 µs
    m = merged([a.encode(), b.encode()])
    assert m.get_total_count() == 4
    assert summary_ms(m)["max"] == pytest.approx(60_000, rel=1e-3)
    assert summary_ms(new_histogram()) == {"p50": None, "p90": None, "p99": None, "max": None}


def test_plan_runs_steady_for_every_count_and_scenarios_at_one():
    opts = bench.BenchOptions(subscribers=[1, 64], scenarios=list(bench.SCENARIOS), scenario_subscribers=16)
    assert bench.plan(opts) == [("steady", 1), ("steady", 64), ("steady", 16), ("stalled", 16),
                                ("steady", 16), ("churn", 16), ("steady", 16), ("queue", 16)]
    only = bench.BenchOptions(subscribers=[1, 16], scenarios=["steady"])
    assert bench.plan(only) == [("steady", 1), ("steady", 16)]
    no_baseline = bench.BenchOptions(subscribers=[1], scenarios=["stalled"], scenario_subscribers=4)
    assert bench.plan(no_baseline) == [("stalled", 4)]


def fake_config(scenario, n, p99, policy="latest"):
    pct = {"p50": 1.0, "p90": 2.0, "p99": p99, "max": p99 * 2}
    return {"scenario": scenario, "subscribers": n, "policy": policy, "e2e_ms": dict(pct),
            "transport_ms": {"p50": 0.1, "p90": 0.2, "p99": 0.3, "max": 0.5}, "fps": 59.9,
            "source_fps": 60.0, "drops": {"total": 3, "per_subscriber": [1, 2]}, "received": 100,
            "stages_ms": {"landmarks": {"p50": 1.2, "p99": 1.9}},
            "daemon": {"cpu_percent": 40.0, "rss_mb": 120.0}, "duration_s": 2.0, "errors": []}


def test_comparison_with_steady_and_table():
    configs = [fake_config("steady", 16, 4.0), fake_config("stalled", 16, 4.2),
               fake_config("steady", 16, 2.0), fake_config("queue", 16, 2.5, "queue"),
               fake_config("steady", 4, 2.0), fake_config("churn", 16, 9.0)]
    bench.add_comparisons(configs)
    assert "e2e_p99_vs_steady" not in configs[0]
    assert configs[1]["e2e_p99_vs_steady"] == pytest.approx(0.05)   # against the run just before it
    assert configs[3]["e2e_p99_vs_steady"] == pytest.approx(0.25)
    assert "e2e_p99_vs_steady" not in configs[5]                   # no baseline at the same N
    report = {"facemocap": "0.1.0", "commit": "abc", "date": "2026-01-01T00:00:00+00:00",
              "source": "synthetic", "paced": True, "machine": bench.machine_description(),
              "configurations": configs,
              "peers": {"video": "clip.mp4", "size": [640, 480], "results": {
                  "facemocap": {"available": True, "ms": {"p50": 2.0, "p90": 2.5, "p99": 3.0}, "frames": 10,
                                "face_frames": 10, "version": "0.1.0", "pinned": "cpu 1"},
                  "dlib-seed": {"available": False, "reason": "not installed: No module named 'dlib'"}}}}
    report["settle"] = {"reached": False, "waited_s": 180.0, "fps": 31.0}
    report["daemon_info"] = {"degraded": "landmark model unavailable"}
    table = bench.format_table(report)
    assert "had not reached its source rate after 180 s (31.0 fps)" in table
    assert "DEGRADED: landmark model unavailable" in table
    assert "stalled" in table and "+5%" in table and "+25%" in table
    assert "dlib-seed" in table and "not installed" in table
    assert "landmarks 1.20/1.90" in table
    json.dumps(report)    # the --json file is plain JSON
    report["requested_fps"], report["goals"] = 60.0, bench.evaluate_goals(report)
    md = bench.format_markdown(report)
    assert "| stalled | 16 | latest |" in md and "| +5% |" in md and "not measured: not installed" in md
    assert "| a stalled subscriber moves the others' p99 by < 10% (either way) | 0.05 | met |" in md


def test_cli_arguments_are_validated():
    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    bench.register(sub)
    a = p.parse_args(["bench", "--subscribers", "1,16,128", "--scenarios", "steady,stalled",
                      "--connect", "127.0.0.1:7000", "--json", "out.json"])
    opts = bench.options_from_args(a)
    assert opts.subscribers == [1, 16, 128] and opts.scenarios == ["steady", "stalled"]
    assert opts.connect == ("127.0.0.1", 7000)
    for bad in (["--subscribers", "0"], ["--subscribers", "a,b"], ["--scenarios", "nope"], ["--connect", "7000"]):
        with pytest.raises(SystemExit):
            p.parse_args(["bench", *bad])


def test_letterbox_fits_and_centres():
    img = np.full((512, 512, 3), 255, np.uint8)
    out = bench_peers.letterbox(img)
    assert out.shape == (480, 640, 3)
    assert out[:, :80].max() == 0 and out[:, -80:].max() == 0 and out[:, 80:560].min() == 255
    small = np.full((100, 200, 3), 7, np.uint8)
    out = bench_peers.letterbox(small)                  # never scaled up
    assert (out == 7).all(axis=2).sum() == 100 * 200


def test_time_per_frame_skips_warmup_and_reports_medians():
    frames = (np.zeros((4, 4, 3), np.uint8) for _ in range(bench_peers.WARMUP_FRAMES + 20))
    calls = []
    r = bench_peers.time_per_frame(lambda img, t: calls.append(t) or len(calls) % 2 == 0, frames)
    assert len(calls) == bench_peers.WARMUP_FRAMES + 20
    assert r["frames"] == 20 and r["face_frames"] == 10
    assert 0 <= r["ms"]["p50"] <= r["ms"]["p99"]


def test_missing_peer_environment_is_reported(tmp_path):
    out = bench.run_peers(str(tmp_path / "missing.mp4"), 5, str(tmp_path / "no-python"))
    for name in bench_peers.PEERS:
        assert out["results"][name]["available"] is False
        assert "no peers environment" in out["results"][name]["reason"]
    # our own pipeline is run, and a missing clip is a reason, not a traceback
    assert out["results"]["facemocap"]["available"] is False
    assert out["results"]["facemocap"]["reason"]


def test_goals_are_judged_from_the_figures_and_unmeasured_ones_say_so():
    configs = [fake_config("steady", 16, 11.0), fake_config("stalled", 16, 11.5)]
    configs[0]["transport_ms"]["p99"] = 1.4
    bench.add_comparisons(configs)
    report = {"configurations": configs, "peers": {"results": {
        "facemocap": {"available": True, "ms": {"p50": 2.0}, "degraded": None, "model": {"placeholder": False}},
        "mediapipe-facemesh": {"available": True, "ms": {"p50": 3.0}, "ratio_vs_facemocap": 1.5},
        "dlib-seed": {"available": True, "ms": {"p50": 12.0}, "ratio_vs_facemocap": 6.0}}}}
    verdict = {g["goal"].split(" (")[0]: g["met"] for g in bench.evaluate_goals(report)}
    assert verdict["tracked-frame processing <= 2.5 ms median"] is True
    assert verdict["faster than MediaPipe face mesh"] is True
    assert verdict[">= 8x the seed's dlib pipeline"] is False
    assert verdict["capture -> subscriber p99 <= 12 ms, 16 subscribers"] is True
    assert verdict["transport p99 <= 1 ms, 16 subscribers"] is False
    assert verdict["a stalled subscriber moves the others' p99 by < 10%"] is True     # +4.5%
    configs[1]["e2e_p99_vs_steady"] = -0.37       # "better" by 37%: noise, not a pass
    assert {g["goal"].split(" (")[0]: g["met"] for g in bench.evaluate_goals(report)}[
        "a stalled subscriber moves the others' p99 by < 10%"] is False
    assert verdict["128 subscribers without capture-rate loss"] is None               # not run
    assert verdict["RSS flat over a 10-minute soak"] is None
    # a placeholder model's speed is not our speed
    report["peers"]["results"]["facemocap"]["model"]["placeholder"] = True
    verdict = {g["goal"].split(" (")[0]: g["met"] for g in bench.evaluate_goals(report)}
    assert verdict["tracked-frame processing <= 2.5 ms median"] is None
    assert verdict["faster than MediaPipe face mesh"] is None


def test_waits_for_the_daemon_to_sustain_its_source_rate(monkeypatch):
    infos = iter([{"fps": 20.0}, {"fps": 58.0}, {"fps": 40.0}, {"fps": 58.0}, {"fps": 59.5}, {"fps": 10.0}])
    monkeypatch.setattr(bench, "daemon_info", lambda h, p: {**next(infos), "source": {"fps": 60.0}})
    monkeypatch.setattr(bench.time, "sleep", lambda s: None)
    out = bench.wait_for_source_rate("127.0.0.1", 1, timeout_s=60, daemon=None)
    assert out["reached"] is True and out["fps"] == 59.5          # two good readings in a row
    monkeypatch.setattr(bench, "daemon_info", lambda h, p: {"fps": 12.0, "source": {"fps": 60.0}})
    assert bench.wait_for_source_rate("127.0.0.1", 1, timeout_s=0.05, daemon=None)["reached"] is False
    monkeypatch.setattr(bench, "daemon_info", lambda h, p: None)  # nothing to judge by: do not wait
    assert bench.wait_for_source_rate("127.0.0.1", 1, timeout_s=60, daemon=None)["reached"] is None
