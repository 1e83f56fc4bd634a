"""The renderer: shapes, determinism, and labels landing on the features they name."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from facemocap.synth import Expression, FaceParams, render, sample_face


def test_render_shapes_and_types():
    rng = np.random.default_rng(0)
    img, pts, info = render(sample_face(rng), width=160, height=120, face_px=70, rng=rng)
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    assert pts.shape == (68, 2) and pts.dtype == np.float32
    for key in ("yaw", "pitch", "roll", "eye_open_left", "eye_open_right", "jaw_open", "smile", "brow"):
        assert key in info


def test_same_params_same_image():
    p = sample_face(np.random.default_rng(3))
    a = render(p, rng=np.random.default_rng(9))
    b = render(p, rng=np.random.default_rng(9))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_face_px_and_center_place_the_box():
    p = sample_face(np.random.default_rng(5))
    _, pts, _ = render(p, width=200, height=150, face_px=64, center=(80, 70))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    assert hi[0] - lo[0] == pytest.approx(64, abs=0.01)
    assert (lo + hi) / 2 == pytest.approx(np.array([80, 70]), abs=0.01)


def test_closed_eye_lids_coincide_and_open_eye_lids_do_not():
    closed = FaceParams(expression=Expression(eye_open_left=0.0, eye_open_right=1.0))
    _, pts, _ = render(closed)
    np.testing.assert_allclose(pts[37], pts[41], atol=1e-3)
    np.testing.assert_allclose(pts[38], pts[40], atol=1e-3)
    assert np.linalg.norm(pts[43] - pts[47]) > 2.0


def test_open_jaw_separates_inner_lips():
    _, shut, _ = render(FaceParams())
    _, open_, _ = render(FaceParams(expression=Expression(jaw_open=1.0)))
    assert np.linalg.norm(shut[62] - shut[66]) < 0.05
    assert np.linalg.norm(open_[62] - open_[66]) > 8.0
