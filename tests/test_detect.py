import json

import cv2
import numpy as np
import pytest

from facemocap.server.crop import box_of
from facemocap.server.detect import CascadeDetector, DetectorOptions, crop_for_box, landmark_box_for


def video_frame(shared_data, name, index):
    cap = cv2.VideoCapture(str(shared_data / "videos" / f"{name}.mp4"))
    cap.set(cv2.CAP_PROP_POS_FRAMES, index)
    ok, frame = cap.read()
    cap.release()
    assert ok
    return frame


def reference_points(shared_data, name, index):
    with open(shared_data / "videos" / "dlib-reference" / f"{name}.jsonl") as f:
        for i, line in enumerate(f):
            if i == index:
                return np.array(json.loads(line)["points"], float)


def test_no_face_on_a_blank_or_noise_image():
    det = CascadeDetector()
    assert det.detect(np.full((480, 640, 3), 127, np.uint8)) == []
    rng = np.random.default_rng(0)
    assert det.detect(rng.integers(0, 255, (480, 640), np.uint8)) == []


def test_unknown_cascade_is_a_clear_error():
    with pytest.raises(FileNotFoundError):
        CascadeDetector(DetectorOptions(cascade="no_such_cascade.xml"))


def test_box_to_crop_mapping_is_square_and_scaled():
    x0, y0, x1, y1 = landmark_box_for((100, 100, 200, 200))
    assert x1 - x0 == pytest.approx(y1 - y0)
    center, size, angle = crop_for_box((100, 100, 200, 200), 1.5)
    assert size == pytest.approx(1.5 * (x1 - x0)) and angle == 0.0
    assert center == pytest.approx(((x0 + x1) / 2, (y0 + y1) / 2))


@pytest.mark.shared
@pytest.mark.parametrize("name, index", [("d3", 30), ("d18", 100), ("WDA_AlexandriaOcasioCortez_000", 50)])
def test_detects_real_frontal_faces_and_maps_the_box_onto_the_landmarks(shared_data, name, index):
    frame = video_frame(shared_data, name, index)
    ref = reference_points(shared_data, name, index)
    found = CascadeDetector().detect(frame)
    assert len(found) == 1
    est = np.array(landmark_box_for(found[0].box))
    true = np.array(box_of(ref))
    side = max(true[2] - true[0], true[3] - true[1])
    # the mapped box should sit within the jitter the model is trained for (7% shift, +-22% scale)
    assert np.linalg.norm((est[:2] + est[2:]) / 2 - (true[:2] + true[2:]) / 2) < 0.12 * side
    assert 0.8 < (est[2] - est[0]) / side < 1.25


@pytest.mark.shared
def test_largest_face_first_and_n_faces(shared_data):
    a = video_frame(shared_data, "d3", 30)                         # 512 x 512
    b = cv2.resize(video_frame(shared_data, "d18", 100), (256, 256))
    canvas = np.zeros((512, 800, 3), np.uint8)
    canvas[:, :512] = a
    canvas[128:384, 530:786] = b
    one = CascadeDetector(DetectorOptions(detect_width=400)).detect(canvas)
    two = CascadeDetector(DetectorOptions(detect_width=400, max_faces=2)).detect(canvas)
    assert len(one) == 1 and one[0].box[2] <= 512 + 5          # the big face
    assert len(two) == 2 and two[1].box[0] >= 512              # then the small one


@pytest.mark.shared
def test_a_rejected_candidate_is_no_face_and_the_next_one_is_tried(shared_data):
    a = video_frame(shared_data, "d3", 30)
    b = cv2.resize(video_frame(shared_data, "d18", 100), (256, 256))
    canvas = np.zeros((512, 800, 3), np.uint8)
    canvas[:, :512] = a
    canvas[128:384, 530:786] = b
    tried = []

    def small_faces_only(d):                     # stands in for the landmark model's confidence
        tried.append(d.box)
        return "ok" if d.box[0] >= 512 else None

    found = CascadeDetector(DetectorOptions(detect_width=400)).detect(canvas, small_faces_only)
    assert len(found) == 1 and found[0].box[0] >= 512 and found[0].confirmation == "ok"
    assert tried[0][2] <= 512 + 5                # the big face was tried first, and rejected
    det = CascadeDetector(DetectorOptions(detect_width=400, profile_every=1))
    assert det.detect(canvas, lambda d: None) == [] and det._misses == 1   # nothing confirmed = a miss


def test_confirm_is_offered_at_most_max_candidates_per_pass():
    det = CascadeDetector(DetectorOptions(max_candidates=2))
    boxes = [(0, 0, 10 + k, 10 + k) for k in range(5)]
    from facemocap.server.detect import Detection
    calls = []
    out = det._accept([Detection(b, 1.0) for b in boxes], lambda d: calls.append(d.box), 1)
    assert out == [] and calls == [boxes[4], boxes[3]]       # largest first, two tries


def test_reset_lets_the_next_detect_run_the_profile_pass():
    d = CascadeDetector(DetectorOptions(profile_every=3))
    blank = np.full((120, 160), 90, np.uint8)
    calls = []
    run = d._run
    d._run = lambda cascade, g, m, s, kind, nb: calls.append(kind) or run(cascade, g, m, s, kind, nb)
    d.detect(blank)
    d.detect(blank)                       # a miss just before: the profile pass is skipped
    assert calls.count("profile") == 1
    d.reset()
    d.detect(blank)
    assert calls.count("profile") == 2


def test_every_pass_runs_the_profile_passes_behind_a_frontal_face_and_keeps_max_candidates_each():
    det = CascadeDetector(DetectorOptions(max_faces=1, max_candidates=2))
    from facemocap.server.detect import Detection
    found = {"frontal": [(0, 0, 50, 50), (60, 0, 90, 30), (100, 0, 120, 20)], "profile": [(0, 60, 40, 100)],
             "profile_mirrored": []}
    det._run = lambda cascade, g, m, s, kind, nb: [Detection(b, 1.0, kind) for b in found[kind]]
    image = np.zeros((120, 160), np.uint8)
    assert [d.box for d in det.detect(image, lambda d: True)] == [(0, 0, 50, 50)]     # frontal only
    every = det.detect(image, lambda d: True, every_pass=True)
    assert [(d.kind, d.box) for d in every] == [("frontal", (0, 0, 50, 50)), ("frontal", (60, 0, 90, 30)),
                                                 ("profile", (0, 60, 40, 100))]
