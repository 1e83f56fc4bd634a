"""Per-frame cost of the capture pipeline at 640x480: detection, landmark inference, a whole tracked
frame, and a cascade-only (degraded) frame. Benchmarks, not timed tests (``make bench``).

The input is one frame of the synthetic face (deterministic, no ../shared needed). Benchmarks of the
landmark model need the packaged model (facemocap/models/landmarks.onnx) and skip without it: timing
the placeholder would say nothing about inference. Per-stage median and p99 over a real clip on one
core: ``python -m facemocap.server.measure pipeline`` (docs/capture.md).
"""

from __future__ import annotations

import numpy as np
import pytest

from facemocap.server.detect import CascadeDetector
from facemocap.server.landmarks import LandmarkModel, ModelUnavailable
from facemocap.server.pipeline import Pipeline, PipelineOptions


@pytest.fixture(scope="module")
def synthetic_frame():
    from facemocap.synth import SyntheticFace
    image, truth = SyntheticFace(width=640, height=480, fps=30, seed=0).frame(0)
    return image, truth


@pytest.fixture(scope="module")
def model():
    try:
        return LandmarkModel.load(threads=1)
    except ModelUnavailable as e:
        pytest.skip(f"no trained landmark model: {e.reason}")


def test_bench_detect_640x480(benchmark, synthetic_frame):
    """The cascade, as run when there is no track (equalised gray, downscaled to 320 wide)."""
    image, _ = synthetic_frame
    detector = CascadeDetector()
    found = benchmark(lambda: detector.detect(image))
    assert isinstance(found, list)


def test_bench_landmarks_predict(benchmark, model, synthetic_frame):
    """One crop + inference + mapping back to the image (onnxruntime, 1 thread)."""
    image, truth = synthetic_frame
    from facemocap.server.crop import crop_for_points
    crop = crop_for_points(np.asarray(truth["landmarks"], np.float64), model.info.crop_scale)
    result = benchmark(lambda: model.predict(image, *crop))
    assert result.points.shape == (68, 2)


def test_bench_tracked_frame(benchmark, model, synthetic_frame):
    """A whole tracked frame: landmarks from the last frame's crop, filter, pose, features."""
    image, _ = synthetic_frame
    pipeline = Pipeline(PipelineOptions(), model=model)
    t = [0]

    def one():
        t[0] += 33_333_333
        return pipeline.process(image, t[0])

    for _ in range(5):
        one()
    if not pipeline.tracking:
        pytest.skip("the model does not track this frame (confidence below threshold)")
    frame = benchmark(one)
    assert frame.face and frame.timings_ms["detect"] == 0.0


def test_bench_cascade_only_frame(benchmark, synthetic_frame, tmp_path):
    """Degraded mode (no model): the cascade on every frame."""
    image, _ = synthetic_frame
    pipeline = Pipeline(PipelineOptions(model_path=str(tmp_path / "absent.onnx")))
    frame = benchmark(lambda: pipeline.process(image, 0))
    assert frame.landmarks is None


@pytest.mark.parametrize("jitter", [False, True], ids=["one-read", "jittered"])
def test_bench_still_photo(benchmark, model, jitter):
    """The still-photo path (``facemocap landmarks``, ``facemocap eval``) on a held-out render framed
    like AFW: every cascade pass, the model's own search, and each candidate's last pass read once or
    over STILL_JITTER's nine crops (docs/capture.md)."""
    from facemocap.server.pipeline import landmarks_for_image
    from facemocap.tools.synth_set import faces
    _, _, image, _, _ = next(iter(faces(1)))
    detector = CascadeDetector()
    r = benchmark(lambda: landmarks_for_image(image, model=model, detector=detector, jitter=jitter))
    assert r.points is not None
