import cv2
import numpy as np
import pytest

from facemocap.server.pose import (
    DEFAULT_POSE_POINTS, FACE_MODEL_MM, SEED_MODEL_POINTS, SEED_POINT_INDICES, PoseEstimator, PoseOptions,
    camera_matrix, continuous_quaternion, euler_from_rotation, project_model, quaternion_from_rvec,
    rotation_from_euler, seed_pose,
)

SIZE = (640, 480)


def seed_points68(rotation, tvec, size=SIZE):
    """68 points where the seed's six are the exact projection of its model (others arbitrary)."""
    rvec, _ = cv2.Rodrigues(rotation)
    proj, _ = cv2.projectPoints(SEED_MODEL_POINTS, rvec, np.asarray(tvec, float), camera_matrix(size), None)
    pts = np.full((68, 2), 320.0)
    pts[list(SEED_POINT_INDICES)] = proj.reshape(-1, 2)
    return pts


def model_points68(yaw, pitch, roll, t=(10.0, -5.0, 600.0), noise=0.0, seed=0):
    pts = np.full((68, 2), 320.0)
    proj = project_model(rotation_from_euler(yaw, pitch, roll), np.array(t), SIZE)
    rng = np.random.default_rng(seed)
    pts[list(DEFAULT_POSE_POINTS)] = proj + rng.normal(0, noise, proj.shape)
    return pts


def test_camera_matrix_is_the_seeds():
    k = camera_matrix((640, 480))
    np.testing.assert_allclose(k, [[640, 0, 320], [0, 640, 240], [0, 0, 1]])


def test_seed_pose_recovers_a_known_pose():
    r = rotation_from_euler(15, -10, 5)
    t = np.array([-40.0, 25.0, 2300.0])
    rvec, tvec = seed_pose(seed_points68(r, t), SIZE)
    np.testing.assert_allclose(cv2.Rodrigues(rvec)[0], r, atol=1e-6)
    np.testing.assert_allclose(tvec, t, rtol=1e-6)


def test_frontal_seed_pose_is_pi_about_x_as_the_notes_say():
    rvec, tvec = seed_pose(seed_points68(rotation_from_euler(0, 0, 0), [0, 0, 2500]), SIZE)
    w, x, y, z = quaternion_from_rvec(rvec)
    assert abs(w) < 1e-6 and abs(abs(x) - 1) < 1e-6
    assert tvec[2] > 0


def test_quaternion_from_rvec_formula():
    r = np.array([0.3, -0.2, 0.1])
    th = np.linalg.norm(r)
    q = quaternion_from_rvec(r)
    np.testing.assert_allclose(q, [np.cos(th / 2), *(np.sin(th / 2) * r / th)])
    assert quaternion_from_rvec(np.zeros(3)) == (1.0, 0.0, 0.0, 0.0)


def test_continuous_quaternion_keeps_the_hemisphere():
    prev = (0.01, 0.99, 0.0, 0.1)
    assert continuous_quaternion((-0.01, -0.99, 0.0, -0.1), prev) == pytest.approx(prev)
    assert continuous_quaternion(prev, None) == pytest.approx(prev)


@pytest.mark.parametrize("ypr", [(0, 0, 0), (30, 0, 0), (-25, 10, 0), (0, -20, 12), (20, 15, -10)])
def test_euler_round_trip(ypr):
    assert euler_from_rotation(rotation_from_euler(*ypr)) == pytest.approx(ypr, abs=1e-9)


def test_euler_signs_match_the_image():
    # yaw > 0: the face turns to the image's right, so the nose tip moves right of the eye-corner midpoint
    p = model_points68(25, 0, 0)
    assert p[30, 0] > (p[36, 0] + p[45, 0]) / 2
    # pitch > 0: looking up, the nose tip rises towards the eye line
    assert (model_points68(20, 0, 0)[30, 1] - model_points68(20, 0, 0)[36, 1]) > \
        (model_points68(20, 20, 0)[30, 1] - model_points68(20, 20, 0)[36, 1])
    # roll > 0: eye line tilts clockwise in the image (right corner lower), like crop.eye_line_angle
    p = model_points68(0, 0, 10)
    assert p[45, 1] > p[36, 1]


@pytest.mark.parametrize("ypr", [(0, 0, 0), (35, 0, 0), (-30, 15, 5), (10, -20, -15)])
def test_pose_estimator_recovers_pose_from_noisy_points(ypr):
    est = PoseEstimator()
    pose = est.estimate(model_points68(*ypr, noise=0.5), SIZE)
    assert pose.euler_deg == pytest.approx(ypr, abs=3.0)
    assert pose.translation[2] == pytest.approx(600, rel=0.05)
    assert pose.reprojection_error < 1.5
    w, x, y, z = pose.quaternion
    assert w * w + x * x + y * y + z * z == pytest.approx(1.0)


def test_pose_estimator_tracks_through_a_sequence_without_quaternion_flips():
    est = PoseEstimator()
    prev = None
    # sweep the head through frontal, where the rotation vector crosses theta = pi and may flip sign
    for i, yaw in enumerate(np.linspace(-30, 30, 41)):
        pose = est.estimate(model_points68(yaw, 3 * np.sin(i / 5), 2, noise=0.3, seed=i), SIZE)
        assert pose.euler_deg[0] == pytest.approx(yaw, abs=3.0)
        if prev is not None:
            assert float(np.dot(pose.quaternion, prev)) > 0.9
        prev = pose.quaternion


def test_pose_estimator_recovers_after_a_jump_and_reset():
    est = PoseEstimator()
    est.estimate(model_points68(-30, 0, 0), SIZE)
    pose = est.estimate(model_points68(35, -10, 0), SIZE)   # far from the previous pose
    assert pose.euler_deg[0] == pytest.approx(35, abs=3.0)
    est.reset()
    assert est.estimate(model_points68(5, 5, 5), SIZE).euler_deg == pytest.approx((5, 5, 5), abs=3.0)


def test_pose_options_are_validated():
    with pytest.raises(ValueError):
        PoseEstimator(PoseOptions(points=(30, 8)))
    assert set(DEFAULT_POSE_POINTS) <= set(FACE_MODEL_MM)
