import numpy as np

from facemocap.server.crop import crop_matrix, eye_line_angle, from_crop, to_crop


def test_crop_round_trip_and_levelling():
    pts = np.array([[100.0, 100.0], [200.0, 150.0]])
    m = crop_matrix((150, 125), 200, np.degrees(np.arctan2(50, 100)), 100)
    c = to_crop(pts, m)
    assert abs(c[0, 1] - c[1, 1]) < 1e-9          # the tilted line comes out level
    np.testing.assert_allclose(c.mean(axis=0), [50, 50], atol=1e-9)  # centre maps to crop centre
    np.testing.assert_allclose(from_crop(c, m), pts, atol=1e-9)


def test_eye_line_angle():
    p = np.zeros((68, 2))
    p[36] = [0, 0]
    p[45] = [10, 10]
    assert abs(eye_line_angle(p) - 45.0) < 1e-9


def test_the_right_eye_crop_is_the_left_eyes_mirror():
    """On a symmetric face the mirrored right-eye crop puts its points exactly where the left eye's
    crop puts the left eye's, at any roll: one eye model serves both eyes."""
    from facemocap.server.crop import EYE_MIRROR, EYE_POINTS, crop_for_eye, eye_crop_matrix, to_crop
    left = np.array([[-40, 0], [-32, -5], [-22, -5], [-14, 0], [-22, 4], [-32, 4]], float)
    right = left[EYE_MIRROR] * [-1, 1]                  # 42..47 mirror 36..41
    face = np.zeros((68, 2))
    face[EYE_POINTS["left"]], face[EYE_POINTS["right"]] = left, right
    for roll in (0.0, 25.0, -40.0):
        a = np.radians(roll)
        r = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        pts = face @ r.T + (200, 150)
        crops = []
        for side, mirrored in (("left", False), ("right", True)):
            eye = pts[EYE_POINTS[side]]
            q = to_crop(eye, eye_crop_matrix(*crop_for_eye(eye, 2.0), 32, mirrored))
            crops.append(q[EYE_MIRROR] if mirrored else q)
        np.testing.assert_allclose(crops[0], crops[1], atol=1e-4)     # px; cv2 builds the matrix in float32 steps
        assert crops[0][0, 0] < crops[0][3, 0] and abs(crops[0][0, 1] - crops[0][3, 1]) < 1e-4   # level
