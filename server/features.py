"""Expression features from 68 landmarks (iBUG 300-W order, image pixels).

* ``openvhead_measures``: the seed's four numbers, exactly as OpenVHead computed them (unclamped), for
  the Unity bridge. Its "left" eye is landmarks 36-41, the eye on the image's left.
* ``FeatureExtractor``: eye aspect ratio per eye, eyebrow raise, blink/wink events with hysteresis and an
  ARKit-named subset in 0..1. ARKit's left/right are the *face's* (Apple: "eyeBlinkRight refers to the
  face's right eye"), i.e. eyeBlinkRight is landmarks 36-41. Every 0..1 value is measured relative to a
  per-user neutral face: estimated automatically from the recent history (eyes are open and the mouth
  closed most of the time; frames of an eye closure are left out), or taken on demand with ``calibrate()``.

All geometric measures are taken in a face-levelled frame (rotated so the outer eye corners are level)
and divided by the outer-eye-corner distance, so they do not depend on image scale or head roll.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# --- the seed (OpenVHead) --------------------------------------------------------------------------

OPENVHEAD_NAMES = ("leftEyeWid", "rightEyeWid", "mouthWid", "mouthLen")


def _d(p: np.ndarray, i: int, j: int) -> float:
    return float(np.hypot(*(p[i] - p[j])))


def openvhead_measures(points68: np.ndarray) -> dict[str, float]:
    """leftEyeWid, rightEyeWid, mouthWid, mouthLen exactly as the seed (see shared notes)."""
    p = np.asarray(points68, dtype=np.float64)
    d_ref = (_d(p, 27, 8) + _d(p, 0, 16)) / 2.0
    return {
        "leftEyeWid": 6.0 * ((_d(p, 37, 41) + _d(p, 38, 40)) / (2.0 * d_ref) - 0.02),
        "rightEyeWid": 6.0 * ((_d(p, 43, 47) + _d(p, 44, 46)) / (2.0 * d_ref) - 0.02),
        "mouthWid": 1.27 * (_d(p, 51, 57) / d_ref - 0.13) + 0.02,
        "mouthLen": _d(p, 60, 64) / d_ref,
    }


# --- the product's features ------------------------------------------------------------------------

RIGHT_EYE = (36, 37, 38, 39, 40, 41)   # the face's right eye: on the image's left
LEFT_EYE = (42, 43, 44, 45, 46, 47)


def eye_aspect_ratio(points68: np.ndarray, eye: tuple[int, ...]) -> float:
    """(|p1-p5| + |p2-p4|) / (2 |p0-p3|) over the eye's six points (Soukupova & Cech 2016)."""
    p = np.asarray(points68, dtype=np.float64)
    a, b, c, d, e, f = eye
    return (_d(p, b, f) + _d(p, c, e)) / (2.0 * max(_d(p, a, d), 1e-9))


ARKIT_NAMES = (
    "eyeBlinkLeft", "eyeBlinkRight", "eyeWideLeft", "eyeWideRight", "jawOpen",
    "mouthSmileLeft", "mouthSmileRight", "mouthFunnel", "mouthPucker",
    "browInnerUp", "browDownLeft", "browDownRight", "browOuterUpLeft", "browOuterUpRight",
)
FEATURE_NAMES = OPENVHEAD_NAMES + ("earLeft", "earRight", "browRaiseLeft", "browRaiseRight") + ARKIT_NAMES
EVENT_NAMES = ("blink", "wink_left", "wink_right")

# Raw measures (face-levelled, in outer-eye-corner distances) the 0..1 values are computed from.
MEASURES = ("openL", "openR", "gap", "width", "liftL", "liftR", "halfL", "halfR",
            "browInnerL", "browInnerR", "browOuterL", "browOuterR", "browL", "browR")
# Where the neutral face sits in the recent distribution of each measure: eyes are open most of the
# time (blinks are ~5% of frames), so a high percentile; the mouth is closed most of the time.
NEUTRAL_PERCENTILE = {"openL": 70, "openR": 70, "gap": 20}
_PERCENTILE_LEVELS = sorted({*NEUTRAL_PERCENTILE.values(), 50})
_PERCENTILE_ROW = np.array([_PERCENTILE_LEVELS.index(NEUTRAL_PERCENTILE.get(m, 50)) for m in MEASURES])


def raw_measures(points68: np.ndarray) -> dict[str, float]:
    p = np.asarray(points68, dtype=np.float64)
    axis = p[45] - p[36]
    iod = max(float(np.hypot(*axis)), 1e-9)
    c, s = axis / iod
    # levelled coordinates in eye-corner distances, y up
    centre = (p[36] + p[45]) / 2.0
    q = p - centre
    lv = np.stack([(q[:, 0] * c + q[:, 1] * s), -(-q[:, 0] * s + q[:, 1] * c)], axis=1) / iod
    mid_x = (lv[51, 0] + lv[57, 0] + lv[62, 0] + lv[66, 0]) / 4.0
    mouth_y = (lv[51, 1] + lv[57, 1]) / 2.0
    eye_y_r = lv[36:42, 1].mean()
    eye_y_l = lv[42:48, 1].mean()
    return {
        # Eye opening: the mean lid gap over the eye-corner distance. Not the EAR's own eye width: when
        # the head turns, the far eye narrows much more than the near one (on the synthetic face at 22 deg
        # of yaw the two EARs differ by 60%, these openings by 4%).
        "openL": (float(np.hypot(*(lv[43] - lv[47]))) + float(np.hypot(*(lv[44] - lv[46])))) / 2.0,
        "openR": (float(np.hypot(*(lv[37] - lv[41]))) + float(np.hypot(*(lv[38] - lv[40])))) / 2.0,
        "gap": float(np.hypot(*(lv[62] - lv[66]))),        # inner lip opening
        "width": float(np.hypot(*(lv[54] - lv[48]))),      # mouth corner to corner
        "liftL": float(lv[54, 1] - mouth_y), "liftR": float(lv[48, 1] - mouth_y),
        "halfL": float(lv[54, 0] - mid_x), "halfR": float(mid_x - lv[48, 0]),
        "browInnerL": float(lv[22, 1] - eye_y_l), "browInnerR": float(lv[21, 1] - eye_y_r),
        "browOuterL": float(lv[26, 1] - eye_y_l), "browOuterR": float(lv[17, 1] - eye_y_r),
        "browL": float(lv[22:27, 1].mean() - eye_y_l), "browR": float(lv[17:22, 1].mean() - eye_y_r),
    }


@dataclass
class FeatureOptions:
    # Ranges: the change from neutral (in eye-corner distances, or as a fraction for eye ratios) that
    # maps to 1.0. Rough population figures; the neutral point, not these, is what calibration fixes.
    closed_fraction: float = 0.3         # a closed eye's opening as a fraction of its neutral opening
    wide_fraction: float = 0.35          # opening increase (fraction of neutral) for eyeWide = 1
    jaw_open_range: float = 0.5          # inner-lip gap at jawOpen = 1
    smile_lift_range: float = 0.08       # corner lift at full smile
    smile_width_range: float = 0.10      # half-width increase at full smile
    narrow_fraction: float = 0.25        # mouth-width decrease (fraction of neutral) for pucker/funnel = 1
    funnel_gap_range: float = 0.12       # lips-apart gap that turns a pucker into a funnel
    brow_up_range: float = 0.08
    brow_down_range: float = 0.05
    # Blink/wink hysteresis on eyeBlink*: an eye closes above `close_at`, reopens below `open_at`.
    close_at: float = 0.6
    open_at: float = 0.35
    # An eye the eye stage sees open (its eye-open probability at least this) cannot close, however narrow
    # its lids read: a smile's or a squeeze's slit keeps the iris in view, and the lid points alone read
    # it as shut (session 29, docs/model.md). Only for an eye stage that says so (LandmarkResult.eye_open).
    open_probability: float = 0.5
    # One eye closed this long with the other open is a wink. A blink covers the eye at most 0.3 s (Stern, Walrath &
    # Goldstein 1984), so a closure one eye leads by 0.2 s, as d3's at 210, is not taken for a wink: on ten synthetic
    # faces with such closures, 0.12 s read every one as a wink (49 / 11 matched / false of 60), 0.3 s none (FK2 + EK23
    # 60 / 0); on the clips over ten takes FK2 + EK23 15.5 / 0.0 a take (docs/model.md, session 36). Was 0.12 s.
    wink_min_s: float = 0.3
    # "The other open", relative: its eyeBlink at least this far below the shut eye's. A real wink narrows the other
    # eye (d3's first: eyeBlink 0.33-0.48, around open_at); with the absolute test, open_at, it was called a blink or
    # nothing. Chosen on squinting synthetic winks (measure events --wink-squint, ten faces, squint 0 / 0.3 / 0.5:
    # 49/1, 38/5, 32/17 matched/false before, 49/1, 49/1, 48/2 with 0.15), then judged on the clips by a rule written
    # first: the shipped pair 14.8 / 0.2 -> 15.3 / 0.0 a take, d13 unchanged (docs/model.md, session 35).
    wink_margin: float = 0.15
    # After a wink, both eyes shut and within wink_margin of each other is also a blink (once per episode): a wink that
    # runs into a long closure, the winking eye read only part way open between (d3's at 53-55, by the 112 px models),
    # is a wink and then a blink to anyone labelling the frames, and its episode never ended. Off: not adopted
    # (docs/capture.md (14), (15)); kept so that replays can judge it again.
    blink_after_wink: bool = False
    # ... once both have stayed so this long without a break: a squinting wink's other eye, as the wink ends, can read
    # within wink_margin of the shut one for a moment (two false blinks on ten squinting synthetic faces with 0), where
    # a closure after a wink keeps both shut for seconds. 0.1 s passed the renders; on d3 every model then reported the
    # blink at frames 50-51, before the closure labelled from 56 (docs/capture.md (15)).
    blink_after_wink_hold_s: float = 0.0
    # Automatic neutral: the recent history it is taken from, and how often it is re-estimated.
    history: int = 300
    min_history: int = 10
    refresh_every: int = 10
    # Frames of an eye closure are not the resting face, so they stay out of that history, up to this
    # long: a blink lasts 0.1-0.4 s and a wink well under a second; an eye read shut for longer (a
    # misread eye, or eyes kept closed) feeds the history again, so the neutral still follows the face.
    closure_max_s: float = 3.0


@dataclass
class FeatureResult:
    values: dict[str, float]
    events: list[str] = field(default_factory=list)


def _clip01(x: float) -> float:
    return float(min(1.0, max(0.0, x)))


class EyeEvents:
    """Blink and wink events from each frame's eyeBlink values: what FeatureExtractor reports, kept apart so that
    recorded readings can be replayed through other options (``measure replay``)."""

    def __init__(self, options: FeatureOptions | None = None):
        self.options = options or FeatureOptions()
        self.record: list | None = None      # a list: each update's [t, blink_left, blink_right, seen L, seen R]; None: a reset
        self.reset()

    def reset(self) -> None:
        if self.record is not None:
            self.record.append(None)
        self._closed = {"L": False, "R": False}
        # an eye-closure episode: {"start", "done", "blinked", "both_since", "frames", "other_open"}
        self._episode: dict | None = None

    @property
    def closure_start(self) -> float | None:
        """When the eye closure in progress began (s), or None."""
        return None if self._episode is None else self._episode["start"]

    def update(self, t: float, blink_left: float, blink_right: float, seen_open: dict[str, bool]) -> list[str]:
        """Hysteresis per eye; one event per closure episode (two with ``blink_after_wink``: a wink, then a blink
        once both eyes have been closed ``blink_after_wink_hold_s``): 'blink' as soon as both eyes are closed and
        read within ``wink_margin`` of each other, 'wink_<side>' once one eye has been closed ``wink_min_s``
        while the other read open -- its eyeBlink at least ``wink_margin`` below the shut eye's -- on most of
        the episode's frames. The other eye may pass ``close_at`` in a wink (a squint), as long as it stays
        that much less shut. An eye in ``seen_open`` (the eye stage sees it open) does not close.

        "Most", not "every": one frame of the open eye a hair over the test used to cancel a wink,
        so a few hundredths of landmark noise decided whether a wink was reported at all."""
        o = self.options
        if self.record is not None:
            self.record.append([t, blink_left, blink_right, seen_open["L"], seen_open["R"]])
        for side, v in (("L", blink_left), ("R", blink_right)):
            if self._closed[side] and v < o.open_at:
                self._closed[side] = False
            elif not self._closed[side] and v > o.close_at and not seen_open[side]:
                self._closed[side] = True
        events: list[str] = []
        closed_l, closed_r = self._closed["L"], self._closed["R"]
        if not (closed_l or closed_r):
            self._episode = None
            return events
        if self._episode is None:
            self._episode = {"start": t, "done": False, "blinked": False, "both_since": None, "frames": 0, "other_open": 0}
        ep = self._episode
        apart = blink_left - blink_right             # > 0: the left eye is the more shut
        if closed_l and closed_r and abs(apart) < o.wink_margin:
            if ep["both_since"] is None:
                ep["both_since"] = t
            held = t - ep["both_since"] >= o.blink_after_wink_hold_s - 1e-9
            if not ep["blinked"] and (not ep["done"] or (o.blink_after_wink and held)):
                events.append("blink")
                ep["blinked"] = True
            ep["done"] = True
            return events
        ep["both_since"] = None                      # both shut alike since (for a blink after a wink); broken
        if ep["done"]:
            return events
        left_shut = apart > 0 if closed_l and closed_r else closed_l
        ep["frames"] += 1
        ep["other_open"] += abs(apart) >= o.wink_margin
        if t - ep["start"] >= o.wink_min_s - 1e-9 and 2 * ep["other_open"] > ep["frames"]:
            events.append("wink_left" if left_shut else "wink_right")
            ep["done"] = True
        return events


class FeatureExtractor:
    """Stateful features for one face: neutral calibration and blink/wink state across frames."""

    def __init__(self, options: FeatureOptions | None = None):
        self.options = options or FeatureOptions()
        # Ring buffer of recent raw measures (rows), for the automatic neutral.
        self._history = np.zeros((max(1, self.options.history), len(MEASURES)))
        self._filled = 0
        self._next = 0
        self._neutral: np.ndarray | None = None
        self._manual = False                  # neutral fixed by calibrate()
        self._collect: list[np.ndarray] | None = None
        self._collect_target = 0
        self._since_refresh = 0
        self.eye_events = EyeEvents(self.options)
        self._t = 0.0

    # -- calibration --------------------------------------------------------------------------------
    @property
    def neutral(self) -> dict[str, float] | None:
        return None if self._neutral is None else dict(zip(MEASURES, map(float, self._neutral)))

    @property
    def calibration(self) -> str:
        if self._collect is not None:
            return "collecting"
        return "manual" if self._manual else "automatic"

    def calibrate(self, frames: int = 15) -> None:
        """Take the neutral face from the next ``frames`` frames (median) and keep it fixed."""
        self._collect, self._collect_target = [], max(1, int(frames))

    def automatic(self) -> None:
        """Return to the automatic neutral (estimated from the recent history)."""
        self._manual, self._collect = False, None
        self._refresh_neutral()

    def reset(self) -> None:
        """The track was lost: forget the eye state (the neutral face is kept, it is the same user)."""
        self.eye_events.reset()

    def forget(self) -> None:
        """A different user: also forget the history and the automatic neutral (not a calibrated one)."""
        self.reset()
        self._filled = self._next = 0
        if not self._manual:
            self._neutral = None

    def _refresh_neutral(self) -> None:
        if not self._filled:
            return
        levels = np.percentile(self._history[: self._filled], _PERCENTILE_LEVELS, axis=0)   # (levels, measures)
        self._neutral = levels[_PERCENTILE_ROW, np.arange(len(MEASURES))]

    # -- per frame ----------------------------------------------------------------------------------
    def update(self, points68: np.ndarray, timestamp_s: float | None = None,
               eye_open: np.ndarray | None = None) -> FeatureResult:
        """One frame's features and events. ``eye_open``: the eye stage's probability that each eye is open
        (points 36-41's eye, then 42-47's; NaN or None: not known), ``LandmarkResult.eye_open``."""
        self._t = self._t + 1 / 30 if timestamp_s is None else float(timestamp_s)
        raw = raw_measures(points68)
        vec = np.array([raw[m] for m in MEASURES])
        if self._collect is not None:
            self._collect.append(vec)
            if len(self._collect) >= self._collect_target:
                self._neutral = np.median(np.array(self._collect), axis=0)
                self._manual, self._collect = True, None
        if not self._manual and self._resting():
            self._history[self._next] = vec
            self._next = (self._next + 1) % len(self._history)
            self._filled = min(self._filled + 1, len(self._history))
            self._since_refresh += 1
            if (self._neutral is None or self._filled <= self.options.min_history
                    or self._since_refresh >= self.options.refresh_every):
                self._refresh_neutral()
                self._since_refresh = 0
        neutral = self._neutral if self._neutral is not None else vec
        values = openvhead_measures(points68)
        values.update(self._expression(raw, dict(zip(MEASURES, neutral)), points68))
        seen_open = {"L": False, "R": False}
        if eye_open is not None:     # (36-41 is the face's right eye)
            right, left = (float(p) >= self.options.open_probability for p in eye_open)   # NaN: False
            seen_open = {"L": left, "R": right}
        return FeatureResult(values, self.eye_events.update(self._t, values["eyeBlinkLeft"], values["eyeBlinkRight"],
                                                            seen_open))

    def _resting(self) -> bool:
        """No eye closure in progress (as of the previous frame), or one longer than ``closure_max_s``."""
        start = self.eye_events.closure_start
        return start is None or self._t - start >= self.options.closure_max_s

    def _expression(self, m: dict[str, float], n: dict[str, float], points68: np.ndarray) -> dict[str, float]:
        o = self.options
        out = {"earLeft": eye_aspect_ratio(points68, LEFT_EYE), "earRight": eye_aspect_ratio(points68, RIGHT_EYE),
               "browRaiseLeft": m["browL"] - n["browL"], "browRaiseRight": m["browR"] - n["browR"]}
        for side in ("Left", "Right"):
            s = side[0]
            eye, eye0 = m[f"open{s}"], max(n[f"open{s}"], 1e-6)
            out[f"eyeBlink{side}"] = _clip01((eye0 - eye) / (eye0 * (1.0 - o.closed_fraction)))
            out[f"eyeWide{side}"] = _clip01((eye - eye0) / (eye0 * o.wide_fraction))
            lift = (m[f"lift{s}"] - n[f"lift{s}"]) / o.smile_lift_range
            widen = (m[f"half{s}"] - n[f"half{s}"]) / o.smile_width_range
            out[f"mouthSmile{side}"] = _clip01(0.6 * lift + 0.4 * widen)
            out[f"browOuterUp{side}"] = _clip01((m[f"browOuter{s}"] - n[f"browOuter{s}"]) / o.brow_up_range)
            out[f"browDown{side}"] = _clip01((n[f"brow{s}"] - m[f"brow{s}"]) / o.brow_down_range)
        gap = m["gap"] - n["gap"]
        out["jawOpen"] = _clip01(gap / o.jaw_open_range)
        narrow = _clip01((n["width"] - m["width"]) / (max(n["width"], 1e-6) * o.narrow_fraction))
        apart = _clip01(gap / o.funnel_gap_range)
        out["mouthFunnel"] = narrow * apart
        out["mouthPucker"] = narrow * (1.0 - apart)
        inner = ((m["browInnerL"] - n["browInnerL"]) + (m["browInnerR"] - n["browInnerR"])) / 2.0
        out["browInnerUp"] = _clip01(inner / o.brow_up_range)
        return out
