"""client/overlay.py: what is drawn lands where the frame says, in the colours the docs promise."""

from __future__ import annotations

import numpy as np
import pytest

from facemocap.client.overlay import (
    AXIS_COLORS, BAR_COLOR, LANDMARK_COLOR, OverlayOptions, axis_directions, contact_sheet,
    default_bar_features, draw_overlay, group_features)
from facemocap.protocol.frame import Frame, Pose
from facemocap.server.pose import quaternion_from_rvec, rotation_from_euler

import cv2


def face_points(cx: float, cy: float, s: float) -> np.ndarray:
    """A plausible 68-point layout (iBUG order) around (cx, cy) with half-width s."""
    def arc(x0, y0, w, h, degrees):
        a = np.radians(degrees)
        return np.stack([x0 + w * np.cos(a), y0 - h * np.sin(a)], 1)
    jaw = arc(cx, cy, s, 1.2 * s, np.linspace(180, 360, 17))
    brow_l = np.stack([np.linspace(cx - 0.8 * s, cx - 0.2 * s, 5), np.full(5, cy - 0.5 * s)], 1)
    brow_r = brow_l * (-1, 1) + (2 * cx, 0)
    brow_r = brow_r[::-1]
    ridge = np.stack([np.full(4, cx), np.linspace(cy - 0.3 * s, cy + 0.15 * s, 4)], 1)
    base = np.stack([np.linspace(cx - 0.2 * s, cx + 0.2 * s, 5), np.full(5, cy + 0.25 * s)], 1)
    eye_angles = [180, 120, 60, 0, -60, -120]
    eye_l = arc(cx - 0.4 * s, cy - 0.25 * s, 0.15 * s, 0.07 * s, eye_angles)
    eye_r = arc(cx + 0.4 * s, cy - 0.25 * s, 0.15 * s, 0.07 * s, eye_angles)
    outer = np.concatenate([arc(cx, cy + 0.6 * s, 0.4 * s, 0.15 * s, np.linspace(180, 0, 7)),
                            arc(cx, cy + 0.6 * s, 0.4 * s, 0.15 * s, np.linspace(-30, -150, 5))])
    inner = np.concatenate([arc(cx, cy + 0.6 * s, 0.3 * s, 0.06 * s, [180, 135, 90, 45, 0]),
                            arc(cx, cy + 0.6 * s, 0.3 * s, 0.06 * s, [-45, -90, -135])])
    pts = np.concatenate([jaw, brow_l, brow_r, ridge, base, eye_l, eye_r, outer, inner]).astype(np.float32)
    assert pts.shape == (68, 2)
    return pts


def pose(yaw=0.0, pitch=0.0, roll=0.0) -> Pose:
    rvec, _ = cv2.Rodrigues(rotation_from_euler(yaw, pitch, roll))
    rvec = rvec.reshape(3)
    return Pose(rvec, quaternion_from_rvec(rvec), (yaw, pitch, roll), np.array([0, 0, 600.0]), 0.5)


def make_frame(size=(640, 480), **kw) -> Frame:
    w, h = size
    base = dict(frame_id=3, t_capture_ns=1, face=True, image_size=size,
                landmarks=face_points(w / 2, h / 2, w / 6), confidence=np.ones(68, np.float32),
                pose=pose(), features={"jawOpen": 1.0, "eyeBlinkLeft": 0.0})
    return Frame(**(base | kw))


def near(img: np.ndarray, xy, color, radius=2, tol=40) -> bool:
    x, y = int(round(xy[0])), int(round(xy[1]))
    patch = img[y - radius:y + radius + 1, x - radius:x + radius + 1].reshape(-1, 3).astype(int)
    return bool((np.abs(patch - np.array(color)).max(axis=1) <= tol).any())


def test_landmarks_are_drawn_at_their_pixels():
    img = np.zeros((480, 640, 3), np.uint8)
    f = make_frame(pose=None, features={})
    draw_overlay(img, f, OverlayOptions(status_text=False))
    hits = sum(near(img, p, LANDMARK_COLOR) for p in f.landmarks)
    assert hits == 68
    assert not near(img, (20, 20), LANDMARK_COLOR)  # nothing drawn far from the face


def test_landmarks_follow_a_smaller_preview_image():
    img = np.zeros((240, 320, 3), np.uint8)   # half-size preview of a 640x480 frame
    f = make_frame(pose=None, features={})
    draw_overlay(img, f, OverlayOptions(status_text=False))
    assert sum(near(img, p / 2, LANDMARK_COLOR) for p in f.landmarks) == 68


def test_frontal_pose_draws_x_right_and_y_up_from_the_nose_tip():
    d = axis_directions(pose())
    np.testing.assert_allclose(d[0], [1, 0], atol=1e-6)   # head x: image right
    np.testing.assert_allclose(d[1], [0, -1], atol=1e-6)  # head y: image up
    np.testing.assert_allclose(d[2], [0, 0], atol=1e-6)   # z points at the viewer
    img = np.zeros((480, 640, 3), np.uint8)
    f = make_frame(features={})
    draw_overlay(img, f, OverlayOptions(landmarks=False, status_text=False))
    nose = f.landmarks[30]
    length = 0.6 * np.linalg.norm(f.landmarks[16] - f.landmarks[0])
    assert near(img, nose + (0.8 * length, 0), AXIS_COLORS[0])
    assert near(img, nose + (0, -0.8 * length), AXIS_COLORS[1])


def test_yaw_turns_the_nose_axis_sideways():
    left, right = axis_directions(pose(yaw=-30))[2], axis_directions(pose(yaw=30))[2]
    assert right[0] > 0.4 and left[0] < -0.4   # yaw > 0 turns the face towards the image's right


def test_feature_bars_fill_by_value():
    img = np.zeros((480, 640, 3), np.uint8)
    f = make_frame(landmarks=None, pose=None, features={"jawOpen": 1.0, "eyeBlinkLeft": 0.0})
    draw_overlay(img, f, OverlayOptions(status_text=False, bar_features=["jawOpen", "eyeBlinkLeft"]))
    bar_pixels = np.all(np.abs(img.astype(int) - BAR_COLOR) <= 10, axis=2)
    rows = np.nonzero(bar_pixels.any(axis=1))[0]
    assert rows.size > 0 and rows.max() < 40   # only the first row (jawOpen = 1) is filled
    cols = np.nonzero(bar_pixels.any(axis=0))[0]
    assert cols.max() - cols.min() > 100       # a full bar


def test_face_box_without_landmarks_is_drawn_and_said():
    img = np.zeros((480, 640, 3), np.uint8)
    f = Frame(frame_id=1, t_capture_ns=0, face=True, image_size=(640, 480), box=(100.0, 100.0, 300.0, 340.0))
    draw_overlay(img, f, OverlayOptions(feature_bars=False))
    assert img[100, 200].max() > 150 and img[340, 200].max() > 150 and img[220, 200].max() == 0


def test_no_face_frame_draws_only_status():
    img = np.zeros((480, 640, 3), np.uint8)
    draw_overlay(img, Frame(frame_id=9, t_capture_ns=0, face=False, image_size=(640, 480)))
    assert img[:400].max() == 0 and img[400:].max() > 0


def test_group_features_puts_names_under_headings():
    names = ["mouthSmileLeft", "eyeBlinkRight", "browInnerUp", "leftEyeWid", "jawOpen", "noseSneerLeft",
             "eyeBlinkLeft", "mouthWid"]
    g = group_features(names)
    assert g["eyes"] == ["eyeBlinkLeft", "eyeBlinkRight", "leftEyeWid"]
    assert g["mouth"] == ["jawOpen", "mouthWid", "mouthSmileLeft"]
    assert g["brows"] == ["browInnerUp"] and g["other"] == ["noseSneerLeft"]
    assert default_bar_features(names, 3) == ["eyeBlinkLeft", "eyeBlinkRight", "leftEyeWid"]


def test_contact_sheet_tiles_in_reading_order():
    imgs = [np.full((100, 200, 3), k * 40, np.uint8) for k in range(5)]
    sheet = contact_sheet(imgs, columns=3, tile_width=100, gap=4)
    assert sheet.shape == (2 * (50 + 4) + 4, 3 * (100 + 4) + 4, 3)
    assert sheet[4 + 25, 4 + 104 + 50, 0] == 40        # second tile, first row
    assert sheet[4 + 54 + 25, 4 + 104 + 50, 0] == 160  # fifth tile, second row
    with pytest.raises(ValueError):
        contact_sheet([])
