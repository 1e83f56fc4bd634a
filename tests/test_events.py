"""Blink and wink events end to end: the matching rule, the demo's synthetic face, a labelled real clip."""

from __future__ import annotations

import json

import numpy as np
import pytest

from facemocap.server.measure import (
    CLIP_EVENTS, EVENT_MOVES, clip_events_report, match_events, matched_episodes, moved, retest_summary, synthetic_report,
)
from facemocap.server.pipeline import Pipeline, PipelineOptions


def test_an_event_matches_one_episode_of_its_kind_near_it():
    episodes = [("blink", 10, 12), ("wink_left", 40, 50)]
    assert match_events(episodes, [("blink", 7), ("wink_left", 53)]) == 2       # 3 frames of slack each side
    assert match_events(episodes, [("blink", 6), ("wink_left", 54)]) == 0       # 4 frames off
    assert match_events(episodes, [("wink_right", 11), ("blink", 45)]) == 0     # wrong kinds
    assert match_events(episodes, [("blink", 10), ("blink", 11)]) == 1          # one event per episode
    assert matched_episodes(episodes, [("wink_left", 45), ("blink", 99)]) == [1]


def test_a_move_shifts_and_scales_the_frame_and_the_first_move_is_none():
    image = np.random.default_rng(0).integers(0, 256, (40, 60, 3), dtype=np.uint8)
    assert EVENT_MOVES[0] == (0, 0, 1.0) and moved(image, *EVENT_MOVES[0]) is image
    right = moved(image, 1, 0, 1.0)
    assert np.array_equal(right[:, 1:], image[:, :-1]) and np.array_equal(right[:, 0], image[:, 0])   # border repeated
    down = moved(image, 0, 2, 1.0)
    assert np.array_equal(down[2:], image[:-2])
    dot = np.zeros((41, 61), np.uint8)
    dot[20, 50] = 255
    y, x = np.unravel_index(np.argmax(moved(dot, 0, 0, 0.9)), dot.shape)
    assert (y, x) == (20, 48)                     # 20 px right of the centre pixel (30) becomes 18


def test_the_retest_summary_counts_each_episode_over_the_moves():
    episodes = [("blink", 10, 12), ("wink_left", 40, 50)]
    reports = [{"matched": 2, "false_events": 0, "hits": [0, 1]}, {"matched": 1, "false_events": 1, "hits": [0]},
               {"matched": 1, "false_events": 2, "hits": [0]}, {"matched": 0, "false_events": 0, "hits": []}]
    s = retest_summary(episodes, reports)
    assert s["moves"] == 4 and s["matched_mean"] == 1.0 and s["matched_range"] == [0, 2]
    assert s["false_mean"] == 0.75 and s["false_range"] == [0, 2]
    assert s["episodes_found"] == {"blink@10": 0.75, "wink_left@40": 0.25}


@pytest.mark.slow
def test_the_demo_face_reports_every_blink_and_wink_and_nothing_else():
    # The daemon's default source as the quick start shows it (640x480, 30 fps, seed 0): 3 blinks and
    # 2 winks a loop. A renderer change once made the shipped model miss one of the winks unnoticed.
    from facemocap.synth import SyntheticFace
    face = SyntheticFace(width=640, height=480, fps=30, seed=0)
    report = synthetic_report(Pipeline(PipelineOptions(threads=1)), face, face.frames)
    assert report["true_eye_episodes"] == 5
    assert (report["matched"], report["false_events"]) == (5, 0), report["events"]


@pytest.mark.slow
@pytest.mark.shared
def test_every_blink_of_a_real_clip_is_reported_once(shared_data):
    # WDA: ten blinks labelled by eye (CLIP_EVENTS), a frontal face at 25 fps.
    name = "WDA_AlexandriaOcasioCortez_000"
    report = clip_events_report(Pipeline(PipelineOptions(threads=1)), shared_data / "videos" / f"{name}.mp4",
                                CLIP_EVENTS[name])
    assert (report["matched"], report["false_events"]) == (10, 0), report["events"]


def test_measurements_run_the_eye_model_they_are_given():
    """``measure --eye-model``: eye stages are judged with the product's own measurements."""
    import argparse
    from facemocap.server.landmarks import default_model_path
    from facemocap.server.measure import _pipeline
    default = _pipeline(argparse.Namespace(model=None, eye_model=None))
    off = _pipeline(argparse.Namespace(model=None, eye_model="none"))
    given = _pipeline(argparse.Namespace(model=None, eye_model=str(default_model_path("eyes.onnx"))), filter="none")
    assert default.model.eyes is not None and off.model.eyes is None
    assert given.model.eyes is not None and given.options.filter == "none" and given.options.threads == 1


def test_the_synthetic_faces_counted_must_be_one_or_more():
    from facemocap.server.measure import main
    with pytest.raises(SystemExit, match="1 or more"):
        main(["events", "--synthetic-seeds", "0"])


def test_synthetic_only_events_skip_the_clips_and_pass_the_squint_on(monkeypatch, capsys):
    """``events --synthetic-only --wink-squint S``: only synthetic faces, each with its open eye squinting in winks."""
    from facemocap.server import measure
    made = []

    class Face:                                     # no rendering: the report below stands in for the pipeline's
        def __init__(self, **kw):
            made.append(kw)
            self.frames = 1
    monkeypatch.setattr("facemocap.synth.SyntheticFace", Face)
    monkeypatch.setattr(measure, "_pipeline", lambda args: None)
    monkeypatch.setattr(measure, "synthetic_report", lambda p, f, n: {"true_eye_episodes": 5, "detected_events": 5,
                                                                       "matched": 4, "false_events": 1, "events": []})
    monkeypatch.setattr(measure, "clip_events_report", lambda *a, **k: pytest.fail("a clip was measured"))
    measure.main(["events", "--synthetic-only", "--synthetic-seeds", "2", "--wink-squint", "0.5"])
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [m["wink_squint"] for m in made] == [0.5, 0.5] and [m["seed"] for m in made] == [0, 1]
    assert rows[-1] == {"clip": "synthetic", "seeds": 2, "true_eye_episodes": 10, "matched": 8, "false_events": 2}
    assert all(r["wink_squint"] == 0.5 for r in rows[:2])


def _synthetic_faces_recorded(monkeypatch):
    """``measure events``' synthetic faces without rendering: each face's arguments and each pipeline are kept, and
    every face reports 6 of 6 matched."""
    from facemocap.server import measure
    made, pipelines = [], []

    class Face:
        def __init__(self, **kw):
            made.append(kw)
            self.frames = 1
    monkeypatch.setattr("facemocap.synth.SyntheticFace", Face)
    real = measure._pipeline
    monkeypatch.setattr(measure, "_pipeline", lambda args: pipelines.append(real(args)) or pipelines[-1])
    monkeypatch.setattr(measure, "synthetic_report", lambda p, f, n: {"true_eye_episodes": 6, "detected_events": 6,
                                                                       "matched": 6, "false_events": 0, "events": []})
    return measure, made, pipelines


def test_events_pass_the_wink_into_a_closure_and_yes_no_feature_options_on(monkeypatch, capsys):
    """``events --wink-reopen R --feature blink_after_wink=true``: each synthetic face gets the wink that runs into a
    long closure (docs/capture.md (14)), and the pipeline the option; a yes/no option takes true or false only."""
    measure, made, pipelines = _synthetic_faces_recorded(monkeypatch)
    measure.main(["--eye-model", "none", "events", "--synthetic-only", "--wink-reopen", "0.5",
                  "--feature", "blink_after_wink=true"])
    row = json.loads(capsys.readouterr().out.splitlines()[0])
    assert made[0]["wink_reopen"] == 0.5 and made[0]["closure_lead"] is None and row["wink_reopen"] == 0.5
    assert pipelines[0].options.features.blink_after_wink is True
    from facemocap.server.measure import _feature_option
    assert _feature_option("blink_after_wink=False") == ("blink_after_wink", False)
    with pytest.raises(SystemExit):
        measure.main(["events", "--synthetic-only", "--feature", "blink_after_wink=maybe"])
    assert "true or false" in capsys.readouterr().err


def test_events_pass_the_long_closure_and_feature_options_on(monkeypatch, capsys):
    """``events --closure-lead L --feature wink_min_s=0.3``: each synthetic face gets the long closure, and the pipeline
    the feature value; a name that is not a numeric FeatureOptions field is refused before anything runs."""
    measure, made, pipelines = _synthetic_faces_recorded(monkeypatch)
    measure.main(["--eye-model", "none", "events", "--synthetic-only", "--closure-lead", "0.2",
                  "--feature", "wink_min_s=0.3", "--feature", "wink_margin=0.2"])
    row = json.loads(capsys.readouterr().out.splitlines()[0])
    assert made[0]["closure_lead"] == 0.2 and row["closure_lead"] == 0.2
    features = pipelines[0].options.features
    assert (features.wink_min_s, features.wink_margin, features.close_at) == (0.3, 0.2, 0.6)   # the rest: defaults
    from facemocap.server.measure import _feature_option
    assert _feature_option("history=120") == ("history", 120) and type(_feature_option("history=120")[1]) is int
    for bad in ("wink_min=0.3", "wink_min_s", "wink_min_s=soon", "history=1.5"):
        with pytest.raises(SystemExit):
            measure.main(["events", "--synthetic-only", "--feature", bad])
    assert "wink_min_s" in capsys.readouterr().err


def test_replay_scores_recorded_readings_against_their_episodes(tmp_path, capsys):
    from facemocap.server import measure
    # eyeBlink per frame at 30 fps: open, then the left eye shut 6 frames (0.2 s) with the right open
    readings = [[i / 30, 1.0 if 10 <= i < 16 else 0.0, 0.0, False, False] for i in range(30)]
    face = {"seed": 0, "fps": 30, "episode_frames": [["wink_left", 10, 15]], "readings": readings}
    path = tmp_path / "r.jsonl"
    path.write_text(json.dumps(face) + "\n")
    measure.main(["replay", str(path), "--feature", "wink_min_s=0.12"])
    measure.main(["replay", str(path), "--feature", "wink_min_s=0.3"])
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert rows[0]["events"] == ["wink_left@14"] and rows[1] == {"faces": "all", "true_eye_episodes": 1, "matched": 1,
                                                                 "false_events": 0}
    assert rows[2]["events"] == [] and rows[3]["matched"] == 0           # held 0.2 s: under a 0.3 s wink
