"""The still-image path with the PLACEHOLDER model: crops and plumbing, not accuracy."""

import cv2
import numpy as np
import pytest

from facemocap.server.crop import box_of
from facemocap.server.landmarks import LandmarkModel
from facemocap.server.pipeline import landmarks_for_image
from facemocap.server.placeholder import write_placeholder_model


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return LandmarkModel.load(write_placeholder_model(tmp_path_factory.mktemp("m") / "p.onnx"))


def test_no_face_gives_none(model):
    r = landmarks_for_image(np.full((240, 320, 3), 100, np.uint8), model=model)
    assert r.points is None and r.box is None


def test_given_box_places_the_points_inside_it(model):
    image = np.full((300, 400, 3), 100, np.uint8)
    # mirror off: the placeholder answers the same face for a crop and its mirror, so it is not
    # mirror-equivariant the way a trained model is (tests/test_landmarks.py checks mirroring)
    r = landmarks_for_image(image, box=(100, 50, 220, 190), model=model, refine=0, mirror=False)
    x0, y0, x1, y1 = box_of(r.points)
    # the placeholder's mean face fills its crop the way a tight landmark box does: centred, same size
    assert ((x0 + x1) / 2, (y0 + y1) / 2) == pytest.approx((160, 120), abs=1.0)
    assert max(x1 - x0, y1 - y0) == pytest.approx(140, rel=0.02)
    assert r.box == (100.0, 50.0, 220.0, 190.0)


def test_bad_box_is_a_clear_error(model):
    with pytest.raises(ValueError, match="box"):
        landmarks_for_image(np.zeros((10, 10, 3), np.uint8), box=(5, 5, 2, 8), model=model)


@pytest.mark.shared
def test_detected_face_gets_points_near_it(model, shared_data):
    cap = cv2.VideoCapture(str(shared_data / "videos" / "d18.mp4"))
    ok, frame = cap.read()
    cap.release()
    # the placeholder's confidence is no face test: accept any detection (confirmation: test_detect)
    r = landmarks_for_image(frame, model=model, acquire_threshold=0.0)
    assert r.box is not None and r.points.shape == (68, 2)
    bx0, by0, bx1, by1 = r.box
    cx, cy = r.points.mean(axis=0)
    assert bx0 < cx < bx1 and by0 < cy < by1


class CropSizeModel:
    """A stand-in model whose face confidence peaks for crops of side ``best`` (a face that size):
    it answers a mean face filling each crop and logs the crops it was asked for."""

    class info:
        crop_scale = 1.5

    def __init__(self, best: float):
        self.best, self.sizes = best, []

    def predict(self, image, center, size, angle, mirror=False):
        from facemocap.server.landmarks import LandmarkResult
        self.sizes.append(size)
        unit = np.array([[np.cos(t), np.sin(t)] for t in np.linspace(0, 2 * np.pi, 68, endpoint=False)])
        points = np.asarray(center) + unit * size / 3       # a landmark box of size / 1.5
        return LandmarkResult(points.astype(np.float32), np.ones(68, np.float32),
                              float(np.exp(-abs(np.log(size / self.best)))))


def test_acquire_tries_larger_first_crops_until_one_is_sure():
    from facemocap.server.detect import Detection, crop_for_box
    from facemocap.server.pipeline import SURE_THRESHOLD, acquire
    box = (100.0, 100.0, 160.0, 160.0)
    base = crop_for_box(box, 1.5)[1]
    image = np.zeros((480, 640, 3), np.uint8)
    model = CropSizeModel(best=1.6 * base)                   # the face is larger than the box says
    first = model.predict(image, *crop_for_box(box, 1.5))
    assert first.face_confidence < SURE_THRESHOLD
    model.sizes.clear()
    result = acquire(model, image, Detection(box, 3, confirmation=first), refine=1, mirror=False,
                     scales=(1.0, 1.6, 2.5))
    # the detection's own first pass is reused and refined; the 1.6x crop is sure, so 2.5x is never tried
    assert model.sizes == pytest.approx([base, 1.6 * base, 1.6 * base], rel=1e-6)
    assert result.face_confidence == pytest.approx(1.0)
    assert np.ptp(result.points[:, 0]) == pytest.approx(1.6 * base / 1.5, rel=1e-3)
    # a face the size the box says: the detector's crop is sure and wins at once
    model = CropSizeModel(best=base)
    assert acquire(model, image, Detection(box, 3), 0, False).face_confidence == pytest.approx(1.0)
    assert model.sizes == pytest.approx([base], rel=1e-6)
    model.sizes.clear()
    acquire(model, image, Detection(box, 3), 2, False, scales=(1.0,))
    assert len(model.sizes) == 3


def test_acquire_keeps_the_most_confident_when_no_scale_is_sure():
    from facemocap.server.detect import Detection, crop_for_box
    from facemocap.server.pipeline import acquire
    box = (100.0, 100.0, 160.0, 160.0)
    base = crop_for_box(box, 1.5)[1]
    model = CropSizeModel(best=4.0 * base)                   # every crop tried is far too small
    result = acquire(model, np.zeros((480, 640, 3), np.uint8), Detection(box, 3), 0, False, scales=(1.0, 1.6, 2.5))
    assert model.sizes == pytest.approx([base, 1.6 * base, 2.5 * base], rel=1e-6)
    assert result.face_confidence == pytest.approx(2.5 / 4.0)
    assert np.ptp(result.points[:, 0]) == pytest.approx(2.5 * base / 1.5, rel=1e-3)


@pytest.fixture(scope="module")
def packaged():
    return LandmarkModel.load()


def test_face_confidences_match_predict(packaged):
    from facemocap.tools.synth_set import faces
    _, _, image, points, _ = next(iter(faces(1)))
    from facemocap.server.crop import crop_for_points
    crops = [crop_for_points(points, 1.5)[:2], ((40.0, 40.0), 60.0)]
    confidences = packaged.face_confidences(image, crops)
    assert confidences.shape == (2,)
    for (center, size), c in zip(crops, confidences):
        assert c == pytest.approx(packaged.predict(image, center, size, 0.0).face_confidence, abs=1e-5)
    assert confidences[0] > 0.9 > confidences[1]      # the face's crop vs a corner of background


def test_the_model_finds_a_face_the_cascade_misses_and_nothing_in_blank_images(packaged):
    from facemocap.server.detect import CascadeDetector
    from facemocap.server.pipeline import confirmed_by, search_faces
    from facemocap.tools.evaluate import point_errors
    from facemocap.tools.synth_set import faces
    # The premise: the first held-out render that the cascade misses (render 25, yaw +30 deg, until 0.22.0's renderer
    # and face model, whose confirmations let the cascade find that one; render 3 since).
    missed = next(((image, points) for _, _, image, points, _ in faces(40)
                   if not CascadeDetector().detect(image, confirmed_by(packaged, image, 0.5, True))), None)
    assert missed is not None, "the cascade found every one of 40 held-out renders"
    image, points = missed
    r = landmarks_for_image(image, model=packaged)
    assert r.points is not None and point_errors(r.points, points).mean() < 0.08
    assert landmarks_for_image(image, model=packaged, search=False).points is None
    rng = np.random.default_rng(0)
    for blank in (np.full((240, 320, 3), 127, np.uint8), rng.integers(0, 256, (240, 320, 3), dtype=np.uint8)):
        assert search_faces(packaged, blank) == []
        assert landmarks_for_image(blank, model=packaged).points is None


def test_no_face_is_found_in_noise_or_flat_images(packaged):
    # One noise image (above) was passed by luck: session 22's candidates J and J2 found a "face" in
    # 12 and 13 of these 20, the shipped model in none. The tracker and the still path both trust the
    # model's confidence to say "no face".
    from facemocap.server.pipeline import search_faces
    rng = np.random.default_rng(1)
    found = [k for k in range(20) if search_faces(packaged, rng.integers(0, 256, (240, 320, 3), dtype=np.uint8))]
    assert found == []
    assert not any(search_faces(packaged, np.full((240, 320, 3), v, np.uint8)) for v in (0, 40, 127, 200, 255))


class OneBox:
    """A stand-in detector that reports one fixed candidate, confirmed or not."""

    def __init__(self, box):
        self.box = box

    def reset(self):
        pass

    def detect(self, image, confirm=None, every_pass=False):
        from facemocap.server.detect import Detection
        return [Detection(self.box, 1.0)]


def test_a_false_positive_loses_to_the_face_the_model_finds_itself(packaged):
    import facemocap.server.pipeline as pipeline
    from facemocap.tools.evaluate import point_errors
    from facemocap.tools.synth_set import faces
    *_, (_, _, image, points, _) = faces(26)                 # the face the cascade misses (above)
    corner = (2.0, 2.0, 50.0, 50.0)                          # a false positive far from it
    wrong = landmarks_for_image(image, model=packaged, detector=OneBox(corner), search=False)
    assert wrong.face_confidence < pipeline.SURE_THRESHOLD and point_errors(wrong.points, points).mean() > 0.3
    r = landmarks_for_image(image, model=packaged, detector=OneBox(corner))
    assert point_errors(r.points, points).mean() < 0.08 and r.face_confidence > wrong.face_confidence


def test_the_largest_face_wins_over_a_smaller_sure_one(packaged):
    """Two rendered faces side by side: the detector reports only the smaller, which the model is
    sure of; the search finds the larger too, and the larger wins (the still path's contract)."""
    from dataclasses import replace

    import facemocap.server.pipeline as pipeline
    from facemocap.synth import render, sample_face
    from facemocap.tools.evaluate import point_errors
    params = replace(sample_face(np.random.default_rng(5)), yaw=0.0, pitch=0.0, roll=0.0)
    small, small_pts, _ = render(params, width=160, height=240, face_px=60, rng=np.random.default_rng(1))
    large, large_pts, _ = render(params, width=240, height=240, face_px=120, rng=np.random.default_rng(2))
    image = np.hstack([small, large])
    large_pts = np.asarray(large_pts) + [160, 0]
    only_small = landmarks_for_image(image, model=packaged, detector=OneBox(box_of(small_pts)), search=False)
    assert only_small.face_confidence >= pipeline.SURE_THRESHOLD
    assert point_errors(only_small.points, small_pts).mean() < 0.08
    r = landmarks_for_image(image, model=packaged, detector=OneBox(box_of(small_pts)))
    assert point_errors(r.points, large_pts).mean() < 0.08


def test_largest_face_groups_overlapping_candidates_and_prefers_sure_ones():
    from facemocap.server.landmarks import LandmarkResult
    from facemocap.server.pipeline import largest_face

    def face(x, side, confidence):
        pts = np.array([[x, 0.0], [x + side, side]] * 34, np.float32)
        return LandmarkResult(pts, np.full(68, confidence, np.float32), confidence), (x, 0, x + side, side)

    def chosen_points(candidates):
        return largest_face(candidates)[0].points

    assert largest_face([]) is None
    small, large = face(0, 50, 0.999), face(100, 80, 0.995)
    np.testing.assert_array_equal(chosen_points([small, large]), large[0].points)    # both sure: the larger
    unsure_large = face(100, 80, 0.9)
    np.testing.assert_array_equal(chosen_points([small, unsure_large]), small[0].points)  # only sure ones compete on size
    assert largest_face([unsure_large, face(0, 50, 0.5)]) is unsure_large      # none sure: the most confident
    # one face read three times (boxes overlapping): it counts at its most confident reading's size and
    # box, with the mean of the readings that agree with it; one that puts every point off (a crop that
    # held hair and neck too) is left out of the mean, however sure it is
    sharp, loose, too_large = face(100, 80, 0.9999), face(98, 83, 0.995), face(90, 110, 0.9995)
    result, box = largest_face([loose, too_large, sharp, small])          # 80 > 50; 110 is not its size
    np.testing.assert_allclose(result.points, (sharp[0].points + loose[0].points) / 2)
    assert box == sharp[1] and result.face_confidence == 0.9999
    other = face(0, 90, 0.999)
    np.testing.assert_array_equal(chosen_points([too_large, sharp, other]), other[0].points)   # a separate 90 beats 80


def test_a_jittered_read_is_the_mean_of_its_crops_and_only_the_last_pass_is_jittered(packaged):
    from facemocap.server.crop import crop_for_points
    from facemocap.server.pipeline import STILL_JITTER, passes, read_jittered
    from facemocap.tools.synth_set import faces
    _, _, image, points, _ = next(iter(faces(1)))
    (cx, cy), size, angle = crop_for_points(points, packaged.info.crop_scale)
    reads = [packaged.predict(image, (cx + dx * size, cy + dy * size), size * s, angle + da)
             for s, dx, dy, da in STILL_JITTER]
    r = read_jittered(packaged, image, (cx, cy), size, angle, mirror=True)
    mirrored = [packaged.predict(image, (cx + dx * size, cy + dy * size), size * s, angle + da, mirror=True)
                for s, dx, dy, da in STILL_JITTER]
    np.testing.assert_allclose(r.points, np.mean([m.points for m in mirrored], axis=0), atol=1e-4)
    assert r.face_confidence == pytest.approx(np.mean([m.face_confidence for m in mirrored]))
    assert len({round(float(x.points[30, 0]), 3) for x in reads}) > 1          # the crops differ
    first = packaged.predict(image, (cx, cy), size, angle, mirror=True)
    plain = list(passes(packaged, image, first, 2, True))
    jittered = list(passes(packaged, image, first, 2, True, STILL_JITTER))
    np.testing.assert_array_equal(plain[1].points, jittered[1].points)           # only the last pass
    assert not np.array_equal(plain[2].points, jittered[2].points)


def test_held_out_lookalikes_stay_clear_of_the_face():
    """``synth_set --lookalikes``: the same faces, with face-sized non-faces drawn only outside the
    face's box (detect mode must not prefer them)."""
    from facemocap.server.crop import box_of
    from facemocap.tools.synth_set import faces
    (_, _, plain, points, _), = faces(1)
    (_, _, busy, points2, _), = faces(1, lookalikes=3)
    assert np.array_equal(points, points2)
    x0, y0, x1, y1 = (int(round(v)) for v in box_of(points))
    assert np.array_equal(plain[y0:y1, x0:x1], busy[y0:y1, x0:x1])
    assert not np.array_equal(plain, busy)


def test_held_out_hard_faces_are_turned_occluded_and_among_distractors():
    """``synth_set --hard``: the same identities turned HARD_YAW either way, a hand and bars over
    them and two distractor faces; labels still the face's own 68 points."""
    from facemocap.tools.synth_set import HARD_YAW, faces
    plain = list(faces(4))
    hard = list(faces(4, hard=True))
    yaws = [extra["yaw"] for *_, extra in hard]
    assert all(HARD_YAW[0] <= abs(y) <= HARD_YAW[1] for y in yaws), yaws
    assert {np.sign(y) for y in yaws} == {-1.0, 1.0}                 # both ways
    for (_, _, img, pts, _), (_, _, himg, hpts, _) in zip(plain, hard):
        assert hpts.shape == (68, 2) and np.isfinite(hpts).all()
        assert not np.array_equal(pts, hpts) and not np.array_equal(img, himg)


def test_the_search_reads_a_larger_crop_around_a_part_of_a_face_it_tried():
    """A small crop on part of a face scores high at first and fails its passes; the crop twice its size
    at the same centre holds the whole face. It used to be skipped as "a face already tried" (AFW 0204)."""
    from types import SimpleNamespace

    from facemocap.server.landmarks import LandmarkResult
    from facemocap.server.pipeline import SEARCH_SIZES, search_faces

    image = np.zeros((400, 400, 3), np.uint8)
    centre = np.array([210.0, 210.0])                  # on the grid of both the 0.7 and the 0.35 crops

    class Stub:                                         # the whole face (a 0.7 crop) is sure; smaller crops fail
        info = SimpleNamespace(crop_scale=1.0)

        def face_confidences(self, image, crops):       # the part of the face looks best at first
            def first(c, s):
                if np.abs(np.array(c) - centre).max() > 1:
                    return 0.1
                return {140: 0.995, 280: 0.99}.get(round(s), 0.1)
            return np.array([first(c, s) for c, s in crops])

        def predict(self, image, center, size, angle, mirror=False):
            half = size / 2
            pts = np.array(center) + np.random.default_rng(0).uniform(-half, half, (68, 2))
            pts[:2] = [np.array(center) - half, np.array(center) + half]     # the box is the crop
            return LandmarkResult(pts.astype(np.float32), np.ones(68, np.float32),
                                  0.99 if size > 0.6 * 400 else 0.5)

    assert 0.7 in SEARCH_SIZES and 0.35 in SEARCH_SIZES
    found = search_faces(Stub(), image)
    assert len(found) == 1 and found[0][0].face_confidence == 0.99
