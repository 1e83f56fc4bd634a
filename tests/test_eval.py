"""The landmark scorer (NME, failure rate, AUC, regions, not-found faces, plot) on known answers."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from facemocap.cli import main
from facemocap.tools.evaluate import (GROSS_NME, NOT_FOUND_NME, REGIONS, auc, half_of, head_turn, mirrored, plot_ced, read_set,
                                      score, shape_components, systematic_offsets)


def face(rng: np.random.Generator) -> np.ndarray:
    pts = rng.uniform(100, 200, (68, 2))
    pts[36] = (120.0, 150.0)
    pts[45] = (180.0, 150.0)   # outer-eye-corner distance 60 px
    return pts


def test_perfect_prediction_scores_zero():
    rng = np.random.default_rng(0)
    gts = [face(rng) for _ in range(5)]
    s = score([g.copy() for g in gts], gts)
    assert s.nme_mean == 0 and s.nme_median == 0 and s.failure_rate == 0
    assert s.auc == pytest.approx(1.0, abs=1e-3)
    assert all(v == 0 for v in s.regions.values())


def test_shift_gives_error_over_eye_corner_distance():
    rng = np.random.default_rng(1)
    gt = face(rng)
    s = score([gt + [3.0, 4.0]], [gt])          # 5 px off everywhere, eye corners 60 px apart
    assert s.nme_mean == pytest.approx(5 / 60)
    assert s.failure_rate == 1.0                # 8.3% > 8%


def test_not_found_faces_count_as_half():
    rng = np.random.default_rng(2)
    gts = [face(rng) for _ in range(4)]
    s = score([gts[0], None, gts[2], None], gts)
    assert s.not_found == 2
    assert s.nme_mean == pytest.approx(2 * NOT_FOUND_NME / 4)
    assert s.failure_rate == 0.5
    assert s.regions["jaw"] == 0                # regions average only the faces found


def test_regions_separate_errors():
    rng = np.random.default_rng(3)
    gt = face(rng)
    pred = gt.copy()
    pred[list(REGIONS["mouth"])] += [6.0, 0.0]
    s = score([pred], [gt])
    assert s.regions["mouth"] == pytest.approx(0.1)
    assert s.regions["jaw"] == s.regions["eyes"] == s.regions["brows"] == s.regions["nose"] == 0
    assert s.nme_mean == pytest.approx(0.1 * 20 / 68)


def rotated_face(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A face at a random roll and size, with its own eye-corner axes (x, y) as rows."""
    pts = face(rng) - 150.0
    a, k = rng.uniform(-1.2, 1.2), rng.uniform(0.5, 2.0)   # wide rolls: image axes would not do
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return pts @ rot.T * k + 300.0, rot.T * k      # eye-corner distance 60 k px, axes rotated by a


def test_systematic_offsets_finds_a_shared_offset_in_each_faces_frame():
    rng = np.random.default_rng(7)
    gts, preds = [], []
    for _ in range(40):
        gt, axes = rotated_face(rng)
        err = rng.normal(0, 0.01 * 60, (68, 2))      # scatter: 1% of the eye-corner distance a axis
        err[8] += [0.0, 0.05 * 60]                      # the chin 5% lower on every face, in its own frame
        preds.append(gt + err @ axes)
        gts.append(gt)
    s = score(preds, gts)
    off = np.array(s.mean_offsets)
    assert off[8] == pytest.approx([0.0, 0.05], abs=0.005)
    assert np.abs(np.delete(off, 8, axis=0)).max() < 0.006
    assert s.regions["jaw"] > 0.0135                 # the chin's 5% spread over the 17 jaw points ...
    assert s.offset_free["jaw"] < 0.0135             # ... gone once the shared offset is removed
    assert s.offset_free["eyes"] == pytest.approx(s.regions["eyes"], rel=0.1)


def test_systematic_offsets_leave_pure_scatter_alone():
    rng = np.random.default_rng(8)
    gts = [rotated_face(rng)[0] for _ in range(8)]
    preds = [g + rng.normal(0, 2.0, g.shape) for g in gts]
    s = score(preds, gts)
    # Leave-one-out: no gain from pure scatter (subtracting a mean that held the face itself
    # would shrink it by about sqrt(1 - 1/8), 6.5%).
    assert s.nme_mean * 0.99 <= s.offset_free["all"] <= s.nme_mean * 1.15
    off, rest = systematic_offsets(preds[:1], gts[:1])                  # one face: nothing to compare with
    assert np.isnan(off).all() and np.isnan(rest["all"])


def turned_face(rng: np.random.Generator, turn: float) -> np.ndarray:
    gt = face(rng)
    gt[30] = (150.0 + turn * 60, 175.0)          # nose tip ``turn`` eye-corner distances off the midpoint
    return gt


def test_head_turn_is_the_nose_tips_offset_and_mirroring_flips_it():
    rng = np.random.default_rng(9)
    assert head_turn(turned_face(rng, 0.0)) == pytest.approx(0.0)
    gt = turned_face(rng, 0.3)
    assert head_turn(gt) == pytest.approx(0.3)
    assert head_turn(mirrored(gt)) == pytest.approx(-0.3)
    np.testing.assert_allclose(mirrored(mirrored(gt)), gt)
    np.testing.assert_allclose(mirrored(gt)[36], gt[45] * [-1, 1])     # the corners swap sides and names


def test_offsets_by_head_turn_add_up_left_and_right_turns():
    """The nose read 6% too frontal on every turned face, half of them turned each way: one shared
    offset once each face is mirrored to point the same way (in image axes the two would cancel)."""
    rng = np.random.default_rng(10)
    gts, preds = [], []
    for i in range(40):
        turn = [0.0, 0.05, 0.15, 0.4][i % 4] * (1 if i % 8 < 4 else -1)
        gt = turned_face(rng, turn)
        pred = gt + rng.normal(0, 0.005 * 60, gt.shape)
        if abs(turn) >= 0.25:
            pred[27:36, 0] -= np.sign(turn) * 0.06 * 60
        gts.append(gt)
        preds.append(pred)
    preds[1] = None                                          # a frontal face not found
    b = score(preds, gts).by_turn
    assert [b[k]["faces"] for k in ("frontal", "half", "turned")] == [20, 10, 10]
    assert b["frontal"]["not_found"] == 1 and b["turned"]["not_found"] == 0
    assert b["turned"]["nme_mean"] > 0.006 + b["half"]["nme_mean"]         # the nose: 9 of 68 points 6% off
    assert b["turned"]["offset_free"] < b["half"]["nme_mean"] * 1.2         # ... is a shared offset
    assert b["half"]["offset_free"] == pytest.approx(b["half"]["nme_mean"], rel=0.15)
    nose = np.array(b["turned"]["mean_offsets"])[27:36, 0]               # towards frontal: -6% on every nose point
    assert np.all(np.abs(nose + 0.06) < 0.01) and np.abs(np.array(b["turned"]["mean_offsets"])[:27]).max() < 0.01
    assert np.abs(np.array(b["half"]["mean_offsets"])).max() < 0.01


def test_auc_is_share_of_the_curve_under_the_limit():
    assert auc(np.full(10, 0.04)) == pytest.approx(0.5, abs=2e-3)
    assert auc(np.array([0.0, 0.5])) == pytest.approx(0.5, abs=2e-3)
    assert auc(np.full(3, 0.2)) == 0.0


def test_score_rejects_mismatched_inputs():
    with pytest.raises(ValueError):
        score([None], [])
    gt = np.zeros((68, 2))
    with pytest.raises(ValueError, match="eye corners"):
        score([gt], [gt])


def test_plot_writes_a_png(tmp_path):
    out = tmp_path / "ced.png"
    plot_ced({"a": [0.01, 0.03, 0.05], "b": [0.1, 0.2]}, out, size=(320, 240))
    img = cv2.imread(str(out))
    assert img.shape == (240, 320, 3)
    assert (img != 255).any()


def test_read_set_checks_shapes(tmp_path):
    (tmp_path / "annotations.jsonl").write_text(json.dumps({"id": "x", "image": "x.jpg", "points": [[0, 0]] * 5}) + "\n")
    with pytest.raises(ValueError, match="68"):
        read_set(tmp_path)


def test_eval_command_reports_a_missing_set(tmp_path, capsys):
    assert main(["eval", str(tmp_path / "nope")]) == 2
    assert "annotations.jsonl" in capsys.readouterr().err


def test_closed_vs_open_separation_auc():
    from facemocap.tools.evaluate import _separation
    peer = np.array([0.15] * 20 + [0.01] * 5)                 # five frames the peer calls closed
    assert _separation(peer * 2 + 1, peer)["closed_vs_open_auc"] == 1.0      # ours follows it
    assert _separation(-peer, peer)["closed_vs_open_auc"] == 0.0             # ours inverted
    assert _separation(np.full(25, 0.3), peer)["closed_vs_open_auc"] == 0.5  # ours flat: chance
    assert _separation(peer, peer)["peer_closed_frames"] == 5


def test_size_ratio_counts_faces_read_too_large():
    rng = np.random.default_rng(3)
    gts = [face(rng) for _ in range(4)]
    centre = [g.mean(axis=0) for g in gts]
    grown = [1.0, 1.1, 1.2, 1.3]     # read 1.2 and 1.3 times their size: 2 of the 3 found over 1.15
    preds = [c + (g - c) * f for g, c, f in zip(gts, centre, grown)]
    preds[0] = None
    s = score(preds, gts)
    assert s.too_large == pytest.approx(2 / 3)
    assert s.size_ratio_median == pytest.approx(1.2)


def test_gross_misses_are_counted_and_left_out_of_their_own_mean():
    rng = np.random.default_rng(4)
    gts = [face(rng) for _ in range(5)]
    shifts = [0.0, 3.0, 6.0, 30.0]              # px, eye corners 60 px apart: 0, 5, 10 and 50 %
    preds = [g + [d, 0.0] for g, d in zip(gts, shifts)] + [None]
    s = score(preds, gts)
    assert GROSS_NME == 0.25
    assert s.gross == 2                          # the face 50 % off and the one not found
    assert s.nme_mean_not_gross == pytest.approx((0 + 0.05 + 0.10) / 3)
    assert s.nme_mean == pytest.approx((0 + 0.05 + 0.10 + 0.50 + NOT_FOUND_NME) / 5)


def test_open_eyes_read_narrow_are_counted():
    from facemocap.server.features import raw_measures
    from facemocap.tools.evaluate import EYE_NARROW, EYE_OPEN
    rng = np.random.default_rng(5)
    gts = [face(rng) for _ in range(3)]
    for g in gts:                               # both eyes open: lids 6 px apart over 60 px of corners
        for upper, lower in ((37, 41), (38, 40), (43, 47), (44, 46)):
            g[upper], g[lower] = (g[upper, 0], g[36, 1] - 3.0), (g[upper, 0], g[36, 1] + 3.0)
    gts[2][[43, 44, 47, 46], 1] = gts[2][36, 1]  # the third face's left eye labelled shut: not counted
    preds = [g.copy() for g in gts]
    for upper, lower in ((43, 47), (44, 46)):    # the first face's left eye read at a third of its opening
        preds[0][upper, 1], preds[0][lower, 1] = gts[0][36, 1] - 1.0, gts[0][36, 1] + 1.0
    preds[1][[37, 38], 1] -= 0.5                 # the second face's right eye read a little wider
    assert raw_measures(gts[0])["openL"] >= EYE_OPEN > raw_measures(gts[2])["openL"]
    s = score(preds + [None], gts + [face(rng)])   # a face not found has no eyes to count
    assert s.eyes_open == 5
    assert s.eyes_read_narrow == pytest.approx(1 / 5) and 1 / 3 < EYE_NARROW
    assert s.eye_opening_ratio == pytest.approx(1.0)       # median of 1/3, 1, 1, 1.083, 1


def test_scaled_box_grows_about_its_centre():
    from facemocap.tools.evaluate import scaled_box
    assert scaled_box((10, 20, 30, 60), 1.5) == (5.0, 10.0, 35.0, 70.0)


def test_halves_split_a_set_in_two_fixed_disjoint_halves():
    rows = [{"id": f"face_{i:04d}", "image": f"{i}.jpg"} for i in range(101)]
    val, test = half_of(rows, "val"), half_of(rows, "test")
    assert len(val) == 51 and len(test) == 50
    assert {r["id"] for r in val}.isdisjoint(r["id"] for r in test)
    assert [r["id"] for r in val] == sorted(r["id"] for r in val)          # the set's own order is kept
    assert val != rows[:51] and val != rows[::2]                            # ... but not chosen by it
    # the same faces in another file order split the same way (the split hashes ids, not places)
    assert {r["id"] for r in half_of(rows[::-1], "val")} == {r["id"] for r in val}
    with pytest.raises(ValueError, match="half must be"):
        half_of(rows, "train")
    with pytest.raises(ValueError, match="distinct face ids"):
        half_of(rows + rows[:1], "val")


def test_shape_components_say_how_much_of_each_way_of_varying_is_read():
    rng = np.random.default_rng(3)
    base = rng.uniform(0, 100, (68, 2))
    d1, d2 = rng.normal(0, 1, (2, 68, 2))
    a, b = rng.normal(0, 6, 200), rng.normal(0, 3, 200)           # d1 varies most, then d2

    def posed(shape):                                             # anywhere in the image: pose must drop out
        t = rng.uniform(-np.pi, np.pi)
        r = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
        return rng.uniform(0.5, 2.0) * shape @ r.T + rng.uniform(0, 500, 2)

    gts = [posed(base + a[i] * d1 + b[i] * d2) for i in range(200)]
    perfect = shape_components(gts, gts, n=2)
    assert [round(c["slope"], 3) for c in perfect] == [1.0, 1.0] and perfect[0]["error_share"] == 0.0
    assert perfect[0]["variance"] > perfect[1]["variance"] > 0.1
    half = shape_components([posed(base + a[i] * d1 + 0.5 * b[i] * d2) for i in range(200)], gts, n=2)
    assert abs(half[0]["slope"] - 1.0) < 0.05 and abs(half[1]["slope"] - 0.5) < 0.05
    assert half[1]["error_share"] > 0.9                           # the error is all along what is half read
    mean_only = shape_components([posed(base) for _ in range(200)], gts, n=2)
    assert all(abs(c["slope"]) < 0.05 for c in mean_only)
    assert shape_components(gts[:5], gts[:5]) == []               # too few faces for eight components
    assert len(score(gts[:20], gts[:20]).components) == 8         # every score carries them
