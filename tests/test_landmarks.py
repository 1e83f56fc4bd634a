"""The ONNX runtime side of the landmark model, exercised with the PLACEHOLDER model (a fixed mean face:
these tests check metadata, crops, coordinates and failures, never accuracy)."""

import numpy as np
import pytest

from facemocap.server.crop import crop_matrix, to_crop
from facemocap.server.landmarks import LandmarkModel, ModelUnavailable, default_model_path
from facemocap.server.placeholder import mean_face_crop, write_placeholder_model


@pytest.fixture(scope="module")
def placeholder(tmp_path_factory):
    return write_placeholder_model(tmp_path_factory.mktemp("m") / "placeholder.onnx", input_size=48)


def test_metadata_is_read_from_the_file_not_hard_coded(tmp_path):
    path = write_placeholder_model(tmp_path / "p.onnx", input_size=40, channels="bgr", mean=0.4, std=0.3,
                                   crop_scale=1.7)
    m = LandmarkModel.load(path)
    assert (m.info.input_size, m.info.channels, m.info.mean, m.info.std, m.info.crop_scale) == (40, "bgr", 0.4, 0.3, 1.7)
    assert m.info.placeholder is True
    assert m.info.describe()["placeholder"] is True
    tensor, _ = m.prepare(np.full((100, 100, 3), 255, np.uint8), (50, 50), 60, 0)
    assert tensor.shape == (1, 3, 40, 40)
    np.testing.assert_allclose(tensor, (1.0 - 0.4) / 0.3, rtol=1e-5)


def test_points_come_back_in_image_pixels_through_the_crop_transform(placeholder):
    m = LandmarkModel.load(placeholder, eyes=False)     # the face model's own mapping (eye stage: test_training_smoke)
    image = np.full((480, 640, 3), 128, np.uint8)
    center, size, angle = (300.0, 200.0), 180.0, 20.0
    r = m.predict(image, center, size, angle)
    assert r.points.shape == (68, 2) and r.points.dtype == np.float32
    # mapping the image points back into the crop gives the model's (fixed) crop output
    back = to_crop(r.points.astype(np.float64), crop_matrix(center, size, angle, m.info.input_size))
    np.testing.assert_allclose(back / m.info.input_size, mean_face_crop(), atol=1e-4)
    assert r.point_confidence.shape == (68,)
    assert 0.0 <= r.face_confidence <= 1.0


def test_gray_models_accept_gray_and_bgr_images(placeholder):
    m = LandmarkModel.load(placeholder)
    a = m.predict(np.full((200, 200), 90, np.uint8), (100, 100), 120)
    b = m.predict(np.full((200, 200, 3), 90, np.uint8), (100, 100), 120)
    np.testing.assert_allclose(a.points, b.points)
    assert a.face_confidence == pytest.approx(b.face_confidence)


def test_threads_option_is_accepted(placeholder):
    assert LandmarkModel.load(placeholder, threads=2).info.input_size == 48


def test_missing_model_is_a_clear_error(tmp_path):
    with pytest.raises(ModelUnavailable, match="no landmark model"):
        LandmarkModel.load(tmp_path / "nope.onnx")


def test_corrupt_model_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"\x08\x07 definitely not a protobuf" * 10)
    with pytest.raises(ModelUnavailable, match="cannot load"):
        LandmarkModel.load(bad)


def test_model_without_metadata_is_refused(tmp_path, placeholder):
    import onnx
    model = onnx.load(str(placeholder))
    del model.metadata_props[:]
    path = tmp_path / "nometa.onnx"
    onnx.save(model, str(path))
    with pytest.raises(ModelUnavailable, match="facemocap.input_size"):
        LandmarkModel.load(path)


def test_absurd_metadata_is_refused_before_allocating(tmp_path, placeholder):
    import onnx
    model = onnx.load(str(placeholder))
    for p in model.metadata_props:
        if p.key == "facemocap.input_size":
            p.value = "100000"
    path = tmp_path / "huge.onnx"
    onnx.save(model, str(path))
    with pytest.raises(ModelUnavailable, match="out of range"):
        LandmarkModel.load(path)


def test_what_the_confidence_says_is_read_from_the_metadata(tmp_path, placeholder):
    import onnx
    assert LandmarkModel.load(placeholder, eyes=False).info.confidence == "face"    # absent: the face model's
    model = onnx.load(str(placeholder))
    model.metadata_props.add(key="facemocap.confidence", value="sometimes")
    path = tmp_path / "odd.onnx"
    onnx.save(model, str(path))
    with pytest.raises(ModelUnavailable, match="confidence must be one of"):
        LandmarkModel.load(path, eyes=False)


def test_default_path_is_the_packaged_model():
    assert default_model_path().parts[-2:] == ("models", "landmarks.onnx")
    assert default_model_path().parent.parent.name == "facemocap"



def test_mirror_averaging_adds_no_left_right_shift():
    """Reading the mirrored crop and mapping it back must land on the same face: with a wrong flip
    table or an off-by-one mirror constant the average would move every point (by half a crop pixel
    for the constant, far more for the table). Rendered faces, the packaged model."""
    from facemocap.server.crop import box_of
    from facemocap.server.pipeline import crop_for_face_box
    from facemocap.synth.scene import render, sample_face
    model = LandmarkModel.load(None, eyes=False)
    rng = np.random.default_rng(3)
    shifts, errors = [], []
    for _ in range(30):
        params = sample_face(rng)
        params.yaw = float(np.clip(params.yaw, -30, 30))
        img, pts, _ = render(params, 160, 160, face_px=80, rng=rng)
        center, size, angle = crop_for_face_box(box_of(pts), model.info.crop_scale)
        plain = model.predict(img, center, size, angle).points
        both = model.predict(img, center, size, angle, mirror=True).points
        shifts.append((both - plain)[:, 0].mean() / size * model.info.input_size)      # crop pixels
        errors.append(np.abs(both - plain).mean() / size * model.info.input_size)
    assert abs(np.mean(shifts)) < 0.3      # a mirror off by one pixel: 0.5
    assert np.mean(errors) < 2.0          # the same face, not a mirrored or shuffled one
