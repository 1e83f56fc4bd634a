"""Per-frame cost of the stages after the landmarks: filtering, head pose, expression features.

Benchmarks, not timed tests: ``make bench`` times them (compare runs with ``--benchmark-compare``);
``make test`` runs each once with ``--benchmark-disable`` so they cannot rot. Each also checks its
output, so a benchmark of a broken stage fails instead of timing nonsense.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from facemocap.server.features import FeatureExtractor, openvhead_measures
from facemocap.server.filters import FILTERS, make_filter
from facemocap.server.pose import PoseEstimator, seed_pose

IMAGE_SIZE = (640, 480)


def test_bench_openvhead_measures(benchmark, next_points):
    values = benchmark(lambda: openvhead_measures(next_points()))
    assert set(values) == {"leftEyeWid", "rightEyeWid", "mouthWid", "mouthLen"}
    assert all(math.isfinite(v) for v in values.values())


def test_bench_feature_extractor(benchmark, next_points):
    """Every feature of a tracked frame, with the automatic neutral and blink/wink state."""
    fx = FeatureExtractor()
    for _ in range(30):                         # past the automatic neutral's warm-up
        fx.update(next_points())
    result = benchmark(lambda: fx.update(next_points()))
    assert {"jawOpen", "eyeBlinkLeft", "eyeBlinkRight", "browInnerUp"} <= set(result.values)
    assert all(0.0 <= result.values[k] <= 1.0 for k in ("jawOpen", "eyeBlinkLeft", "eyeBlinkRight"))


def test_bench_pose_tracked(benchmark, next_points):
    """The default pose of a tracked face: LM refinement from the previous frame's pose."""
    est = PoseEstimator()
    est.estimate(next_points(), IMAGE_SIZE)
    pose = benchmark(lambda: est.estimate(next_points(), IMAGE_SIZE))
    assert pose.translation[2] > 0 and math.isfinite(pose.reprojection_error)


def test_bench_pose_seed_six_points(benchmark, next_points):
    """The seed's six-point pose model (kept for the Unity bridge), solved by SQPnP."""
    rvec, tvec = benchmark(lambda: seed_pose(next_points(), IMAGE_SIZE))
    assert rvec.size == 3 and tvec.size == 3


@pytest.mark.parametrize("name", sorted(FILTERS))
def test_bench_filter(benchmark, name, next_points):
    """One frame of 68 points through each landmark filter (the daemon runs one per tracked face)."""
    smooth = make_filter(name)
    clock = iter(np.arange(0.0, 1e6, 1 / 60))
    for _ in range(10):
        smooth(next_points(), next(clock))
    out = benchmark(lambda: smooth(next_points(), next(clock)))
    assert out.shape == (68, 2) and np.isfinite(out).all()
