"""The renderer: shapes, determinism, and labels landing on the features they name."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from facemocap.synth import Expression, FaceParams, render, sample_face


def test_render_shapes_and_types():
    rng = np.random.default_rng(0)
    img, pts, info = render(sample_face(rng), width=160, height=120, face_px=70, rng=rng)
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    assert pts.shape == (68, 2) and pts.dtype == np.float32
    for key in ("yaw", "pitch", "roll", "eye_open_left", "eye_open_right", "jaw_open", "smile", "brow"):
        assert key in info


def test_same_params_same_image():
    p = sample_face(np.random.default_rng(3))
    a = render(p, rng=np.random.default_rng(9))
    b = render(p, rng=np.random.default_rng(9))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_face_px_and_center_place_the_box():
    p = sample_face(np.random.default_rng(5))
    _, pts, _ = render(p, width=200, height=150, face_px=64, center=(80, 70))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    assert hi[0] - lo[0] == pytest.approx(64, abs=0.01)
    assert (lo + hi) / 2 == pytest.approx(np.array([80, 70]), abs=0.01)


def test_closed_eye_lids_coincide_and_open_eye_lids_do_not():
    closed = FaceParams(expression=Expression(eye_open_left=0.0, eye_open_right=1.0))
    _, pts, _ = render(closed)
    np.testing.assert_allclose(pts[37], pts[41], atol=1e-3)
    np.testing.assert_allclose(pts[38], pts[40], atol=1e-3)
    assert np.linalg.norm(pts[43] - pts[47]) > 2.0


def test_a_shut_eyes_lashes_hang_below_the_lid_line_as_one_dark_fringe():
    """Real shut eyes show a thick band of lashes under the lid line and smooth lid skin above (d3's
    closures, session 30); longer lashes hang further."""
    def column(lashes):
        base = FaceParams(expression=Expression(eye_open_left=0.0, eye_open_right=0.0))
        img, pts, _ = render(replace(base, look=replace(base.look, lashes=lashes)), 640, 480, face_px=420)
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(float)
        width = np.linalg.norm(pts[39] - pts[36])
        x = int(pts[[37, 38, 40, 41], 0].mean())
        line = pts[[40, 41], 1].mean()
        return lambda f: gray[int(line + f * width), x - 2:x + 3].mean()
    short, long_ = column(0.2), column(1.0)
    for at in (short, long_):
        assert at(0.06) < at(0.3) - 60        # the fringe under the line, against the cheek below
    assert long_(0.12) < short(0.12) - 30


def test_open_jaw_separates_inner_lips():
    _, shut, _ = render(FaceParams())
    _, open_, _ = render(FaceParams(expression=Expression(jaw_open=1.0)))
    assert np.linalg.norm(shut[62] - shut[66]) < 0.05
    assert np.linalg.norm(open_[62] - open_[66]) > 8.0


def test_yaw_puts_far_jaw_points_on_the_visible_silhouette():
    """Turned to the image's right (yaw > 0), the image-right jaw is the far side and follows the
    silhouette: its points lie outside the far eye corner; the near side's ear-level points come
    toward the face's centre."""
    _, front, _ = render(FaceParams())
    _, turned, _ = render(FaceParams(yaw=35))
    # Far side (image right when the nose turns right): jaw points outside the outer eye corner 45.
    assert np.all(turned[14:17, 0] > turned[45, 0])
    assert np.all(np.diff(turned[9:14, 0]) > 0)          # the far outline widens from the chin up
    # Near side: the ear-level jaw points move toward the face centre as the head turns away from them.
    width_front = front[16, 0] - front[0, 0]
    width_turned = turned[16, 0] - turned[0, 0]
    assert width_turned < width_front


def test_jaw_labels_are_on_the_rendered_outline():
    """At a turned pose, the far-side jaw points sit on the face/background boundary."""
    p = FaceParams(yaw=45, scene=replace(FaceParams().scene, background="plain"))
    img, pts, _ = render(p, 200, 200, face_px=110)
    bg = img[2, 2].astype(int)
    for k in (10, 11, 12):          # below the ear, above the neck: background just outside
        x, y = int(round(pts[k, 0])), int(round(pts[k, 1]))
        inside = np.abs(img[y, x - 3].astype(int) - bg).sum() > 30
        outside = np.abs(img[y, x + 3].astype(int) - bg).sum() <= 30
        assert inside and outside, (k, pts[k])


def test_brows_are_on_their_upper_edge_and_real_proportions():
    """Mean face, frontal: mouth width / eye-corner distance and brow peak height as measured on
    real 300-W faces (0.65 and 0.27, docs/renderer.md)."""
    _, pts, _ = render(FaceParams(), 300, 300, face_px=180)
    eye = np.linalg.norm(pts[45] - pts[36])
    mouth = np.linalg.norm(pts[54] - pts[48])
    corners = pts[[36, 39, 42, 45], 1].mean()
    peak = corners - pts[[19, 24], 1].mean()
    assert 0.57 < mouth / eye < 0.65
    assert 0.24 < peak / eye < 0.30


def test_smile_widens_and_lifts_the_mouth_corners():
    _, neutral, _ = render(FaceParams())
    _, smile, _ = render(FaceParams(expression=Expression(smile=1.0)))
    assert smile[54, 0] - smile[48, 0] > neutral[54, 0] - neutral[48, 0] + 2
    assert smile[48, 1] < neutral[48, 1] - 2 and smile[54, 1] < neutral[54, 1] - 2


def test_a_smile_lifts_the_lower_lids_and_leaves_the_upper_ones():
    _, neutral, _ = render(FaceParams())
    _, smile, _ = render(FaceParams(expression=Expression(smile=1.0)))
    for up, low in ((37, 41), (38, 40), (43, 47), (44, 46)):
        assert abs(smile[up, 1] - neutral[up, 1]) < 0.2                       # the upper lid stays
        assert smile[low, 1] < neutral[low, 1] - 0.5                          # the lower lid rises
        assert smile[low, 1] - smile[up, 1] > 0.4 * (neutral[low, 1] - neutral[up, 1])   # narrowed, not shut
    _, frown, _ = render(FaceParams(expression=Expression(smile=-0.6)))
    np.testing.assert_allclose(frown[36:48], neutral[36:48], atol=1e-3)         # a frown does not


def test_a_toothy_smile_shows_a_band_of_teeth_between_the_lips():
    """Lips parted over closed teeth (a broad smile) open about 12 mm, as real ones do, and what shows
    between them is teeth (bright), all the way from the upper inner lip to the lower one."""
    p = FaceParams(expression=Expression(smile=1.0, lip_part=1.0))
    img, pts, _ = render(p, 240, 240, face_px=140)
    eye_corners = np.linalg.norm(pts[36] - pts[45])
    gaps = np.linalg.norm(pts[[61, 62, 63]] - pts[[67, 66, 65]], axis=1) / eye_corners
    assert gaps.min() > 0.1
    gray = img.astype(float).mean(axis=2)
    cheek = gray[int(round((pts[2, 1] + pts[31, 1]) / 2)), int(round((pts[2, 0] + pts[31, 0]) / 2))]
    for t in (0.25, 0.5, 0.75):   # down the middle, from the upper inner lip toward the lower
        x, y = pts[62] + t * (pts[66] - pts[62])
        assert gray[int(round(y)), int(round(x))] > cheek


def test_raised_brows_move_up_and_eyes_stay():
    _, neutral, _ = render(FaceParams())
    _, raised, _ = render(FaceParams(expression=Expression(brow_left=1.0, brow_right=1.0)))
    # The tight box is re-centred, so compare positions relative to the nose tip.
    neutral, raised = neutral - neutral[30], raised - raised[30]
    assert np.all(raised[17:27, 1] < neutral[17:27, 1] - 1.5)
    np.testing.assert_allclose(raised[36:48], neutral[36:48], atol=0.5)


def test_sampled_faces_cover_the_hard_cases():
    rng = np.random.default_rng(0)
    ps = [sample_face(rng) for _ in range(400)]
    closed = np.mean([min(p.expression.eye_open_left, p.expression.eye_open_right) < 0.1 for p in ps])
    open_mouth = np.mean([p.expression.jaw_open > 0.3 for p in ps])
    smiles = np.mean([p.expression.smile > 0.3 for p in ps])
    yaw = np.array([p.yaw for p in ps])
    assert closed > 0.15 and open_mouth > 0.25 and smiles > 0.25
    assert yaw.min() < -60 and yaw.max() > 60


def test_synthetic_face_loops_and_tells_the_truth():
    from facemocap.synth import SyntheticFace

    sf = SyntheticFace(width=320, height=240, fps=10, seed=1, loop_seconds=6.0)
    img, truth = sf.frame(3)
    again, truth2 = sf.frame(3 + sf.frames)
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    assert np.array_equal(img, again) and np.array_equal(truth["landmarks"], truth2["landmarks"])
    assert truth["landmarks"].shape == (68, 2)
    for key in ("yaw", "pitch", "roll", "eye_open_left", "eye_open_right", "jaw_open", "blink", "wink_left", "wink_right"):
        assert key in truth
    # The first blink of the loop: both eyes closed, lids together, flagged.
    k = int(round((SyntheticFace.BLINKS[0] + 0.1) * sf.fps))
    _, blink = sf.frame(k)
    assert blink["blink"] and blink["eye_open_left"] < 0.2
    lm = blink["landmarks"]
    assert np.linalg.norm(lm[37] - lm[41]) < 0.5 and np.linalg.norm(lm[44] - lm[46]) < 0.5


def test_synthetic_face_disk_cache_round_trip(tmp_path):
    from facemocap.synth import SyntheticFace

    a = SyntheticFace(width=160, height=120, fps=10, seed=2, loop_seconds=0.3, cache_dir=tmp_path)
    frames = [a.frame(i) for i in range(a.frames)]           # the full pass writes the cache
    assert list(tmp_path.glob("synthface-*.npz"))
    b = SyntheticFace(width=160, height=120, fps=10, seed=2, loop_seconds=0.3, cache_dir=tmp_path)
    assert len(b._cache) == b.frames                          # loaded, nothing to render
    for i, (img, truth) in enumerate(frames):
        img2, truth2 = b.frame(i)
        assert np.array_equal(img, img2)
        assert np.array_equal(truth["landmarks"], truth2["landmarks"]) and truth["blink"] == truth2["blink"]


def test_a_disk_cache_from_another_renderer_is_not_reused(tmp_path, monkeypatch):
    import facemocap.synth.animation as animation

    a = animation.SyntheticFace(width=160, height=120, fps=10, seed=2, loop_seconds=0.3, cache_dir=tmp_path)
    for i in range(a.frames):                                 # the full pass writes the cache
        a.frame(i)
    assert list(tmp_path.glob("synthface-*.npz"))
    monkeypatch.setattr(animation, "renderer_digest", lambda: "another renderer")
    b = animation.SyntheticFace(width=160, height=120, fps=10, seed=2, loop_seconds=0.3, cache_dir=tmp_path)
    assert len(b._cache) == 0


def test_labels_sit_on_what_they_name_in_the_image():
    """Open mouth: between the inner lips is the dark cavity. Open eyes: between the lids is the eye
    (darker than the cheek below it, the iris faces the camera)."""
    p = FaceParams(expression=Expression(jaw_open=0.8))
    img, pts, _ = render(p, 240, 240, face_px=140)
    gray = img.astype(float).mean(axis=2)
    at = lambda xy: gray[int(round(xy[1])), int(round(xy[0]))]  # noqa: E731
    cheek = at((pts[2] + pts[31]) / 2)
    cavity = at((pts[62] + pts[66]) / 2)
    assert cavity < 0.5 * cheek
    for up, low in ((37, 41), (38, 40), (43, 47), (44, 46)):
        assert at((pts[up] + pts[low]) / 2) < cheek


def test_roll_turns_the_eye_line():
    for roll in (-25.0, 20.0):
        _, pts, _ = render(FaceParams(roll=roll))
        d = pts[45] - pts[36]
        assert np.degrees(np.arctan2(d[1], d[0])) == pytest.approx(roll, abs=2.0)


def test_bad_sizes_are_refused():
    from facemocap.synth import SyntheticFace

    with pytest.raises(ValueError):
        SyntheticFace(width=10, height=10)
    with pytest.raises(ValueError):
        render(FaceParams(), width=0, height=160)


def _labels(p: FaceParams) -> np.ndarray:
    """The 68 labels ``render`` would give this face, before its pixel scaling, without rendering pixels."""
    from facemocap.synth.head import HeadShape
    from facemocap.synth.scene import _camera, landmarks_3d

    cam = _camera(p)
    return cam.project(landmarks_3d(HeadShape(p.identity), p.expression, cam.position))


def test_population_proportions_match_real_faces():
    """The shape prior the model learns: over sampled near-frontal faces, mouth width / eye-corner
    distance averages 0.65 and the brow peak 0.27 (real 300-W faces; a crude renderer had 0.555 and
    0.232 and the trained model inherited the bias)."""
    rng = np.random.default_rng(1)
    mouth, brow = [], []
    while len(mouth) < 150:
        p = sample_face(rng)
        if abs(p.yaw) > 20 or abs(p.pitch) > 20:
            continue
        q = _labels(p)
        d = q[45] - q[36]
        a = -np.arctan2(d[1], d[0])
        q = q @ np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]).T
        eye = np.linalg.norm(q[45] - q[36])
        mouth.append(np.linalg.norm(q[54] - q[48]) / eye)
        brow.append((q[[36, 39, 42, 45], 1].mean() - q[[19, 24], 1].mean()) / eye)
    assert np.mean(mouth) == pytest.approx(0.65, abs=0.025)
    assert np.mean(brow) == pytest.approx(0.271, abs=0.02)


def test_jaw_outline_matches_the_real_mean_face():
    """Seen frontally through the perspective camera, the sampled population's jaw is as wide as real
    faces' (the mean 68-point face of LFW photos: OpenFace's alignment template, in the eye-corner
    frame): before session 7 perspective made it 7-16 % narrower, and the model spread the eyes and
    lowered the jaw of real faces, wider for their eyes (docs/renderer.md). Since session 31 the jaw's ends
    sit 0.035 U above the template's: given the eyes and nose, AFW's labels put them there (synth/head.py,
    _JAW_Y; docs/model.md, session 31)."""
    rng = np.random.default_rng(2)
    half_width, ends = [], []
    for _ in range(300):
        q = _labels(replace(sample_face(rng), yaw=0.0, pitch=0.0, roll=0.0))
        centre, eye = (q[36] + q[45]) / 2, np.linalg.norm(q[45] - q[36])
        q = (q - centre) / eye                       # no roll at a frontal pose: the eye line is level
        half_width.append((np.abs(q[[0, 2, 4, 6], 0]) + np.abs(q[[16, 14, 12, 10], 0])) / 2)
        ends.append((q[0, 1] + q[16, 1]) / 2)
    template = np.array([0.841, 0.815, 0.684, 0.389])   # jaw points 0, 2, 4, 6 (and mirrors)
    assert np.median(half_width, axis=0) == pytest.approx(template, rel=0.03)
    assert abs(np.median(ends) - (0.009 - 0.035)) < 0.01   # the jaw's ends just above eye level


def test_the_chin_sits_in_front_of_the_eye_corners_and_turns_with_the_nose():
    """The soft-tissue chin lies near the vertical through the nasion: the 300-W chin point is a
    little in front of the outer eye corners (it sat 0.145 U behind them before session 9), so a
    turned face's chin shifts sideways the way its nose does, as on real photos (docs/model.md)."""
    from facemocap.synth.head import HeadShape
    from facemocap.synth.scene import landmarks_3d

    p = FaceParams()
    lm = landmarks_3d(HeadShape(p.identity), p.expression, np.array([0.0, 0.3, -20.0]))
    eye_z = (lm[36, 2] + lm[45, 2]) / 2
    assert 0.0 < eye_z - lm[8, 2] < 0.12          # z grows away from the camera
    assert eye_z - lm[30, 2] > 0.3                 # the nose tip is far ahead of both
    rng = np.random.default_rng(4)
    nose, chin = [], []
    while len(nose) < 200:
        p = sample_face(rng)
        if abs(p.yaw) > 45 or p.expression.jaw_open > 0.1 or p.expression.lip_part > 0.3:
            continue
        q = _labels(p)
        centre, axis = (q[36] + q[45]) / 2, q[45] - q[36]
        axis /= np.linalg.norm(axis) ** 2           # eye-corner frame: x along the eye line, unit = their distance
        nose.append((q[30] - centre) @ axis)
        chin.append((q[8] - centre) @ axis)
    assert np.polyfit(nose, chin, 1)[0] > 0.1


def test_the_midline_in_front_of_the_eye_corners_has_real_faces_depths():
    """Session 16: the nose and the upper lip stand as far in front of the outer eye corners as on
    MediaPipe's canonical face mesh (nose tip 0.48 U, subnasale 0.32, upper lip 0.32, dorsum halfway
    0.46) and, since session 17, the lower lip and the chin's underside too (lower lip 0.27, menton
    0.12); the first design (midface 0) was 0.03-0.10 U shallower, and the points it left alone (the
    nasion, the mouth corners, the inner lips, the jaw beside the chin) stay where they were."""
    from facemocap.synth.head import HeadShape, Identity
    from facemocap.synth.scene import landmarks_3d

    def ahead(midface):
        lm = landmarks_3d(HeadShape(Identity(midface=midface)), Expression(), np.array([0.0, 0.3, -20.0]))
        return (lm[36, 2] + lm[45, 2]) / 2 - lm[:, 2]    # z grows away from the camera

    new, old = ahead(1.0), ahead(0.0)
    assert new[30] == pytest.approx(0.485, abs=0.02) and new[33] == pytest.approx(0.32, abs=0.02)
    assert new[51] == pytest.approx(0.31, abs=0.02) and new[29] == pytest.approx(0.46, abs=0.02)
    assert new[57] == pytest.approx(0.27, abs=0.02) and new[8] == pytest.approx(0.10, abs=0.025)
    assert np.all(new[[29, 30, 33, 51, 57]] - old[[29, 30, 33, 51, 57]] > 0.04) and new[8] - old[8] > 0.02
    for k in (27, 48, 54, 62, 66, 7, 9):
        assert new[k] == pytest.approx(old[k], abs=0.01)


def test_lookalike_changes_only_its_oval():
    from facemocap.synth.occluders import draw_lookalike
    img = np.full((96, 96, 3), 128, np.uint8)
    a = draw_lookalike(img, (48.0, 48.0), 40.0, (0.6, 0.7, 0.9), np.random.default_rng(3))
    b = draw_lookalike(img, (48.0, 48.0), 40.0, (0.6, 0.7, 0.9), np.random.default_rng(3))
    assert a.dtype == np.uint8 and a.shape == img.shape and np.array_equal(a, b)
    assert np.abs(a[38:58, 38:58].astype(int) - 128).mean() > 5      # the oval is drawn
    assert np.array_equal(a[:8, :8], img[:8, :8])                    # far outside it, nothing changes


def test_every_hand_pose_lands_on_the_face_lit_by_the_scene_light():
    """``draw_hand``: each pose covers part of the face, and the hand is shaded with the scene's own
    light, so a dimmer light makes a darker hand and it is about as bright as the face beside it (the
    hand before session 12 kept its brightness whatever the light)."""
    from facemocap.synth.occluders import HAND_POSES, draw_hand
    from facemocap.synth.scene import light_of
    p = FaceParams()
    face, pts, _ = render(p, 160, 160, face_px=80)
    face = face.astype(np.float32) / 255.0
    light = light_of(p.lighting)
    dim = replace(light, color=light.color * 0.4, ambient=light.ambient * 0.4)
    (x0, y0), (x1, y1) = pts.min(axis=0).astype(int), pts.max(axis=0).astype(int)
    skin = face[y0:y1, x0:x1].mean()
    for pose in HAND_POSES:
        lit, cover = draw_hand(face, pts, p.look.skin, np.random.default_rng(1), light, pose)
        dimmed, same = draw_hand(face, pts, p.look.skin, np.random.default_rng(1), dim, pose)
        assert np.array_equal(cover, same)
        assert cover[y0:y1, x0:x1].mean() > 0.03, pose             # it is at the face
        hand = cover > 0.99
        assert dimmed[hand].mean() < 0.6 * lit[hand].mean(), pose
        if pose not in ("microphone", "phone"):                     # skin, not what it holds
            assert 0.6 < lit[hand].mean() / skin < 1.6, pose


def _background_beside(img: np.ndarray, pts: np.ndarray, jaw_points) -> list[bool]:
    """For each jaw point, whether the pixel 3 px outside it (away from the midline) is the plain
    background of the image's corner."""
    bg = img[2, 2].astype(int)
    return [bool(np.abs(img[int(round(pts[k, 1])), int(round(pts[k, 0])) + (-3 if k < 8 else 3)].astype(int) - bg).sum() <= 30)
            for k in jaw_points]


def test_a_full_face_keeps_its_jaw_points_on_the_jaw_line_inside_its_outline():
    """Fullness (jowls, a double chin) widens the outline and hangs the chin lower, while the jaw
    points stay on the lean face's jaw line, where 300-W annotators put them on full faces: a model
    that saw only lean renders put full real faces' jaws on their silhouettes (docs/renderer.md)."""
    from facemocap.synth.head import HeadShape
    from facemocap.synth.scene import landmarks_3d

    lean = FaceParams(scene=replace(FaceParams().scene, background="plain"))
    full = replace(lean, identity=replace(lean.identity, fullness=1.0))
    cam = np.array([0.0, 0.3, -20.0])
    a, b = (landmarks_3d(HeadShape(p.identity), p.expression, cam) for p in (lean, full))
    np.testing.assert_allclose(b[:17], a[:17], atol=1e-9)          # the jaw line does not move
    np.testing.assert_allclose(b[17:, :2], a[17:, :2], atol=0.01)  # nor the rest, seen frontally
    (img_a, pts_a, _), (img_b, pts_b, _) = (render(p, 200, 200, face_px=110) for p in (lean, full))
    np.testing.assert_allclose(pts_b, pts_a, atol=0.1)            # pixels (mouth corners ride the cheeks)
    lower_cheeks = (3, 4, 12, 13)                                 # above the neck
    assert all(_background_beside(img_a, pts_a, lower_cheeks))    # lean: the label is the outline
    assert not any(_background_beside(img_b, pts_a, lower_cheeks))  # full: the face goes on
    rng = np.random.default_rng(5)
    share = np.mean([sample_face(rng).identity.fullness > 0 for _ in range(300)])
    assert 0.3 < share < 0.5


def test_a_beard_with_volume_hides_the_jaw_line_and_leaves_the_labels_on_it():
    """A full beard stands off the jaw: the outline beside the lower cheeks is beard, while the jaw
    points (and every other label) stay where they are on the skin, as 300-W annotators place them."""
    shaven = FaceParams(scene=replace(FaceParams().scene, background="plain"),
                        look=replace(FaceParams().look, facial_hair="beard"))
    bearded = replace(shaven, look=replace(shaven.look, beard_volume=0.25))
    (img_a, pts_a, _), (img_b, pts_b, _) = (render(p, 200, 200, face_px=110) for p in (shaven, bearded))
    np.testing.assert_allclose(pts_b, pts_a, atol=1e-6)
    lower_cheeks = (4, 5, 11, 12)                                 # where the beard grows, above the neck
    assert all(_background_beside(img_a, pts_a, lower_cheeks))    # shaven: the label is the outline
    assert not any(_background_beside(img_b, pts_a, lower_cheeks))  # bearded: the beard goes on
    rng = np.random.default_rng(5)
    looks = [sample_face(rng).look for _ in range(400)]
    share = np.mean([lk.beard_volume > 0 for lk in looks])
    assert 0.05 < share < 0.2 and all(lk.facial_hair in ("beard", "goatee") for lk in looks if lk.beard_volume)



def test_photo_backgrounds_are_seeded_views_without_aliasing(tmp_path):
    """``backgrounds.photo``: a seed gives the same view, another seed another; gray photos are
    tinted. ``backgrounds.view``: a 1-px checkerboard shrunk 8x into a background comes out as its
    mean gray (read from a coarser pyramid level), not as moire; seen 1:1 it keeps its contrast."""
    from facemocap.synth import backgrounds

    cv2.imwrite(str(tmp_path / "checker.png"), (np.indices((512, 512)).sum(0) % 2 * 255).astype(np.uint8))
    photos = backgrounds.load_photos(tmp_path)
    assert len(photos) == 1 and [lv.shape[0] for lv in photos[0]] == [512, 256, 128, 64]
    views = [backgrounds.photo(96, 64, np.random.default_rng(s), photos) for s in (1, 1, 2)]
    assert views[0].shape == (64, 96, 3) and views[0].dtype == np.float32
    assert np.array_equal(views[0], views[1]) and not np.array_equal(views[0], views[2])
    assert all(0.0 <= v.min() and v.max() <= 1.0 for v in views)
    tinted = [np.ptp(backgrounds.photo(64, 64, np.random.default_rng(s), photos), axis=2).mean() for s in range(20)]
    assert np.mean(tinted) > 0.02
    shrunk = backgrounds.view(photos[0], 64, 64, window=512, center=(256, 256), angle=30)
    sharp = backgrounds.view(photos[0], 64, 64, window=64, center=(256, 256))
    assert shrunk.std() < 0.05 < 0.4 < sharp.std()
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no photos"):
        backgrounds.load_photos(tmp_path / "empty")


def test_the_inner_corner_of_each_eye_is_pink_tissue_not_white():
    """The caruncle: the inner end of the opening turns pink, the rest of the white stays as it was."""
    base = FaceParams()
    plain = replace(base, look=replace(base.look, caruncle=0.0))
    pink = replace(base, look=replace(base.look, caruncle=0.2))
    img0, pts, _ = render(plain, 640, 480, face_px=420)
    img1, pts1, _ = render(pink, 640, 480, face_px=420)
    assert np.array_equal(pts, pts1)                        # labels do not move
    for outer, inner in ((36, 39), (45, 42)):
        def patch(img, t):
            x, y = pts[outer] + t * (pts[inner] - pts[outer])
            return img[int(y) - 1:int(y) + 2, int(x) - 1:int(x) + 2].reshape(-1, 3).astype(float).mean(0)
        b0, g0, r0 = patch(img0, 0.93)
        b1, g1, r1 = patch(img1, 0.93)
        assert r1 / g1 > r0 / g0 + 0.2 and g1 < g0 - 25     # white -> pink near the inner corner
        assert np.array_equal(patch(img0, 0.2), patch(img1, 0.2))   # the outer white untouched


def test_jaw_labels_converge_as_the_contour_is_traced_finer(monkeypatch):
    """The jaw labels must barely depend on how finely the contour is traced: on held-out faces whose
    turned or pitched outlines have spurs where the silhouette switches folds (synth-eval-v20's 25, 50,
    67, 88: the worst of 100 for session 20's labels), four times the sections moves no jaw point more
    than 10 % of the image's eye-corner distance (measured: 5.3, 2.7, 5.6, 2.3 %). With distance
    measured along the trace itself (session 20's code, 4 vs 16 sections) the worst moved 40 %."""
    from facemocap.synth import scene

    steps = scene.JAW_CONTOUR_STEPS
    worst = []
    for i in (25, 50, 67, 88):
        p = sample_face(np.random.default_rng([8000009, i]))
        monkeypatch.setattr(scene, "JAW_CONTOUR_STEPS", steps)
        q = _labels(p)
        monkeypatch.setattr(scene, "JAW_CONTOUR_STEPS", 4 * steps)
        fine = _labels(p)
        worst.append(np.linalg.norm(q[:17] - fine[:17], axis=1).max() / np.linalg.norm(q[45] - q[36]))
    assert max(worst) < 0.10, np.round(worst, 3)


def test_jaw_points_keep_their_place_along_the_visible_contour():
    """300-W's jaw points are semi-landmarks: a turned face's points lie where, along the visible contour
    from the jaw's end to the chin, they lie in the frontal view (session 20; AFW's turned faces had
    their silhouette-side labels up to 0.2 eye-corner distances above a fixed-height march). Frontal
    labels are the fixed-height march's; at 40 degrees of yaw the silhouette side's mid-chain points
    sit higher than it, the near side's lower."""
    from facemocap.synth.head import HeadShape, jaw_candidates
    from facemocap.synth.scene import JAW_CONTOUR_CANDIDATES, _camera, _jaw_surface, _march

    rng = np.random.default_rng(7)
    lift, drop = [], []
    for _ in range(12):
        p = sample_face(rng)
        p = replace(p, yaw=0.0, pitch=0.0, roll=0.0)
        lean = HeadShape(p.identity).lean()
        fixed = lambda cam: cam.project(_march(*_jaw_surface(lean, p.expression, *jaw_candidates(lean, JAW_CONTOUR_CANDIDATES)),
                                                   cam.position))
        cam = _camera(p)
        np.testing.assert_allclose(_labels(p)[:17], fixed(cam), atol=1e-9)
        t = replace(p, yaw=40.0)
        cam = _camera(t)
        q, old = _labels(t), fixed(cam)
        iod = np.linalg.norm(q[45] - q[36])
        far = slice(11, 14) if q[30, 0] > (q[36, 0] + q[45, 0]) / 2 else slice(3, 6)
        near = slice(3, 7) if far.start == 11 else slice(10, 14)
        lift.append((old[far, 1] - q[far, 1]).mean() / iod)      # image y grows downwards
        drop.append((q[near, 1] - old[near, 1]).mean() / iod)
    assert np.mean(lift) > 0.08 and np.mean(drop) > 0.02


def test_headwear_frames_the_face_and_leaves_the_labels_and_features_alone():
    """Caps, knitted hats, brims and hoods (real photos frame many faces in them) cover the crown, or
    the head's sides in a hood, in their own colour; labels and the face between brows and chin stay."""
    bare = FaceParams(scene=replace(FaceParams().scene, background="plain"))
    img_a, pts_a, _ = render(bare, 200, 200, face_px=90)
    red = (0.1, 0.1, 0.85)                                        # BGR
    for kind in ("cap", "beanie", "brim", "hood"):
        worn = replace(bare, look=replace(bare.look, headwear=kind, headwear_color=red, headwear_edge=-0.75,
                                          brim=0.6 if kind in ("cap", "brim") else 0.0, headwear_fit=0.15 if kind == "hood" else 0.05))
        img_b, pts_b, _ = render(worn, 200, 200, face_px=90)
        np.testing.assert_allclose(pts_b, pts_a, atol=1e-6)
        brows_top = pts_a[17:27, 1].min()
        crown = img_b[int(brows_top - 0.6 * (pts_a[:, 0].max() - pts_a[:, 0].min())), int(pts_a[27, 0])].astype(int)
        assert crown[2] > 120 and crown[0] < 90, (kind, crown)                 # red above the forehead
        face = [30, 33, 51, 57, 62, 66]                                           # nose, lips
        diff = [np.abs(img_b[int(pts_a[k, 1]), int(pts_a[k, 0])].astype(int) - img_a[int(pts_a[k, 1]), int(pts_a[k, 0])]).sum()
                for k in face]
        assert max(diff) <= 30, (kind, diff)
        beside = _background_beside(img_b, pts_a, (3, 13))      # (2 and 14 have the ears beside them)
        assert not any(beside) if kind == "hood" else all(beside), kind          # only a hood hides the jaw's ends
    rng = np.random.default_rng(3)
    looks = [sample_face(rng).look for _ in range(600)]
    share = np.mean([lk.headwear != "none" for lk in looks])
    assert 0.2 < share < 0.4 and {lk.headwear for lk in looks} == {"none", "cap", "beanie", "brim", "hood"}
    long = [lk for lk in looks if lk.hair_style == "long"]
    assert 0.25 < np.mean([lk.hair_open < 68 for lk in long]) < 0.55           # hair falling beside the cheeks


def test_an_open_mouth_is_a_lens_joined_at_its_corners_not_a_box():
    """The lower lip takes less of the jaw's turn toward the inner corners (HeadShape.lip_taper), as real lips
    stay joined there; until session 30 the whole lower lip turned with the jaw and the opening had straight sides."""
    from facemocap.synth.head import HeadShape, Identity
    head = HeadShape(Identity())
    e = Expression(jaw_open=0.8)

    def opening(t: float) -> float:
        x = np.array([t * head.mouth_xs])
        y = head.slit_y(x)
        edges = []
        for side, w in ((-1e-4, 0.0), (1e-4, 1.0)):              # the upper and the lower lip's edge, as _mouth_window
            p, xc = head.points(head.theta_of_x(x, y + side), y + side)
            edges.append(head.deform(p, xc, y + side, e, np.full(1, w))[0])
        return float(np.linalg.norm(edges[1] - edges[0]))

    middle = opening(0.0)
    assert middle > 0.1                                          # U: the jaw has opened the mouth
    assert opening(0.3) > 0.9 * middle                           # near the middle, nearly all of it
    assert opening(0.9) < 0.4 * middle                           # near the corners, little
    assert opening(1.0) < 0.02 * middle                          # joined at the inner corners


def test_a_turned_heads_far_eye_is_reported_hidden_and_its_near_eye_seen():
    """``info["landmarks_seen"]``: the far eye of a head turned 55 degrees lies behind the nose (the eye task
    makes such crops negatives, render_dataset --hidden-eyes); a frontal face shows both eyes."""
    base = replace(sample_face(np.random.default_rng(5)), pitch=0.0, roll=0.0)
    seen = {yaw: render(replace(base, yaw=yaw), width=200, height=200, face_px=120)[2]["landmarks_seen"]
            for yaw in (0.0, 55.0, -55.0)}
    assert seen[0.0][36:48].all()
    assert seen[55.0][36:42].all() and seen[55.0][42:48].sum() < 3       # points 42-47 turn away with +yaw
    assert seen[-55.0][42:48].all() and seen[-55.0][36:42].sum() < 3
    assert seen[0.0][48:60].all()                                          # the outer lips face the camera too


def test_a_squinting_wink_narrows_the_open_eye_and_is_still_a_wink():
    from facemocap.synth import SyntheticFace
    plain, squint = SyntheticFace(seed=0), SyntheticFace(seed=0, wink_squint=0.5)
    (start, side), = [w for w in SyntheticFace.WINKS if w[1] == "left"]
    i = int(round((start + 0.3) * plain.fps))                 # the left wink at its height
    a, b = plain.state(i), squint.state(i)
    assert a["eye_open_left"] == b["eye_open_left"] < 0.2
    assert a["eye_open_right"] == 1.0 and b["eye_open_right"] == pytest.approx(0.5, abs=0.01)
    assert b["eye_open_left"] < 0.2 <= b["eye_open_right"]           # the truth's wink test (SyntheticFace.frame)
    assert plain.state(0) == squint.state(0)                  # nothing else moves
    with pytest.raises(ValueError, match="wink_squint"):
        SyntheticFace(wink_squint=0.9)


def test_a_long_closure_with_one_eye_leading_is_one_blink_in_the_truth():
    # d3's closures at 56 and 210: eyes kept shut for seconds with the head bowed, one eye read shut 0.2 s before
    # the other. The appended segment makes one; the truth calls it a blink from the first eye's closing.
    from facemocap.synth import SyntheticFace
    plain, long = SyntheticFace(seed=0, fps=30), SyntheticFace(seed=0, fps=30, closure_lead=0.2)
    assert long.frames == plain.frames + int(SyntheticFace.CLOSURE_SECONDS * 30)
    assert all(plain.state(i) == long.state(i) for i in range(0, plain.frames, 7))   # the loop itself is unchanged
    states = [long.state(i) for i in range(plain.frames, long.frames)]
    shut_l = [i for i, s in enumerate(states) if s["eye_open_left"] < 0.2]
    shut_r = [i for i, s in enumerate(states) if s["eye_open_right"] < 0.2]
    assert shut_l[0] + 6 == shut_r[0] and shut_l[-1] == shut_r[-1]          # left 0.2 s first; both reopen together
    assert len(shut_r) / 30 > 1.2                                            # shut together for seconds, not a blink's 0.1
    assert min(s["pitch"] for s in states) < plain.state(0)["pitch"] - 20   # the head bows
    assert SyntheticFace(seed=1, closure_lead=0.2).state(plain.frames + shut_l[0])["eye_open_right"] < 0.2  # odd: right
    from facemocap.synth.animation import closure_flags
    assert not any(closure_flags(s)["wink_left"] or closure_flags(s)["wink_right"] for s in states)
    flags = [closure_flags(s)["blink"] for s in states]
    first, last = flags.index(True), len(flags) - 1 - flags[::-1].index(True)
    assert all(flags[first:last + 1]) and first == shut_l[0]                # one unbroken blink episode
    assert long.state(long.frames) == long.state(0)                          # still a seamless loop
    with pytest.raises(ValueError, match="closure_lead"):
        SyntheticFace(closure_lead=1.0)


def test_a_wink_that_runs_into_a_long_closure_is_a_wink_and_then_a_blink_in_the_truth():
    # d3's wink at 31-52, its eye open again at 53-55 (read part way open by the 112 px models), then both eyes shut
    # for seconds from 56 (docs/capture.md (14)). The appended segment makes one; the truth calls it a wink, then a blink.
    from facemocap.synth import SyntheticFace
    from facemocap.synth.animation import closure_flags
    plain, face = SyntheticFace(seed=0, fps=30), SyntheticFace(seed=0, fps=30, wink_reopen=0.5)
    assert face.frames == plain.frames + int(SyntheticFace.CLOSURE_SECONDS * 30)
    assert all(plain.state(i) == face.state(i) for i in range(0, plain.frames, 7))   # the loop itself is unchanged
    states = [face.state(i) for i in range(plain.frames, face.frames)]
    flags = [closure_flags(s) for s in states]
    wink = [i for i, f in enumerate(flags) if f["wink_left"]]                          # even seed: the left eye winks
    blink = [i for i, f in enumerate(flags) if f["blink"]]
    assert not any(f["wink_right"] for f in flags) and wink == list(range(wink[0], wink[-1] + 1))
    assert blink == list(range(blink[0], blink[-1] + 1)) and wink[-1] < blink[0]
    assert len(wink) / 30 > 0.6 and len(blink) / 30 > 1.0                           # a wink, then seconds shut
    between = states[wink[-1] + 1:blink[0]]
    assert 1 <= len(between) <= 4                                                   # open again about 0.1 s
    drooped = 1 - SyntheticFace.CLOSURE_DROOP
    assert max(s["eye_open_left"] for s in between) == pytest.approx(0.5 * drooped, abs=0.02)   # half way
    assert all(s["eye_open_right"] > 0.7 for s in states[wink[0]:wink[-1] + 1])    # the other eye open in the wink
    assert max(s["eye_open_right"] for s in states[blink[0] + 2:blink[-1]]) < 0.2   # ... and shut with it after
    assert min(s["pitch"] for s in states) < plain.state(0)["pitch"] - 20          # the head bows
    odd = SyntheticFace(seed=1, wink_reopen=0.5)
    assert closure_flags(odd.state(plain.frames + wink[0]))["wink_right"]          # odd: the right eye winks
    assert face.state(face.frames) == face.state(0)                                # still a seamless loop
    for bad in (1.0, -0.1):
        with pytest.raises(ValueError, match="wink_reopen"):
            SyntheticFace(wink_reopen=bad)
    with pytest.raises(ValueError, match="one, not both"):
        SyntheticFace(wink_reopen=0.5, closure_lead=0.2)


def test_the_truth_flags_the_loops_own_blinks_and_winks_as_it_always_did():
    # The flags now follow each closure's kind (closure_flags); on the loop without the long closure they must be
    # the old thresholds, or every earlier synthetic figure would move.
    from facemocap.synth import SyntheticFace
    from facemocap.synth.animation import closure_flags
    for face in (SyntheticFace(seed=0), SyntheticFace(seed=3, wink_squint=0.5)):
        kinds = set()
        for k in range(face.frames):
            s = face.state(k)
            l, r = s["eye_open_left"], s["eye_open_right"]
            flags = closure_flags(s)
            assert flags == {"blink": l < 0.2 and r < 0.2, "wink_left": l < 0.2 <= r, "wink_right": r < 0.2 <= l}
            kinds |= {n for n, v in flags.items() if v}
        assert kinds == {"blink", "wink_left", "wink_right"}


def test_sunglasses_darken_the_eyes_behind_them_and_leave_the_labels_and_the_rest():
    """Dark lenses (Scene.glasses_dark) darken the eye far more than clear ones; labels and the chin do not move."""
    base = FaceParams()
    clear = replace(base, scene=replace(base.scene, glasses=True, glasses_dark=0.0))
    dark = replace(base, scene=replace(base.scene, glasses=True, glasses_dark=0.9))
    img0, pts, _ = render(clear, 320, 320, face_px=200)
    img1, pts1, _ = render(dark, 320, 320, face_px=200)
    assert np.array_equal(pts, pts1)
    eye = lambda img: np.mean([img[int(y) - 2:int(y) + 3, int(x) - 2:int(x) + 3].mean()
                               for x, y in pts[36:48]])
    assert eye(img1) < 0.6 * eye(img0)
    chin = lambda img: img[int(pts[8][1]) - 12:int(pts[8][1]) - 4, int(pts[8][0]) - 4:int(pts[8][0]) + 4]
    assert np.array_equal(chin(img0), chin(img1))


def test_a_third_of_sampled_glasses_are_sunglasses():
    faces = [sample_face(np.random.default_rng(s)) for s in range(1500)]
    worn = [f.scene for f in faces if f.scene.glasses]
    dark = [s.glasses_dark for s in worn if s.glasses_dark]
    assert 0.25 < len(dark) / len(worn) < 0.42 and min(dark) >= 0.75
    assert not any(f.scene.glasses_dark for f in faces if not f.scene.glasses)
