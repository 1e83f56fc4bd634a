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
