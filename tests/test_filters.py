import numpy as np
import pytest

from facemocap.server.filters import DEFAULT_FILTER, OneEuro, SeedKalman, make_filter
from facemocap.server.measure import filter_scores


def test_seed_kalman_is_per_coordinate_with_the_seeds_gain_then_a_5_frame_mean():
    f = SeedKalman()
    out = [f(np.array([[0.0, 0.0]] * 68), t / 30) for t in range(200)]   # settle the covariance
    assert np.allclose(out[-1], 0)
    # steady state of P = (P + Q) R / (P + Q + R) with Q = 1, R = 10, and its gain
    p = (-1 + np.sqrt(1 + 4 * 10)) / 2
    k = (p + 1) / (p + 1 + 10)
    x = f(np.full((68, 2), 10.0), 200 / 30)
    assert x[0, 0] == pytest.approx(10 * k / 5, rel=1e-3)   # one step of the filter, averaged with 4 zeros


def test_filters_reduce_jitter_on_a_still_face_and_reset_forgets():
    rng = np.random.default_rng(1)
    base = np.tile([[300.0, 200.0]], (68, 1)) + rng.uniform(-60, 60, (68, 2))
    base[36], base[45] = [250, 200], [350, 200]
    for f in (SeedKalman(), OneEuro(), make_filter()):
        out = np.array([f(base + rng.normal(0, 1.0, base.shape), i / 30) for i in range(300)])[60:]
        assert np.sqrt(np.mean((out - base) ** 2)) < 0.5          # from 1.0 px in
        f.reset()
        np.testing.assert_allclose(f(base + 50, 11.0), base + 50)  # no memory of the old face


def test_one_euro_lags_far_less_than_the_seed_at_equal_or_better_jitter():
    seed = filter_scores("kalman", {})
    ours = filter_scores(DEFAULT_FILTER, {})
    assert ours["jitter_px"] <= seed["jitter_px"]
    assert ours["lag_ms"] < seed["lag_ms"] / 3


def test_one_euro_is_scale_free_by_default():
    rng = np.random.default_rng(2)
    face = rng.uniform(-1, 1, (68, 2))
    face[36], face[45] = [-0.5, 0], [0.5, 0]
    runs = []
    for scale in (100.0, 300.0):
        f = OneEuro()
        noise = np.random.default_rng(3)
        out = [f(face * scale + [i * 0.01 * scale, 0] + noise.normal(0, 0.01 * scale, face.shape), i / 30)
               for i in range(120)]
        runs.append(np.array(out) / scale)
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-9)


def test_make_filter_validates():
    assert make_filter("one_euro", beta=0.1).options.beta == 0.1
    assert make_filter("kalman", r=5.0).options.r == 5.0
    with pytest.raises(ValueError, match="unknown filter"):
        make_filter("magic")
    with pytest.raises(ValueError, match="unknown one_euro parameters"):
        make_filter("one_euro", q=1)
