"""tools/looks.py: the inside of open mouths, read from a set's labels and images."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from facemocap.server.features import raw_measures
from facemocap.server.placeholder import mean_face_crop
from facemocap.tools import looks


def _open_face(gap: float = 0.15) -> np.ndarray:
    """The mean face at 200 px between the outer eye corners, its lower lip points moved down to open the mouth."""
    p = mean_face_crop().astype(np.float64)
    p = (p - p.mean(axis=0)) * 200.0 / np.hypot(*(p[45] - p[36])) + [320.0, 300.0]
    drop = gap * 200.0 - np.hypot(*(p[62] - p[66]))
    p[[56, 57, 58, 65, 66, 67], 1] += drop
    p[[55, 59], 1] += drop / 2
    return p


def _write_set(tmp_path, inside_gray: int) -> None:
    p = _open_face()
    img = np.full((600, 640), 170, np.uint8)                                      # skin
    cv2.fillPoly(img, [np.round(p[48:60]).astype(np.int32)], 120)                  # lips
    cv2.fillPoly(img, [np.round(p[60:68]).astype(np.int32)], inside_gray)          # teeth or cavity
    cv2.imwrite(str(tmp_path / "face.png"), img)
    row = {"id": "a", "image": "face.png", "points": p.tolist(), "box": [*p.min(0), *p.max(0)]}
    (tmp_path / "annotations.jsonl").write_text(json.dumps(row) + "\n")


def test_the_test_faces_mouth_is_open_as_asked_in_outer_eye_corner_distances():
    assert raw_measures(_open_face(0.2))["gap"] == pytest.approx(0.2)


@pytest.mark.parametrize("inside, ratio, dark", [(20, 20 / 120, 1.0), (220, 220 / 120, 0.0)])
def test_a_dark_cavity_and_bright_teeth_read_apart(tmp_path, inside, ratio, dark):
    _write_set(tmp_path, inside)
    r = looks.open_mouths(tmp_path)
    assert r["open_mouths"] == 1
    assert r["inside_over_lips"]["median"] == pytest.approx(ratio, abs=0.01)
    assert r["dark_share"]["median"] == pytest.approx(dark, abs=0.05)


def test_closed_and_turned_mouths_are_left_out(tmp_path):
    p = _open_face(0.02)                                                          # barely parted
    q = _open_face()
    q[27:36, 0] += 60.0                                                           # the nose well off centre: turned
    img = np.full((600, 640), 170, np.uint8)
    cv2.imwrite(str(tmp_path / "face.png"), img)
    rows = [{"id": i, "image": "face.png", "points": pts.tolist()} for i, pts in (("a", p), ("b", q))]
    (tmp_path / "annotations.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert looks.open_mouths(tmp_path)["open_mouths"] == 0


def test_a_missing_set_is_reported_not_raised(tmp_path, capsys):
    assert looks.main([str(tmp_path / "nowhere")]) == 2
    assert "annotations.jsonl not found" in capsys.readouterr().err
