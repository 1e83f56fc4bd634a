"""The shipped landmark model's cost per face in onnxruntime on one thread, with and without the eye
stage (docs/model.md quotes them).

``make bench`` times them; ``make test`` runs each once."""

from __future__ import annotations

import os

import numpy as np
import pytest

from facemocap.server.landmarks import LandmarkModel, ModelUnavailable, default_model_path


@pytest.fixture(scope="module")
def model():
    try:
        return LandmarkModel.load(default_model_path(), threads=1)
    except ModelUnavailable as e:
        pytest.skip(f"no packaged model: {e.reason}")


# Candidate models to time side by side with the packaged one, in the same run:
# FACEMOCAP_BENCH_MODELS=runs/a.onnx:runs/b.onnx make bench PYTEST_ARGS=-k inference
CANDIDATES = [p for p in os.environ.get("FACEMOCAP_BENCH_MODELS", "").split(os.pathsep) if p]


@pytest.mark.parametrize("path", ["packaged", *CANDIDATES])
def test_bench_model_inference_one_thread(benchmark, model, path):
    """The network alone: one prepared crop through onnxruntime (intra-op threads = 1)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = options.inter_op_num_threads = 1
    session = ort.InferenceSession(model.info.path if path == "packaged" else path, options,
                                   providers=["CPUExecutionProvider"])
    info = model.info if path == "packaged" else LandmarkModel.load(path, threads=1, eyes=False).info   # its own size
    s = info.input_size
    c = 1 if info.channels == "gray" else 3
    x = np.random.default_rng(0).standard_normal((1, c, s, s)).astype(np.float32)
    pts, conf = benchmark(lambda: session.run(["landmarks", "confidence"], {"image": x}))
    assert pts.shape == (1, 68, 2) and conf.shape == (1, 1)


def test_bench_model_predict_640x480(benchmark, model):
    """What the tracker pays per face: crop from a 640x480 frame, normalise, infer, map back."""
    frame = np.random.default_rng(1).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    result = benchmark(lambda: model.predict(frame, (320.0, 240.0), 200.0, 5.0))
    assert result.points.shape == (68, 2)


@pytest.fixture(scope="module")
def face_only():
    try:
        return LandmarkModel.load(default_model_path(), threads=1, eyes=False)
    except ModelUnavailable as e:
        pytest.skip(f"no packaged model: {e.reason}")


def test_bench_model_predict_640x480_face_only(benchmark, face_only):
    """The same without the eye stage: the difference is what re-reading both eyes costs."""
    frame = np.random.default_rng(1).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    result = benchmark(lambda: face_only.predict(frame, (320.0, 240.0), 200.0, 5.0))
    assert result.points.shape == (68, 2) and face_only.eyes is None


def test_bench_model_predict_640x480_mirrored(benchmark, model):
    """The still-image path's pass: the crop and its mirror in one batch, averaged, then the eyes."""
    frame = np.random.default_rng(1).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    result = benchmark(lambda: model.predict(frame, (320.0, 240.0), 200.0, 5.0, mirror=True))
    assert result.points.shape == (68, 2)
