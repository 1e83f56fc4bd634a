"""`facemocap eval` end to end on a few real AFW faces (shared data), with the labelled placeholder model.

The placeholder keeps this about the evaluation path (product still-image path -> scorer -> report),
not about the shipped model's accuracy, which docs/model.md reports from the full run.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from facemocap.cli import main
from facemocap.server.placeholder import write_placeholder_model
from facemocap.tools.evaluate import evaluate_set, read_set

pytest.importorskip("onnx", reason="writing the placeholder model needs onnx (test extra)")


@pytest.fixture()
def small_set(shared_data, tmp_path):
    afw = shared_data / "faces-afw"
    rows = [json.loads(line) for line in (afw / "annotations.jsonl").read_text().splitlines()[:4]]
    for r in rows:   # the subset points at the shared images; nothing is copied
        r["image"] = str(afw / r["image"])
    (tmp_path / "annotations.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return tmp_path


@pytest.fixture()
def placeholder(tmp_path):
    return write_placeholder_model(tmp_path / "placeholder.onnx")


def test_gt_boxes_score_every_face(small_set, placeholder):
    score, details = evaluate_set(small_set, "gt", placeholder)
    assert score.faces == 4 and score.not_found == 0
    assert 0 < score.nme_mean < 0.5 and np.isfinite(list(score.regions.values())).all()
    assert [d["id"] for d in details] == [r["id"] for r in read_set(small_set)]


def test_detect_mode_runs_the_detector(small_set, placeholder, capsys, tmp_path):
    plot = tmp_path / "ced.png"
    assert main(["eval", str(small_set), "--box-mode", "detect", "--model", str(placeholder),
                 "--json", "--plot", str(plot)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["faces"] == 4 and out["box_mode"] == "detect"
    assert set(out["regions"]) == {"jaw", "brows", "nose", "eyes", "mouth"}
    assert plot.stat().st_size > 0


def test_eval_video_compares_with_the_peer(shared_data, placeholder, capsys):
    videos = shared_data / "videos"
    assert main(["eval-video", str(videos / "d3.mp4"), "--reference", str(videos / "dlib-reference" / "d3.jsonl"),
                 "--model", str(placeholder), "--max-frames", "6", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["frames"] == 6 and out["peer_found"] == 6
    assert set(out["measures"]) == {"leftEyeWid", "rightEyeWid", "mouthWid", "mouthLen"}


def test_gt_boxes_can_be_grown_and_only_gt_boxes(small_set, placeholder, capsys):
    assert main(["eval", str(small_set), "--box-mode", "gt", "--box-scale", "1.6", "--model", str(placeholder),
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["box_scale"] == 1.6 and out["faces"] == 4 and out["size_ratio_median"] > 0
    assert main(["eval", str(small_set), "--box-mode", "detect", "--box-scale", "1.6", "--model", str(placeholder)]) == 2
    assert "box_scale is for gt boxes" in capsys.readouterr().err


def test_eval_can_score_one_half(shared_data, placeholder, capsys):
    afw = shared_data / "faces-afw"
    halves = {}
    for half in ("val", "test"):
        assert main(["eval", str(afw), "--box-mode", "gt", "--half", half, "--model", str(placeholder),
                     "--json", "--per-face"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["half"] == half
        halves[half] = {d["id"] for d in out["faces_detail"]}
    assert halves["val"].isdisjoint(halves["test"])
    assert halves["val"] | halves["test"] == {r["id"] for r in read_set(afw)}
