"""tools/judge.py: the summary the ship rules are read against, from the measurements' own outputs."""

import json

import pytest

from facemocap.tools import judge


def _clip(name, episodes, matched, false, hits):
    return {"clip": name, "move": [0, 0, 1.0], "episodes": episodes, "detected_events": matched + false,
            "matched": matched, "false_events": false, "events": [], "hits": hits}


def _retest(name, matched_mean, false_mean, found):
    return {"clip": name, "retest": {"moves": 10, "matched_mean": matched_mean, "matched_range": [0, 0],
                                     "false_mean": false_mean, "false_range": [0, 0], "episodes_found": found}}


def test_the_summary_adds_the_three_clips_and_keeps_d13_and_the_synthetic_faces_apart():
    events = [_clip("d3", 4, 3, 1, [0, 1, 2]), _retest("d3", 3.5, 1.0, {"wink_left@5": 1.0, "blink@210": 0.5}),
              _clip("d18", 2, 2, 0, [0, 1]), _retest("d18", 2.0, 0.1, {"blink@93": 1.0}),
              _clip("WDA_AlexandriaOcasioCortez_000", 10, 10, 0, list(range(10))),
              _retest("WDA_AlexandriaOcasioCortez_000", 9.5, 0.0, {"blink@25": 0.5}),
              _clip("d13", 4, 4, 2, [0, 1, 2, 3]), _retest("d13", 4.0, 2.3, {"blink@42": 1.0}),
              {"clip": "synthetic", "seed": 0, "true_eye_episodes": 5, "detected_events": 5, "matched": 5,
               "false_events": 0, "events": []},
              {"clip": "synthetic", "seed": 1, "true_eye_episodes": 5, "detected_events": 5, "matched": 4,
               "false_events": 1, "events": []},
              {"clip": "synthetic", "seeds": 2, "true_eye_episodes": 10, "matched": 9, "false_events": 1}]
    score = {"nme_mean": 0.07, "regions": {"eyes": 0.0468}, "gross": 1, "nme_mean_not_gross": 0.0716,
             "eyes_read_narrow": 0.157, "not_found": 0}
    video = {"measures": {"leftEyeWid": {"correlation": 0.9}, "rightEyeWid": {"correlation": 0.8}}}
    s = judge.summary({"events": events, "afw-val-gt": score, **{f"video-{c}": video for c in judge.VIDEO_CLIPS}})
    e = s["events"]
    assert e["clips_matched_a_run"] == 15.0 and e["clips_false_a_run"] == 1.1 and e["clips_episodes"] == 16
    assert e["d13_false_a_run"] == 2.3
    assert e["episodes_not_always_found"] == {"d3:blink@210": 0.5, "WDA_AlexandriaOcasioCortez_000:blink@25": 0.5}
    assert e["unmoved"]["WDA_AlexandriaOcasioCortez_000"] == "10 / 0 of 10"
    assert e["synthetic_seed0"] == "5 / 0 of 5" and e["synthetic_seeds"] == "9 / 1 of 10 (2 faces)"
    assert s["eye_correlations"]["mean"] == 0.85
    assert s["afw-val-gt"] == {"nme_mean": 7.0, "eyes_region": 4.68, "gross": 1, "mean_without_gross": 7.16,
                               "eyes_read_narrow": 15.7, "not_found": 0}
    assert "afw-detect" not in s and "renders-gt" not in s          # not measured: not in the table


def test_the_measurements_are_the_rules_and_unknown_ones_are_refused(tmp_path):
    names = list(judge.measurements(None, None, tmp_path, 10))
    assert names == ["events", "events-closure", *(f"video-{c}" for c in judge.VIDEO_CLIPS), "afw-val-gt", "afw-val-detect",
                     "afw-gt", "afw-detect", "renders-gt"]
    assert "renders-gt" not in judge.measurements(None, None, None, 10)
    if not judge.AFW.is_dir():
        pytest.skip(f"needs ../shared/data beside the repo (not at {judge.SHARED})")
    with pytest.raises(SystemExit, match="unknown measurement"):
        judge.main(["--out", str(tmp_path), "--only", "afw-everything"])
    with pytest.raises(SystemExit, match="not found"):
        judge.main(["--out", str(tmp_path), "--model", str(tmp_path / "nothing.onnx")])


def test_a_measurement_already_on_disk_is_not_run_again(tmp_path, monkeypatch):
    if not judge.AFW.is_dir():
        pytest.skip(f"needs ../shared/data beside the repo (not at {judge.SHARED})")
    kept = {"nme_mean": 0.5, "regions": {"eyes": 0.5}, "gross": 3, "nme_mean_not_gross": 0.4,
            "eyes_read_narrow": 0.1, "not_found": 2}
    (tmp_path / "afw-gt.json").write_text(json.dumps(kept))
    monkeypatch.setattr(judge, "_set", lambda *a: pytest.fail("measured again"))
    judge.main(["--out", str(tmp_path), "--only", "afw-gt", "--jobs", "1"])
    assert json.loads((tmp_path / "summary.json").read_text())["afw-gt"]["gross"] == 3


def test_feature_values_reach_both_event_measurements_and_a_mixed_out_is_refused(tmp_path, monkeypatch):
    jobs = judge.measurements("m.onnx", "none", None, 3, ("wink_min_s=0.3",))
    commands = []
    monkeypatch.setattr(judge.subprocess, "run", lambda cmd, **kw: commands.append(cmd) or type(
        "Run", (), {"returncode": 0, "stdout": '{"clip": "synthetic", "seed": 0}\n', "stderr": ""})())
    for name in ("events", "events-closure"):
        function, args = jobs[name]
        assert function(*args) == [{"clip": "synthetic", "seed": 0}]
    moves, closure = commands
    assert moves[moves.index("--feature") + 1] == "wink_min_s=0.3" and "--moves" in moves
    assert closure[closure.index("--closure-lead") + 1] == str(judge.CLOSURE_LEAD) and "--synthetic-only" in closure
    assert closure[closure.index("--feature") + 1] == "wink_min_s=0.3" and "--moves" not in closure
    s = judge.summary({"events-closure": [{"clip": "synthetic", "seed": 0, "true_eye_episodes": 6, "matched": 5,
                                           "false_events": 1, "events": []}]})
    assert s["events_closure"] == "5 / 1 of 6 (1 faces)"
    with pytest.raises(SystemExit):                                 # refused before anything runs
        judge.main(["--out", str(tmp_path / "typo"), "--feature", "wink_min=0.3"])
    assert not (tmp_path / "typo").exists()
    if not judge.AFW.is_dir():
        pytest.skip(f"needs ../shared/data beside the repo (not at {judge.SHARED})")
    (tmp_path / "pair.json").write_text(json.dumps({"model": None, "eye_model": None, "renders": None}))
    with pytest.raises(SystemExit, match="another --out"):
        judge.main(["--out", str(tmp_path), "--only", "afw-gt", "--feature", "wink_min_s=0.3"])
