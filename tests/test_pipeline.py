"""Pipeline behaviour (tracking, loss, degraded mode, params, timings) with the PLACEHOLDER model.

The placeholder answers a fixed mean face and a confidence that follows the crop's brightness, so these
tests check the control flow, never landmark accuracy (that is tests/test_pipeline_synthetic.py)."""

import cv2
import numpy as np
import pytest

from facemocap.protocol.frame import FrameCodec
from facemocap.server.landmarks import LandmarkModel
from facemocap.server.pipeline import STAGES, Pipeline, PipelineOptions
from facemocap.server.placeholder import write_placeholder_model


@pytest.fixture(scope="module")
def placeholder_path(tmp_path_factory):
    return write_placeholder_model(tmp_path_factory.mktemp("m") / "p.onnx")


@pytest.fixture
def pipeline(placeholder_path):
    # The placeholder's confidence is sigmoid(4 x the crop's normalised brightness): ~0.15 on a face,
    # ~0.0003 on black. Thresholds at 0.05 make "face" = any lit crop, "lost" = a black one.
    options = PipelineOptions(track_threshold=0.05, acquire_threshold=0.05)
    return Pipeline(options, model=LandmarkModel.load(placeholder_path))


@pytest.fixture(scope="module")
def face_frame(shared_data):
    cap = cv2.VideoCapture(str(shared_data / "videos" / "d18.mp4"))
    ok, frame = cap.read()
    cap.release()
    assert ok
    return cv2.copyMakeBorder(frame, 0, 0, 80, 80, cv2.BORDER_CONSTANT, value=(200, 200, 200))   # 640 x 480


def test_no_face_frames_are_explicit_and_timed(pipeline):
    f = pipeline.process(np.full((480, 640, 3), 128, np.uint8), 123)
    assert f.face is False and f.landmarks is None and f.pose is None and f.features == {}
    assert f.image_size == (640, 480) and f.t_capture_ns == 123 and f.t_processed_ns > 0
    assert set(f.timings_ms) == set(STAGES) and f.timings_ms["detect"] > 0
    FrameCodec(pipeline.feature_names, pipeline.stage_names).encode(f)     # publishable as is


@pytest.mark.shared
def test_detect_once_then_track(pipeline, face_frame):
    frames = [pipeline.process(face_frame, i * 33_000_000) for i in range(5)]
    assert all(f.face for f in frames)
    assert pipeline.counters["detections"] == 1 and pipeline.counters["acquired"] == 1
    assert [f.frame_id for f in frames] == list(range(5))
    f = frames[-1]
    assert f.landmarks.shape == (68, 2) and f.confidence.shape == (68,)
    assert f.pose is not None and set(pipeline.feature_names) <= set(f.features)
    assert f.timings_ms["detect"] == 0.0 and f.timings_ms["landmarks"] > 0
    assert f.timings_ms["total"] >= f.timings_ms["landmarks"]
    w, x, y, z = f.pose.quaternion
    assert w * w + x * x + y * y + z * z == pytest.approx(1.0)


@pytest.mark.shared
def test_low_confidence_loses_the_track_and_detection_runs_again(pipeline, face_frame):
    pipeline.process(face_frame, 0)
    assert pipeline.tracking
    dark = np.zeros_like(face_frame)       # the placeholder's confidence is ~0 on a black crop
    f = pipeline.process(dark, 1)
    assert not f.face and not pipeline.tracking and pipeline.counters["lost"] == 1
    assert f.timings_ms["detect"] > 0      # it tried to re-acquire in the same frame
    assert pipeline.process(face_frame, 2).face
    assert pipeline.counters["acquired"] == 2


@pytest.mark.shared
def test_face_leaving_the_frame_loses_the_track(pipeline, face_frame):
    pipeline.process(face_frame, 0)
    pipeline._track = pipeline._track + [900.0, 0.0]        # last seen off the right edge
    f = pipeline.process(np.full_like(face_frame, 255), 1)  # bright: confidence alone would keep it
    assert not f.face and not pipeline.tracking and pipeline.counters["lost"] == 1


def test_a_failing_stage_gives_a_no_face_frame_not_an_exception(pipeline, monkeypatch, face_frame):
    def boom(*a, **k):
        raise RuntimeError("simulated")
    monkeypatch.setattr(pipeline.model, "predict", boom)
    f = pipeline.process(face_frame, 0)
    assert f.face is False and pipeline.counters["errors"] == 1
    monkeypatch.undo()
    assert pipeline.process(face_frame, 1).face


def test_missing_model_runs_degraded_on_the_cascade(tmp_path, face_frame):
    p = Pipeline(PipelineOptions(model_path=str(tmp_path / "missing.onnx")))
    status, reason = p.health()
    assert status == "DEGRADED" and "missing.onnx" in reason
    f = p.process(face_frame, 0)
    assert f.face and f.box is not None and f.landmarks is None and f.pose is None
    assert not p.process(np.full((480, 640, 3), 128, np.uint8), 1).face


def test_corrupt_model_runs_degraded(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"garbage" * 100)
    p = Pipeline(PipelineOptions(model_path=str(bad)))
    assert p.health()[0] == "DEGRADED" and "cannot load" in p.health()[1]


def test_params_are_validated_and_applied_between_frames(pipeline):
    assert pipeline.get_params()["filter"] == "one_euro"
    with pytest.raises(ValueError):
        pipeline.set_params({"filter": "magic"})
    with pytest.raises(ValueError):
        pipeline.set_params({"track_threshold": 3})
    with pytest.raises(ValueError):
        pipeline.set_params({"bogus": 1})
    pipeline.set_params({"filter": "kalman", "track_threshold": 0.3})
    assert pipeline.get_params()["filter"] == "one_euro"         # not yet: the capture loop applies it
    pipeline.process(np.full((48, 64, 3), 128, np.uint8), 0)
    assert pipeline.get_params()["filter"] == "kalman" and pipeline.options.track_threshold == 0.3


def test_calibrate_is_queued_for_the_feature_extractor(pipeline):
    assert pipeline.calibrate(5)["calibration"] == "collecting"
    pipeline.process(np.full((48, 64, 3), 128, np.uint8), 0)
    assert pipeline.features.calibration == "collecting"
