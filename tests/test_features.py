import numpy as np
import pytest

from facemocap.server.features import (
    ARKIT_NAMES, FEATURE_NAMES, FeatureExtractor, LEFT_EYE, RIGHT_EYE, eye_aspect_ratio, openvhead_measures,
)


def face(eye_l=1.0, eye_r=1.0, gap=0.0, brow=0.0, brow_inner=0.0, smile=0.0, narrow=0.0,
         roll_deg=0.0, scale=1.0, shift=(320.0, 240.0)):
    """A schematic frontal 68-point face (outer eye corners 100 px apart), y down, with expression knobs:
    eye openness 0..1 per eye (l = the face's left = image right), inner-lip gap (px), brow raise (px),
    smile (corner lift px), narrow (mouth-width decrease px)."""
    p = np.zeros((68, 2))
    t = np.linspace(-1.2, 1.2, 17)
    p[0:17] = np.c_[75 * np.sin(t), 110 * np.cos(t) - 40]     # jaw, ear to ear through the chin
    ramp = np.linspace(0, 1, 5)
    p[17:22] = np.c_[np.linspace(-65, -15, 5), -36 - brow - brow_inner * ramp]         # face's right brow
    p[22:27] = np.c_[np.linspace(15, 65, 5), -36 - brow - brow_inner * ramp[::-1]]
    p[27:31] = np.c_[np.zeros(4), np.linspace(-5, 35, 4)]     # nose ridge
    p[31:36] = np.c_[np.linspace(-15, 15, 5), [42, 44, 45, 44, 42]]
    for start, cx, open_ in ((36, -35, eye_r), (42, 35, eye_l)):
        h = 6.0 * open_
        p[start:start + 6] = np.c_[cx + np.array([-15, -5, 5, 15, 5, -5]), [0, -h, -h, 0, h, h]]
    w = 50 - narrow
    p[48], p[54] = [-w / 2, 70 - smile], [w / 2, 70 - smile]
    p[49:54] = np.c_[np.linspace(-w / 3, w / 3, 5), [66, 64, 63, 64, 66]]
    p[55:60] = np.c_[np.linspace(w / 3, -w / 3, 5), [76, 79, 80, 79, 76]]
    p[60], p[64] = [-w / 2 + 4, 70 - smile], [w / 2 - 4, 70 - smile]
    p[61:64] = np.c_[np.linspace(-w / 5, w / 5, 3), np.full(3, 70 - gap / 2)]
    p[65:68] = np.c_[np.linspace(w / 5, -w / 5, 3), np.full(3, 70 + gap / 2)]
    a = np.radians(roll_deg)
    r = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return (p * scale) @ r.T + np.asarray(shift)


def test_openvhead_measures_match_the_seeds_formulas_on_known_distances():
    p = np.zeros((68, 2))
    p[27], p[8] = [0, 0], [0, 100]          # |P27-P8| = 100
    p[0], p[16] = [-50, 0], [50, 0]         # |P0-P16| = 100  -> d_ref = 100
    p[37], p[41], p[38], p[40] = [0, 0], [0, 20], [5, 0], [5, 20]      # lids 20 apart
    p[43], p[47], p[44], p[46] = [0, 0], [0, 10], [5, 0], [5, 10]      # lids 10 apart
    p[51], p[57] = [0, 0], [0, 30]
    p[60], p[64] = [0, 0], [40, 0]
    m = openvhead_measures(p)
    assert m["leftEyeWid"] == pytest.approx(6 * (40 / 200 - 0.02))
    assert m["rightEyeWid"] == pytest.approx(6 * (20 / 200 - 0.02))
    assert m["mouthWid"] == pytest.approx(1.27 * (0.30 - 0.13) + 0.02)
    assert m["mouthLen"] == pytest.approx(0.40)


def test_openvhead_measures_are_unclamped_and_scale_free():
    closed = openvhead_measures(face(eye_l=0.0, eye_r=0.0))
    assert closed["leftEyeWid"] < 0                      # 6*(0 - 0.02): the seed does not clamp
    a, b = openvhead_measures(face()), openvhead_measures(face(scale=2.3, roll_deg=20))
    assert a == pytest.approx(b)


def test_eye_aspect_ratio():
    p = face(eye_l=1.0, eye_r=0.5)
    assert eye_aspect_ratio(p, LEFT_EYE) == pytest.approx(12 / 30)
    assert eye_aspect_ratio(p, RIGHT_EYE) == pytest.approx(6 / 30)


def warm(fx, n=40, **kw):
    for i in range(n):
        fx.update(face(**kw), i / 30)


def test_neutral_face_gives_zero_expression_and_every_name():
    fx = FeatureExtractor()
    warm(fx)
    r = fx.update(face(), 2.0)
    assert set(r.values) == set(FEATURE_NAMES)
    for name in ARKIT_NAMES:
        assert 0.0 <= r.values[name] <= 1.0
        assert r.values[name] == pytest.approx(0.0, abs=1e-6), name
    assert r.events == []


@pytest.mark.parametrize("knobs, expect", [
    ({"eye_l": 0.0}, {"eyeBlinkLeft"}),
    ({"eye_r": 0.0}, {"eyeBlinkRight"}),
    ({"eye_l": 1.4, "eye_r": 1.4}, {"eyeWideLeft", "eyeWideRight"}),
    ({"gap": 30.0}, {"jawOpen"}),
    ({"smile": 8.0}, {"mouthSmileLeft", "mouthSmileRight"}),
    ({"narrow": 15.0}, {"mouthPucker"}),
    ({"narrow": 15.0, "gap": 25.0}, {"mouthFunnel", "jawOpen"}),
    ({"brow": 8.0}, {"browInnerUp", "browOuterUpLeft", "browOuterUpRight"}),
    ({"brow": -5.0}, {"browDownLeft", "browDownRight"}),
])
def test_each_expression_moves_its_own_features(knobs, expect):
    fx = FeatureExtractor()
    warm(fx)
    v = fx.update(face(**knobs, roll_deg=12, scale=1.7), 2.0).values
    for name in ARKIT_NAMES:
        if name in expect:
            assert v[name] > 0.4, (name, v[name])
        else:
            assert v[name] < 0.15, (name, v[name])


def test_eyebrow_raise_is_signed_relative_to_neutral():
    fx = FeatureExtractor()
    warm(fx)
    assert fx.update(face(brow=6.0), 2.0).values["browRaiseLeft"] == pytest.approx(0.06, abs=0.005)
    assert fx.update(face(brow=-4.0), 2.1).values["browRaiseRight"] == pytest.approx(-0.04, abs=0.005)


def run_eyes(fx, seq, t0=2.0):
    events = []
    for i, (l, r) in enumerate(seq):
        events += fx.update(face(eye_l=l, eye_r=r), t0 + i / 30).events
    return events


def test_blink_is_one_event_even_when_eyes_close_a_frame_apart():
    fx = FeatureExtractor()
    warm(fx)
    seq = [(1, 1), (0.1, 0.7), (0.0, 0.05), (0.0, 0.0), (0.5, 0.3), (1, 1), (1, 1)]
    assert run_eyes(fx, seq) == ["blink"]


def test_wink_needs_the_other_eye_open_and_a_minimum_duration():
    fx = FeatureExtractor()
    warm(fx)
    assert run_eyes(fx, [(1, 1)] + [(0.0, 1.0)] * 12 + [(1, 1)] * 3) == ["wink_left"]           # 0.4 s
    assert run_eyes(fx, [(1, 1)] + [(1.0, 0.0)] * 12 + [(1, 1)] * 3, t0=3) == ["wink_right"]
    assert run_eyes(fx, [(1, 1), (0.0, 1.0), (1, 1), (1, 1)], t0=4) == []     # a twitch, not a wink
    # Session 36: under wink_min_s (0.3 s) one eye shut alone is no wink; a blink covers an eye that long at most
    assert run_eyes(fx, [(1, 1)] + [(0.0, 1.0)] * 6 + [(1, 1)] * 3, t0=5) == []


def test_a_long_closure_that_one_eye_leads_by_a_fifth_of_a_second_is_a_blink():
    """d3's closure at 210: one eye read shut 0.2 s before the other, then both shut for seconds. With a wink decided
    0.12 s into a closure it was a wink on every take; the synthetic faces' closures like it (``closure_lead``) chose
    0.3 s (docs/model.md, session 36)."""
    fx = FeatureExtractor()
    warm(fx)
    lead = [(0.0, 0.75)] * 6                                                  # the other eye drooping, not shut
    assert run_eyes(fx, [(1, 1)] + lead + [(0.0, 0.0)] * 45 + [(1, 1)] * 3) == ["blink"]


def test_a_wink_that_runs_into_a_long_closure_is_a_wink_and_then_a_blink_with_blink_after_wink():
    """d3's wink at 31-52, its eye open again for three frames but read part way open, then both eyes shut from 56: the
    wink's episode never ends (the eye stays above open_at), so without ``blink_after_wink`` only the wink is reported
    (docs/capture.md (14))."""
    from facemocap.server.features import FeatureOptions
    # openness 0.6 is eyeBlink 0.57: the eye part way open again, still closed by the hysteresis
    seq = [(1, 1)] + [(0.0, 1.0)] * 15 + [(0.6, 1.0)] * 3 + [(0.0, 0.0)] * 30 + [(1, 1)] * 3
    fx = FeatureExtractor()
    warm(fx)
    assert run_eyes(fx, seq) == ["wink_left"]
    fx = FeatureExtractor(FeatureOptions(blink_after_wink=True))
    warm(fx)
    assert run_eyes(fx, seq) == ["wink_left", "blink"]
    # a blink is still one event however long, and a wink whose eye reopens is a wink only
    assert run_eyes(fx, [(1, 1)] + [(0.0, 0.05)] * 30 + [(1, 1)] * 3, t0=5) == ["blink"]
    assert run_eyes(fx, [(1, 1)] + [(0.0, 1.0)] * 12 + [(1, 1)] * 3, t0=7) == ["wink_left"]
    # ... and the wink's open eye squinting less than wink_margin from the shut one is a blink once, not one a frame
    squint_end = [(1, 1)] + [(0.0, 1.0)] * 12 + [(0.0, 0.05), (0.0, 0.5)] * 5 + [(1, 1)] * 3
    assert run_eyes(fx, squint_end, t0=9) == ["wink_left", "blink"]
    # (15): held, a moment of both eyes shut alike after a wink is no blink; seconds of it are, the count starting
    # again at each break
    fx = FeatureExtractor(FeatureOptions(blink_after_wink=True, blink_after_wink_hold_s=0.2))
    warm(fx)
    assert run_eyes(fx, squint_end) == ["wink_left"]
    assert run_eyes(fx, seq, t0=4) == ["wink_left", "blink"]
    assert run_eyes(fx, [(1, 1)] + [(0.05, 0.05)] * 12 + [(1, 1)] * 3, t0=7) == ["blink"]        # no wink: at once


def test_one_noisy_frame_of_the_open_eye_does_not_cancel_a_wink():
    fx = FeatureExtractor()
    warm(fx)
    # openness 0.7 is eyeBlink 0.43: above open_at, below close_at (a reading, not a closure)
    seq = [(1, 1)] + [(0.0, 1.0)] * 4 + [(0.0, 0.7)] + [(0.0, 1.0)] * 7 + [(1, 1)] * 3
    assert run_eyes(fx, seq) == ["wink_left"]


def test_a_wink_is_one_eye_much_more_shut_than_the_other_even_when_the_other_squints():
    """Session 35: a real wink narrows the other eye (d3's first, eyeBlink 0.33-0.48 there), so "the other open"
    is relative (``wink_margin``). Until then a half-shut other eye made no wink, and d3's first wink and most
    squinting synthetic winks were lost or called blinks (docs/model.md)."""
    fx = FeatureExtractor()
    warm(fx)
    assert run_eyes(fx, [(1, 1)] + [(0.0, 0.7)] * 12 + [(1, 1)] * 3) == ["wink_left"]         # eyeBlink 1.0 and 0.43
    assert run_eyes(fx, [(1, 1)] + [(0.5, 0.0)] * 12 + [(1, 1)] * 3, t0=3) == ["wink_right"]  # the other 0.71, past close_at
    # both eyes shut within the margin of each other: a blink, however long
    assert run_eyes(fx, [(1, 1)] + [(0.0, 0.05)] * 12 + [(1, 1)] * 3, t0=4) == ["blink"]
    # ... and an other eye that reads clearly less shut on only half the frames makes no wink
    assert run_eyes(fx, [(1, 1)] + [(0.0, 0.0), (0.0, 1.0)] * 6 + [(1, 1)] * 3, t0=5) == ["blink"]


def test_an_eye_the_eye_stage_sees_open_does_not_close_however_narrow_its_lids():
    def run(seq, eye_open, t0):
        fx = FeatureExtractor()
        warm(fx)
        return sum((fx.update(face(eye_l=l, eye_r=r), t0 + i / 30, p).events
                    for i, ((l, r), p) in enumerate(zip(seq, eye_open))), [])
    # a smile's slit in the face's right eye (points 36-41: eye_open's first) while the left stays open
    slit = [(1, 1)] + [(1.0, 0.15)] * 12 + [(1, 1)] * 3
    assert run(slit, [None] * 16, 2.0) == ["wink_right"]                      # the lids alone: a wink
    assert run(slit, [(0.9, 0.95)] * 16, 2.0) == []                           # seen open: none
    assert run(slit, [(float("nan"), 0.95)] * 16, 2.0) == ["wink_right"]      # not read: the lids decide
    # a real closure that the eye stage sees shut is still a blink, and a wink still a wink
    shut = [(1, 1)] + [(0.0, 0.0)] * 4 + [(1, 1)] * 3
    assert run(shut, [(0.9, 0.9)] + [(0.1, 0.2)] * 4 + [(0.9, 0.9)] * 3, 2.0) == ["blink"]
    wink = [(1, 1)] + [(0.0, 1.0)] * 12 + [(1, 1)] * 3
    assert run(wink, [(0.9, 0.9)] + [(0.9, 0.1)] * 12 + [(0.9, 0.9)] * 3, 2.0) == ["wink_left"]


def test_hysteresis_ignores_flicker_around_one_threshold():
    fx = FeatureExtractor()
    warm(fx)
    # openness 0.6..0.7 puts eyeBlink between open_at and close_at: flicker there is never a closure
    flicker = [(0.62, 0.62), (0.7, 0.7), (0.6, 0.6)] * 5
    assert run_eyes(fx, flicker) == []
    # once closed, reopening only a little (still above open_at) does not start a second blink
    seq = [(0.0, 0.0), (0.5, 0.5), (0.0, 0.0), (1, 1)]
    assert run_eyes(fx, seq, t0=5) == ["blink"]


def test_automatic_neutral_survives_blinks_and_talking():
    fx = FeatureExtractor()
    for i in range(200):
        blink = i % 40 in (0, 1, 2)
        fx.update(face(eye_l=0.0 if blink else 1.0, eye_r=0.0 if blink else 1.0,
                       gap=12.0 * abs(np.sin(i / 3)) if i % 60 < 20 else 0.0), i / 30)
    v = fx.update(face(), 7.0).values
    assert v["eyeBlinkLeft"] < 0.05 and v["jawOpen"] < 0.05


def test_a_closure_in_the_first_second_does_not_become_the_neutral():
    # d3 opens with a wink at frame 5: the automatic neutral, refreshed over a 20-frame history that
    # was mostly that wink, took the closed eye for the resting one, so the eye read open while still
    # shut (and later, open, read wide). Frames of a closure are not the resting face.
    fx = FeatureExtractor()
    for i in range(5):
        fx.update(face(), i / 30)
    blink = [fx.update(face(eye_l=0.05), (5 + i) / 30).values["eyeBlinkLeft"] for i in range(25)]
    assert min(blink[1:]) > fx.options.close_at
    after = fx.update(face(), 1.0).values
    assert after["eyeBlinkLeft"] < 0.05 and after["eyeWideLeft"] < 0.05


def test_an_eye_read_shut_for_long_stops_freezing_the_neutral():
    # ... but a closure longer than closure_max_s (a reading stuck shut, e.g. a dim eye) feeds the
    # history again, so the neutral still follows the face.
    fx = FeatureExtractor()
    warm(fx, n=10)
    frames = int(30 * (fx.options.closure_max_s + 12))
    for i in range(frames):
        v = fx.update(face(eye_l=0.4), 1 + i / 30).values
    assert v["eyeBlinkLeft"] < 0.05


def test_calibrate_fixes_the_neutral_to_the_users_face():
    fx = FeatureExtractor()
    warm(fx)                                   # automatic neutral: plain face
    fx.calibrate(frames=5)
    assert fx.calibration == "collecting"
    for i in range(5):                          # this user's resting face has raised brows
        fx.update(face(brow=6.0), 3 + i / 30)
    assert fx.calibration == "manual"
    assert fx.update(face(brow=6.0), 4.0).values["browInnerUp"] == pytest.approx(0.0, abs=1e-6)
    warm(fx, n=100)                             # manual neutral does not drift back
    assert fx.update(face(), 9.0).values["browDownLeft"] > 0.5
    fx.automatic()
    assert fx.calibration == "automatic"


def test_recorded_eye_readings_replay_to_the_same_events_and_other_options_change_them():
    # measure replay: the event logic judged again on what it was given, without running the models.
    from facemocap.server.features import FeatureOptions
    from facemocap.server.measure import replay_events
    fx = FeatureExtractor(FeatureOptions(wink_min_s=0.12))    # session 35's hold, so that the two replays differ
    fx.eye_events.record = []
    seq = ([(1, 1)] * 40 + [(0.0, 0.0)] * 3 + [(1, 1)] * 10 + [(0.0, 1.0)] * 7 + [(1, 1)] * 10
           + [(0.0, 1.0)] * 5 + [(0.0, 0.0)] * 6 + [(1, 1)] * 10)          # a blink, a wink, a closure one eye leading
    live = []
    for i, (l, r) in enumerate(seq):
        if i == 45:
            fx.reset()                                                    # a lost track is replayed as one
        live += [(e, i) for e in fx.update(face(eye_l=l, eye_r=r), i / 30).events]
    assert [e for e, _ in live] == ["blink", "wink_left", "wink_left"]
    assert None in fx.eye_events.record and len(fx.eye_events.record) == len(seq) + 1
    assert replay_events(fx.eye_events.record, 30, fx.options) == live
    later = replay_events(fx.eye_events.record, 30, FeatureOptions(wink_min_s=0.3))
    assert [e for e, _ in later] == ["blink", "blink"]        # 7 frames shut is no 0.3 s wink; the lead is a blink
