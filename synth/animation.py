"""SyntheticFace: the daemon's built-in animated face, with exact ground truth for every frame.

A seamless loop (default 6 s) of head motion, blinks, winks, talking, a wide-open mouth, a smile
and raised brows, optionally followed by a long closure of both eyes, one eye leading (``closure_lead``), or by a
wink that runs into such a closure (``wink_reopen``).
Each frame's face is rendered once (into a window around the face, at half resolution, then
upscaled), kept in memory, and composited over a fixed background, so after the first pass through
the loop a frame costs about a millisecond (`prerender()` does the first pass up front). Frame i and
frame i + loop length are identical.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from . import backgrounds
from .head import Expression
from .scene import FaceParams, Scene, render, sample_face


def _bump(t, start, rise, hold, fall):
    """0 -> 1 -> 0 envelope: rises over `rise` s from `start`, holds, falls over `fall` s."""
    t = np.asarray(t, float)
    up = np.clip((t - start) / rise, 0, 1)
    down = np.clip((t - start - rise - hold) / fall, 0, 1)
    s = lambda u: u * u * (3 - 2 * u)
    return s(up) * (1 - s(down))


def renderer_digest() -> str:
    """A digest of the renderer's own source: a disk cache made by another renderer is not reused
    (a version number kept by hand was not bumped through sessions 3-8's renderer changes)."""
    h = hashlib.sha256()
    for path in sorted(Path(__file__).parent.glob("*.py")):
        h.update(path.name.encode() + b"\0" + path.read_bytes())
    return h.hexdigest()[:16]


class SyntheticFace:
    """An animated rendered face. frame(i) -> (BGR uint8 image (height, width, 3), truth dict)."""

    BLINKS = (0.9, 3.3, 5.4)          # both eyes, seconds into the loop
    WINKS = ((2.1, "left"), (4.5, "right"))
    # With ``closure_lead``: a segment appended to the loop in which the head bows, the lids droop and the eyes stay
    # shut CLOSURE_HOLD s, one eye leading. d3's closures at 56 and 210 are eyes kept shut for seconds while looking
    # down, one eye read shut 0.2 s before the other; the loop had no such closure (docs/model.md, session 36).
    CLOSURE_SECONDS = 3.0
    CLOSURE_HOLD = 1.5
    CLOSURE_DROOP = 0.25              # the lids' droop as the head bows: open 0.75 of the way before the closure
    CLOSURE_BOW = -25.0               # pitch, degrees (negative: the head bows)
    # With ``wink_reopen``: in that segment one eye winks WINK_HOLD s, reopens part way for about 0.1 s (REOPEN_RAMP up,
    # held, down), and shuts again as the other eye shuts: d3's wink at 31-52, its eye open again at 53-55 only, and both
    # shut from 56 (docs/capture.md (14)).
    WINK_START = 0.5
    WINK_HOLD = 0.6
    REOPEN_RAMP = 0.04
    BOTH_SHUT_END = 2.5               # both eyes start to reopen here, together

    VERSION = 2                       # bump when the cache file's layout changes

    def __init__(self, width: int = 640, height: int = 480, fps: float = 30, seed: int = 0,
                 loop_seconds: float = 6.0, face_px: float | None = None, render_scale: float | None = None,
                 cache_dir: str | os.PathLike | None = None, wink_squint: float = 0.0,
                 closure_lead: float | None = None, wink_reopen: float | None = None):
        """cache_dir (default: $FACEMOCAP_SYNTH_CACHE if set, else none) keeps the rendered loop on
        disk, so that a second SyntheticFace with the same settings starts at full speed.
        ``wink_squint``: during a wink the open eye closes by this share of the wink (0: stays open, the
        default; 0.5: half shut at the wink's height). Real winks narrow the other eye: in d3's first wink
        dlib's points read it at 0.44 of its open size (docs/model.md, session 35).
        ``closure_lead`` (default None: none): append CLOSURE_SECONDS to the loop, with a long closure of both
        eyes in which one eye (the left for even seeds, the right for odd) shuts this many seconds before the
        other; both reopen together. The truth calls it one blink, as a person labelling the frames would.
        ``wink_reopen`` (default None: none; not with ``closure_lead``): append the same 3 s of bowed head, with a wink of
        one eye (the left for even seeds) that reopens to this share of its opening for about 0.1 s and then shuts with
        the other eye for about 1.2 s. The truth calls it a wink and then a blink."""
        if width < 64 or height < 64:
            raise ValueError(f"SyntheticFace needs at least 64x64 pixels, got {width}x{height}")
        if not 0.0 <= wink_squint < 0.8:
            raise ValueError(f"wink_squint must be from 0 to under 0.8 (the open eye must stay open), got {wink_squint}")
        self.wink_squint = float(wink_squint)
        if closure_lead is not None and not 0.0 <= closure_lead <= self.CLOSURE_HOLD / 2:
            raise ValueError(f"closure_lead must be from 0 to {self.CLOSURE_HOLD / 2} s, got {closure_lead}")
        self.closure_lead = None if closure_lead is None else float(closure_lead)
        if wink_reopen is not None and not 0.0 <= wink_reopen < 1.0:
            raise ValueError(f"wink_reopen must be from 0 to under 1 (a share of the eye's opening), got {wink_reopen}")
        if wink_reopen is not None and closure_lead is not None:
            raise ValueError("closure_lead and wink_reopen each append the loop's closing segment: give one, not both")
        self.wink_reopen = None if wink_reopen is None else float(wink_reopen)
        if not fps > 0 or not loop_seconds > 0:
            raise ValueError("fps and loop_seconds must be positive")
        self.width, self.height, self.fps = int(width), int(height), float(fps)
        self.seed = int(seed)
        self.motion_seconds = float(loop_seconds)        # head motion, blinks and winks repeat over this
        extra = 0.0 if self.closure_lead is None and self.wink_reopen is None else self.CLOSURE_SECONDS
        self.frames = max(1, int(round((loop_seconds + extra) * fps)))
        self.loop_seconds = self.frames / self.fps
        self.face_px = float(face_px) if face_px else 0.36 * min(width, height)
        # The face is rendered at about 90 px wide and upscaled (a webcam face is rarely sharper).
        self.render_scale = float(render_scale) if render_scale else min(0.5, 96.0 / self.face_px)
        rng = np.random.default_rng([self.seed, 7])
        base = sample_face(rng)
        # A clean subject for end-to-end scoring: no occluders, no headwear, no distractors, soft light,
        # bright whites (training renders' whites are as dim as real ones, Look.sclera).
        self._base = replace(
            base, scene=Scene(background="plain"), look=replace(base.look, headwear="none", sclera=0.9),
            yaw=0.0, pitch=0.0, roll=0.0, camera_distance=8.0,
            lighting=replace(base.lighting, shadow=0.0, key=float(np.clip(base.lighting.key, 0.7, 1.0)),
                             ambient=float(np.clip(base.lighting.ambient, 0.35, 0.6)),
                             elevation=float(np.clip(base.lighting.elevation, 10, 50)),
                             azimuth=float(np.clip(base.lighting.azimuth, -45, 45))),
            expression=Expression())
        bg_rng = np.random.default_rng([self.seed, 11])
        kind = str(bg_rng.choice(["gradient", "clutter", "noise"]))
        self.background = np.clip(backgrounds.make(kind, self.width, self.height, bg_rng) * 255 + 0.5, 0, 255).astype(np.uint8)
        self._cache: dict[int, tuple[np.ndarray, tuple[int, int, int, int], dict]] = {}
        cache_dir = cache_dir if cache_dir is not None else os.environ.get("FACEMOCAP_SYNTH_CACHE")
        self._cache_file = None
        if cache_dir:
            key = json.dumps([self.VERSION, renderer_digest(), self.width, self.height, self.fps, self.seed, self.frames,
                              self.face_px, self.render_scale, *([self.wink_squint] if self.wink_squint else []),
                              *([["lead", self.closure_lead]] if self.closure_lead is not None else []),
                              *([["reopen", self.wink_reopen]] if self.wink_reopen is not None else [])])
            self._cache_file = Path(cache_dir) / f"synthface-{hashlib.sha256(key.encode()).hexdigest()[:16]}.npz"
            self._load()

    # -- the animation --------------------------------------------------------------------------
    def state(self, i: int) -> dict:
        """The animation parameters at frame i (periodic over the loop)."""
        k = int(i) % self.frames
        t = k / self.fps
        if t >= self.motion_seconds:               # the appended closure: the loop's first pose, bowed
            return self._closure_state(t, t - self.motion_seconds)
        w = 2 * np.pi / self.motion_seconds
        yaw = 28 * np.sin(w * t) + 6 * np.sin(3 * w * t + 0.5)
        pitch = 10 * np.sin(2 * w * t + 1.0)
        roll = 8 * np.sin(w * t + 2.0)
        cx = self.width / 2 + 0.12 * self.width * np.sin(w * t + 0.7)
        cy = self.height / 2 + 0.08 * self.height * np.sin(2 * w * t)
        size = self.face_px * (1 + 0.08 * np.sin(w * t + 1.3))
        blink = sum(_bump(t, b, 0.07, 0.05, 0.15) for b in self.BLINKS)
        left = right = 1.0 - blink
        closure = "blink" if blink > 0 else None
        for start, side in self.WINKS:
            wink = _bump(t, start, 0.12, 0.35, 0.2)
            closure = f"wink_{side}" if wink > 0 else closure
            if side == "left":
                left, right = left - wink, right - self.wink_squint * wink
            else:
                left, right = left - self.wink_squint * wink, right - wink
        talk = _bump(t, 0.3, 0.2, 1.2, 0.2) * (0.5 + 0.5 * np.sin(2 * np.pi * 3.2 * t)) * 0.45
        wide = _bump(t, 2.6, 0.25, 0.4, 0.3)
        smile = 0.9 * _bump(t, 3.7, 0.3, 0.8, 0.3)
        brows = _bump(t, 4.9, 0.2, 0.5, 0.3) - 0.6 * _bump(t, 1.5, 0.2, 0.3, 0.2)
        return {
            "t": t, "yaw": float(yaw), "pitch": float(pitch), "roll": float(roll),
            "center": (float(cx), float(cy)), "face_px": float(size),
            "eye_open_left": float(np.clip(left, 0, 1)), "eye_open_right": float(np.clip(right, 0, 1)),
            "jaw_open": float(np.clip(talk + wide * 0.85, 0, 1)), "smile": float(smile),
            "brow": float(brows), "gaze_yaw": float(-0.4 * yaw), "gaze_pitch": float(-0.3 * pitch),
            "closure": closure,
        }

    def _closure_state(self, t: float, u: float) -> dict:
        """The appended segment, ``u`` s into it: frame 0's pose and face, the head bowing and the lids drooping,
        then both eyes shut CLOSURE_HOLD s, the leading eye ``closure_lead`` s before the other."""
        s = self.state(0)
        bow = _bump(u, 0.0, 0.5, 2.0, 0.5)
        droop = self.CLOSURE_DROOP * _bump(u, 0.2, 0.3, 2.0, 0.3)
        if self.wink_reopen is None:
            lead = self.closure_lead
            first = _bump(u, 0.6, 0.12, self.CLOSURE_HOLD, 0.2)
            second = _bump(u, 0.6 + lead, 0.12, self.CLOSURE_HOLD - lead, 0.2)
            closure = "blink" if first > 0 else None
        else:
            first, second, closure = self._wink_into_closure(u)
        left, right = (first, second) if self.seed % 2 == 0 else (second, first)
        if closure == "wink":
            closure = "wink_left" if self.seed % 2 == 0 else "wink_right"
        pitch = s["pitch"] + self.CLOSURE_BOW * bow
        s.update(t=t, pitch=float(pitch), gaze_pitch=float(-0.3 * pitch),
                 eye_open_left=float((1 - droop) * (1 - left)), eye_open_right=float((1 - droop) * (1 - right)),
                 closure=closure)
        return s

    def _wink_into_closure(self, u: float) -> tuple[float, float, str | None]:
        """``wink_reopen``'s eyes ``u`` s into the segment: how shut the winking and the other eye are (0 open, 1 shut),
        and what the truth calls the closure ("wink" until the winking eye is back up, then "blink")."""
        rise, ramp = 0.12, self.REOPEN_RAMP
        start, fall = self.WINK_START, 0.2
        reopen_at = start + rise + self.WINK_HOLD                  # the winking eye starts to reopen
        shut_again = reopen_at + 2 * ramp                          # ... and, back at its top, to shut again
        wink = _bump(u, start, rise, self.BOTH_SHUT_END - start - rise, fall)
        first = wink * (1 - self.wink_reopen * _bump(u, reopen_at, ramp, ramp, ramp))
        second = _bump(u, shut_again, 2 * ramp, self.BOTH_SHUT_END - shut_again - 2 * ramp, fall)
        closure = None if wink <= 0 else ("wink" if u < shut_again else "blink")
        return float(first), float(second), closure

    def params(self, i: int) -> FaceParams:
        s = self.state(i)
        expr = Expression(eye_open_left=s["eye_open_left"], eye_open_right=s["eye_open_right"],
                          jaw_open=s["jaw_open"], smile=s["smile"], brow_left=s["brow"], brow_right=s["brow"],
                          gaze_yaw=s["gaze_yaw"], gaze_pitch=s["gaze_pitch"])
        return replace(self._base, expression=expr, yaw=s["yaw"], pitch=s["pitch"], roll=s["roll"])

    # -- frames ---------------------------------------------------------------------------------
    def _render(self, k: int):
        """Render frame k into a window around the face that reaches down to the frame's bottom (so
        the neck and shoulders are whole), at reduced resolution."""
        s = self.state(k)
        r = self.render_scale
        fp = s["face_px"]
        cx, cy = s["center"]
        ww = min(self.width, int(np.ceil(3.6 * fp)))
        x0 = int(round(cx - ww / 2))
        y0 = int(round(cy - 1.25 * fp))
        wh = max(int(np.ceil(2.5 * fp)), self.height - y0)
        bg = _window(self.background, x0, y0, ww, wh)
        scale = r
        sw, sh = max(16, int(round(ww * scale))), max(16, int(round(wh * scale)))
        sx, sy = sw / ww, sh / wh
        bg_small = cv2.resize(bg, (sw, sh), interpolation=cv2.INTER_AREA)
        centre = ((cx - x0 + 0.5) * sx - 0.5, (cy - y0 + 0.5) * sy - 0.5)
        img, pts, info = render(self.params(k), sw, sh, face_px=fp * sx, center=centre,
                                rng=np.random.default_rng([self.seed, 3]), background=bg_small)
        pts = (pts + 0.5) / np.array([sx, sy], np.float32) - 0.5 + np.array([x0, y0], np.float32)
        truth = {
            "frame": k, "t": s["t"], "landmarks": pts.astype(np.float32),
            "yaw": s["yaw"], "pitch": s["pitch"], "roll": s["roll"],
            "eye_open_left": s["eye_open_left"], "eye_open_right": s["eye_open_right"],
            "jaw_open": s["jaw_open"], "smile": s["smile"], "brow": s["brow"],
            **closure_flags(s),
            "face_box": tuple(float(v) for v in (*pts.min(axis=0), *pts.max(axis=0))),
        }
        return img, (x0, y0, ww, wh), truth

    def prerender(self, progress=None) -> None:
        """Render every frame of the loop now (otherwise each is rendered on first use)."""
        for k in range(self.frames):
            if k not in self._cache:
                self._cache[k] = self._render(k)
            if progress is not None:
                progress(k + 1, self.frames)

    def _load(self) -> None:
        try:
            with np.load(self._cache_file) as z:
                meta = json.loads(str(z["meta"]))
                for k, (box, truth) in enumerate(meta):
                    truth["landmarks"] = z[f"lm{k}"]
                    self._cache[k] = (z[f"img{k}"], tuple(box), truth)
        except (OSError, KeyError, ValueError):
            self._cache.clear()            # missing or unreadable: render again

    def save(self) -> Path | None:
        """Write the whole loop to the cache file (rendering what is missing); returns its path."""
        if self._cache_file is None:
            return None
        self.prerender()
        arrays, meta = {}, []
        for k in range(self.frames):
            img, box, truth = self._cache[k]
            arrays[f"img{k}"] = img
            arrays[f"lm{k}"] = truth["landmarks"]
            meta.append([list(box), {key: v for key, v in truth.items() if key != "landmarks"}])
        self._cache_file.parent.mkdir(parents=True, exist_ok=True)
        tmp = self._cache_file.with_name(self._cache_file.name + ".tmp.npz")
        np.savez(tmp, meta=json.dumps(meta), **arrays)
        os.replace(tmp, self._cache_file)
        return self._cache_file

    def frame(self, i: int) -> tuple[np.ndarray, dict]:
        k = int(i) % self.frames
        if k not in self._cache:
            self._cache[k] = self._render(k)
            if self._cache_file is not None and len(self._cache) == self.frames:
                self.save()                # the first full pass is kept for next time
        small, (x0, y0, ww, wh), truth = self._cache[k]
        image = self.background.copy()
        face = cv2.resize(small, (ww, wh), interpolation=cv2.INTER_LINEAR)
        _paste(image, face, x0, y0)
        truth = dict(truth, frame=int(i), t=int(i) / self.fps, landmarks=truth["landmarks"].copy())
        return image, truth


def closure_flags(state: dict) -> dict[str, bool]:
    """The truth's blink / wink_left / wink_right for one frame's state: each closure flagged as what the animation
    made it, on the frames an eye is under 0.2 open, so a long closure whose one eye leads is one blink, not a wink
    and then a blink. For the loop's own blinks and winks this is the test it always was (both eyes under 0.2; the
    winking eye under 0.2 and the other not)."""
    left, right, kind = state["eye_open_left"], state["eye_open_right"], state["closure"]
    return {"blink": bool(kind == "blink" and min(left, right) < 0.2),
            "wink_left": bool(kind == "wink_left" and left < 0.2),
            "wink_right": bool(kind == "wink_right" and right < 0.2)}


def _window(img: np.ndarray, x0: int, y0: int, ww: int, wh: int) -> np.ndarray:
    """The ww x wh window of img at (x0, y0), edge pixels repeated where it leaves the image."""
    p = max(ww, wh)
    pad = np.pad(img, ((p, p), (p, p), (0, 0)), mode="edge")
    return pad[y0 + p:y0 + p + wh, x0 + p:x0 + p + ww].copy()


def _paste(dst: np.ndarray, src: np.ndarray, x0: int, y0: int, feather: int = 8) -> None:
    """Paste src at (x0, y0), blending a `feather`-pixel strip along the edges that lie inside dst
    (the window's background is a resampled copy of dst's, so the seam is only a change of
    sharpness); the rest is a plain copy, so a frame costs little more than a memcpy."""
    h, w = dst.shape[:2]
    sh, sw = src.shape[:2]
    xs0, ys0, xs1, ys1 = max(0, x0), max(0, y0), min(w, x0 + sw), min(h, y0 + sh)
    if xs1 <= xs0 or ys1 <= ys0:
        return
    view = dst[ys0:ys1, xs0:xs1]
    part = src[ys0 - y0:ys1 - y0, xs0 - x0:xs1 - x0]
    keep = view.copy() if feather > 0 else None
    view[:] = part
    if keep is None:
        return
    ramp = (np.arange(feather, dtype=np.float32) + 0.5) / feather      # 0 -> 1 going inwards
    rows, cols = view.shape[:2]
    k_r, k_c = min(feather, rows), min(feather, cols)
    edges = []
    if y0 > 0:
        edges.append((np.s_[:k_r, :], ramp[:k_r, None, None]))
    if y0 + sh < h:
        edges.append((np.s_[rows - k_r:, :], ramp[:k_r][::-1, None, None]))
    if x0 > 0:
        edges.append((np.s_[:, :k_c], ramp[None, :k_c, None]))
    if x0 + sw < w:
        edges.append((np.s_[:, cols - k_c:], ramp[None, :k_c][:, ::-1, None]))
    for sl, a in edges:
        v, o = view[sl].astype(np.float32), keep[sl].astype(np.float32)
        view[sl] = (v * a + o * (1 - a) + 0.5).astype(np.uint8)
