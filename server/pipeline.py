"""The capture pipeline: detect (when lost) -> track -> landmarks -> filters -> pose -> features.

``landmarks_for_image`` is the still-photo path (``facemocap landmarks``, ``facemocap eval``);
``Pipeline`` is the per-frame path of the daemon and of ``facemocap process``.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from facemocap.protocol.frame import Frame
from facemocap.server.crop import box_of, crop_for_points, face_side
from facemocap.server.detect import CascadeDetector, Detection, DetectorOptions, crop_for_box
from facemocap.server.features import FEATURE_NAMES, FeatureExtractor, FeatureOptions
from facemocap.server.filters import DEFAULT_FILTER, make_filter
from facemocap.server.landmarks import LandmarkModel, LandmarkResult, ModelUnavailable
from facemocap.server.pose import PoseEstimator, PoseOptions

log = logging.getLogger(__name__)


@dataclass
class StillResult:
    points: np.ndarray | None                          # (68, 2) float32 image pixels, None: no face
    box: tuple[float, float, float, float] | None      # the face box used (detected or given)
    face_confidence: float | None = None


def crop_for_face_box(box: tuple[float, float, float, float], crop_scale: float):
    """Crop for a user-given face box, read as the tight box of the 68 points (as in 300-W/AFW labels)."""
    x0, y0, x1, y1 = box
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"box must be x0,y0,x1,y1 with x1 > x0 and y1 > y0, got {box}")
    return ((x0 + x1) / 2.0, (y0 + y1) / 2.0), crop_scale * max(x1 - x0, y1 - y0), 0.0


# A fresh detection whose face confidence is under this is not a face (tracker and still images).
ACQUIRE_THRESHOLD = 0.5


def confirmed_by(model: LandmarkModel, image: np.ndarray, threshold: float, mirror: bool = False):
    """A detector ``confirm`` callback: the landmark model's first pass on the candidate's crop, kept
    only if its face confidence reaches ``threshold`` (the same test the tracker applies)."""
    scale = model.info.crop_scale

    def confirm(d):
        result = model.predict(image, *crop_for_box(d.box, scale, d.kind), mirror=mirror)
        return result if result.face_confidence >= threshold else None
    return confirm


# A still photo reads its last pass as the mean over crops around it (test-time augmentation):
# (scale, shift x, shift y in crop sides, turn in degrees). Chosen on the held-out renders, gt boxes
# (tools/synth_set.py, 300 faces, v0.7.0 with its eye stage; NME mean / median): synth-eval-v8
# 6.83 / 4.30% -> 6.43 / 4.06%, v7 6.47 / 4.36% -> 6.30 / 4.25%; half these steps 6.52 / 6.29%,
# 1.5x them 6.46 / 6.36%, 3 scales x 3 turns 6.48 / 6.30%. Each crop costs a pass (~0.6 ms).
STILL_JITTER = ((1.0, 0.0, 0.0, 0.0), (0.9, 0.0, 0.0, 0.0), (1.1, 0.0, 0.0, 0.0),
                (1.0, 0.05, 0.0, 0.0), (1.0, -0.05, 0.0, 0.0), (1.0, 0.0, 0.05, 0.0), (1.0, 0.0, -0.05, 0.0),
                (1.0, 0.0, 0.0, 6.0), (1.0, 0.0, 0.0, -6.0))


def mean_reading(readings: list[LandmarkResult], face_confidence: float | None = None) -> LandmarkResult:
    """Several readings of one face as one: points, point confidences and eye-open probabilities
    averaged; the face confidence given, or else their mean."""
    eye_open = [r.eye_open for r in readings if r.eye_open is not None]
    return LandmarkResult(np.mean([r.points for r in readings], axis=0).astype(np.float32),
                          np.mean([r.point_confidence for r in readings], axis=0).astype(np.float32),
                          float(np.mean([r.face_confidence for r in readings])) if face_confidence is None
                          else face_confidence,
                          np.mean(eye_open, axis=0).astype(np.float32) if len(eye_open) == len(readings) else None)


def read_jittered(model: LandmarkModel, image: np.ndarray, center: tuple[float, float], size: float,
                  angle: float, mirror: bool, jitter=STILL_JITTER) -> LandmarkResult:
    """The mean of the model's readings of the crops ``jitter`` makes around this one."""
    return mean_reading([model.predict(image, (center[0] + dx * size, center[1] + dy * size), size * s,
                                       angle + da, mirror=mirror) for s, dx, dy, da in jitter])


def passes(model: LandmarkModel, image: np.ndarray, result: LandmarkResult, refine: int, mirror: bool,
           jitter=None):
    """``result``, then each of ``refine`` re-crops from the previous points (levelled by the eye
    line: the crop the tracker uses live), one at a time; with ``jitter`` the last one is read
    jittered (``read_jittered``)."""
    yield result
    for k in range(refine):
        crop = crop_for_points(result.points, model.info.crop_scale)
        result = (read_jittered(model, image, *crop, mirror, jitter) if jitter and k == refine - 1
                  else model.predict(image, *crop, mirror=mirror))
        yield result


# Initial crops tried around a detection, as multiples of the crop its box maps to. The cascade
# often boxes only part of a face (most gross failures on renders had a box of about half the face's
# side), and refining from a crop that shows part of a face does not grow it back. Chosen on the
# 300 held-out renders (tools/synth_set.py, model v0.3.0, detect mode, faces found): NME mean
# 9.46 -> 5.62%, median 4.22 -> 4.17%, faces over 15%: 19 -> 9; tried (0.75, 1, 1.35) 8.01%,
# (1, 1.5, 2.2) 5.85%, (0.8, 1, 1.5, 2.2) 5.70%, (1, 2) 7.62%.
ACQUIRE_SCALES = (1.0, 1.6, 2.5)


def acquire(model: LandmarkModel, image: np.ndarray, detection: Detection, refine: int, mirror: bool,
            scales: tuple[float, ...] = ACQUIRE_SCALES, jitter=None) -> LandmarkResult:
    """Landmarks for a confirmed detection: from its crop and, in turn, from larger ones (``scales``),
    each re-cropped ``refine`` times from its own points (see ``passes``). The first reading that is
    sure (SURE_THRESHOLD) wins; when none is, the most confident (ties: the earlier).

    Until session 31 the most confident always won, and crops too large beat the detector's own by
    confidences that differed in the fourth decimal while reading the face too large (AFW 0106, 0177);
    the larger crops are for boxes on part of a face, whose reading is not sure. Chosen by rule (9) of
    docs/capture.md (v0.19.0): AFW validation half, detect NME mean 9.06 -> 8.86 %; three fresh render
    sets summed 77.79 -> 77.65."""
    center, size, angle = crop_for_box(detection.box, model.info.crop_scale, detection.kind)
    best = None
    for s in scales:
        first = (detection.confirmation if s == 1.0 and detection.confirmation is not None
                 else model.predict(image, center, size * s, angle, mirror=mirror))
        *_, result = passes(model, image, first, refine, mirror, jitter)
        if result.face_confidence >= SURE_THRESHOLD:
            return result
        if best is None or result.face_confidence > best.face_confidence:
            best = result
    return best


# The face model looks for faces itself too (the cascade misses turned, occluded and badly lit
# faces): square crops of SEARCH_SIZES x the image's short side on a grid of a quarter crop (about
# 260 crops for a square image: median 79 ms for 320x320, 120 ms for 640x480, one thread), the most
# confident ones first, each kept only if its mirrored first pass and both refinements all stay at or
# above SEARCH_THRESHOLD. On the 300 held-out renders the cascade missed 69 faces: all 69 found (NME
# mean 13.3%, median 7.8%). Face-free images (60 rendered backgrounds): the best crop alone reached
# 0.94 at the 99th percentile, the minimum over the three passes never reached 0.8 (faces: 0.999 and up).
SEARCH_SIZES = (1.0, 0.7, 0.5, 0.35, 0.25)
SEARCH_THRESHOLD = 0.9
# The search returns up to this many faces, from crops that do not overlap (as many as the cascade's
# ``max_candidates`` per pass): its single most confident crop is often not the largest face. Crops
# after its best one are there to offer a larger face, which only sure faces (SURE_THRESHOLD) can be
# in ``largest_face``, so they must end sure too: with SEARCH_THRESHOLD alone, the third crop of a
# noise image passed (0.90).
SEARCH_CANDIDATES = 3
# A crop centred inside one already tried is skipped as the same face unless it is more than this much
# larger (one SEARCH_SIZES step is 1.4x): a small crop on part of a face can fail where the crop around
# the whole face would not (AFW 0204 was not found). Session 18, v0.16.0 on the five render sets of
# SAME_FACE_AGREE below (detect NME mean summed): skip whatever the size 114.03, this 108.27.
SEARCH_LARGER = 1.2
# A candidate the model is at least this sure of counts as a face when a still photo's face is chosen
# (``largest_face``). 0.99 from session 5 (300 held-out renders, model v0.4.0: 99% of acquired faces
# score 0.9989 or more), where any value from 0.5 to 0.999 chose the same faces. Session 15, on
# renders the model is less sure of (``synth_set --hard``; docs/capture.md (6)), with 0.95 written
# down as the candidate before a fresh hard set was rendered (seed 5000011, 300 faces, v0.14.0,
# detect): right face 93.0 -> 94.3%, NME mean 25.26 -> 24.65%; plain held-out renders 5.60 -> 5.53%.
SURE_THRESHOLD = 0.95
# Two candidates whose landmark boxes overlap at least this much (intersection over union) are one face.
SAME_FACE_IOU = 0.3
# Of one face's readings only those within this mean point distance of its most confident one (as a
# fraction of that reading's side) are averaged: a reading of a crop that also held hair, neck or a hand
# can be sure and overlap the face, yet put every point off, and the mean carried it into the face
# (real photos read too large, session 17). Chosen on v0.15.0's detect candidates of five held-out render
# sets (synth-eval-v16, synth-hard-v15..hard4-v15), NME mean summed over them: every reading 112.13,
# 0.02 111.67, 0.04 111.61, 0.06 111.61, 0.08 111.70, 0.12 111.72 (ties go to the larger).
SAME_FACE_AGREE = 0.06


def search_faces(model: LandmarkModel, image: np.ndarray, refine: int = 2, mirror: bool = True,
                 threshold: float = SEARCH_THRESHOLD, limit: int = SEARCH_CANDIDATES,
                 jitter=None) -> list[tuple[LandmarkResult, tuple]]:
    """[(landmarks, the crop's box)] of the most face-like crops of the image that do not overlap,
    most confident first, at most ``limit`` (see SEARCH_SIZES and SEARCH_CANDIDATES); [] when none
    is face-like."""
    h, w = image.shape[:2]
    crops = []
    for f in SEARCH_SIZES:
        side = f * min(h, w)
        ys = np.arange(side / 2, h - side / 2 + 1e-6, side / 4) if h > side else [h / 2]
        xs = np.arange(side / 2, w - side / 2 + 1e-6, side / 4) if w > side else [w / 2]
        crops += [((float(x), float(y)), float(side)) for y in ys for x in xs]
    confidences = model.face_confidences(image, crops)
    found, tried = [], []
    for i in np.argsort(-confidences, kind="stable"):
        (cx, cy), side = crops[i]
        if confidences[i] < threshold or len(found) == limit:
            break
        if any(abs(cx - tx) < ts / 2 and abs(cy - ty) < ts / 2 and side <= SEARCH_LARGER * ts
               for (tx, ty), ts in tried):
            continue                                 # a crop of a face already tried (not one around it)
        tried.append(((cx, cy), side))
        results = list(passes(model, image, model.predict(image, (cx, cy), side, 0.0, mirror=mirror), refine, mirror, jitter))
        face_like = min(r.face_confidence for r in results) >= threshold   # every pass must stay face-like
        if face_like and (len(tried) == 1 or results[-1].face_confidence >= SURE_THRESHOLD):
            found.append((results[-1], (cx - side / 3, cy - side / 3, cx + side / 3, cy + side / 3)))
    return found


def _overlap(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two point sets' boxes."""
    (ax0, ay0, ax1, ay1), (bx0, by0, bx1, by1) = box_of(a), box_of(b)
    inter = max(0.0, min(ax1, bx1) - max(ax0, bx0)) * max(0.0, min(ay1, by1) - max(ay0, by0))
    union = (ax1 - ax0) * (ay1 - ay0) + (bx1 - bx0) * (by1 - by0) - inter
    return inter / union if union > 0 else 0.0


def largest_face(candidates: list[tuple[LandmarkResult, tuple]]) -> tuple[LandmarkResult, tuple] | None:
    """A still photo's face among its candidates (result, box): of the faces the model is sure of
    (SURE_THRESHOLD) the largest wins, else the most confident candidate; None when there is none.
    Sure candidates that overlap (SAME_FACE_IOU, with the group's most confident one) are one face:
    its size and box are its most confident reading's, its points the mean of the readings that agree
    with that one (SAME_FACE_AGREE).

    Before, the first source to find anything won (the cascade's first pass, the search only behind
    an unsure detection), so a smaller distractor face or a false positive the model was sure of beat
    the face itself. Chosen on held-out renders framed like AFW with distractor faces
    (tools/synth_set.py, 300 faces, model v0.7.0, detect mode; NME mean / median): synth-eval-v8
    8.91 / 4.35% -> 7.18 / 4.30% with the most confident reading per face -> 7.12 / 4.23% with the
    mean of its readings; synth-eval-v7 7.89 / 4.45% -> 6.61 / 4.39% -> 6.57 / 4.36%."""
    if not candidates:
        return None
    sure = sorted((c for c in candidates if c[0].face_confidence >= SURE_THRESHOLD),
                  key=lambda c: -c[0].face_confidence)
    if not sure:
        return max(candidates, key=lambda c: c[0].face_confidence)
    faces: list[list[tuple[LandmarkResult, tuple]]] = []
    for c in sure:
        same = next((f for f in faces if _overlap(c[0].points, f[0][0].points) >= SAME_FACE_IOU), None)
        if same is None:
            faces.append([c])
        else:
            same.append(c)
    readings = max(faces, key=lambda f: face_side(f[0][0].points))
    best, box = readings[0]
    agree = SAME_FACE_AGREE * face_side(best.points)
    return mean_reading([r for r, _ in readings if np.linalg.norm(r.points - best.points, axis=1).mean() <= agree],
                        best.face_confidence), box


def landmarks_for_image(image: np.ndarray, box: tuple[float, float, float, float] | None = None,
                        model: LandmarkModel | None = None, detector: CascadeDetector | None = None,
                        refine: int | None = None, acquire_threshold: float = ACQUIRE_THRESHOLD,
                        mirror: bool = True, search: bool = True, jitter: bool = True) -> StillResult:
    """68 landmarks for the largest face in a photo (BGR or gray uint8), or for the face in ``box``.

    Without a box, the candidates are every cascade pass's detections whose first crop the model
    confirms (face confidence at least ``acquire_threshold``, the tracker's test), each acquired
    (``acquire``), and the model's own search (``search_faces``; never with a placeholder model,
    whose confidence means nothing); ``largest_face`` chooses among them.

    ``mirror``: every pass also reads the mirrored crop and averages (``LandmarkModel.predict``).
    Chosen on the same 300 held-out renders (model v0.2.0): given box NME mean 7.74 -> 7.12%,
    detect 19.89 -> 19.40%.

    The first crop comes from the box (no roll known); ``refine`` more passes re-crop from the
    predicted points, levelled by the eye line, which is the crop the tracker feeds the model live.
    After a detection, larger first crops are tried too (``acquire``). Default: 2 after a
    detection, 1 for a given box. Chosen on held-out renders (tools/synth_set.py, 300 faces, model
    v0.1.0; NME median detect 0/1/2/3 passes 13.7/9.8/9.1/8.6%, given box 6.9/6.7/6.8/6.9%, mean
    9.7/10.0/10.9/10.8%). ``jitter``: the last pass of each is read jittered (``STILL_JITTER``).
    """
    model = model or LandmarkModel.load()
    scale = model.info.crop_scale
    jitter = STILL_JITTER if jitter else None
    if box is None:
        detector = detector or CascadeDetector()
        detector.reset()                          # each photo is a new scene (see profile_every)
        confirm = confirmed_by(model, image, acquire_threshold, mirror)
        candidates = [(acquire(model, image, d, 2 if refine is None else max(0, refine), mirror, jitter=jitter), d.box)
                      for d in detector.detect(image, confirm, every_pass=True)]
        if search and not model.info.placeholder:
            candidates += search_faces(model, image, mirror=mirror, jitter=jitter)
        chosen = largest_face(candidates)
        if chosen is None:
            return StillResult(None, None)
        result, box = chosen
    else:
        *_, result = passes(model, image, model.predict(image, *crop_for_face_box(box, scale), mirror=mirror),
                            1 if refine is None else max(0, refine), mirror, jitter)
    return StillResult(result.points, tuple(float(v) for v in box), result.face_confidence)


# --- the per-frame pipeline ------------------------------------------------------------------------

STAGES = ("detect", "landmarks", "filter", "pose", "features", "total")


@dataclass
class PipelineOptions:
    model_path: str | None = None          # None: the packaged model
    threads: int = 1                       # onnxruntime intra-op threads
    detector: DetectorOptions = field(default_factory=DetectorOptions)
    filter: str = DEFAULT_FILTER           # "one_euro" | "kalman" (the seed's) | "none"
    filter_params: dict = field(default_factory=dict)
    pose: PoseOptions = field(default_factory=PoseOptions)
    features: FeatureOptions = field(default_factory=FeatureOptions)
    track_threshold: float = 0.5           # face confidence below this: the track is lost
    acquire_threshold: float = ACQUIRE_THRESHOLD   # ... and a fresh detection below this is not a face
    refine_on_acquire: bool = True         # after a detection, re-crop once from the first points
    # First crops tried around a detection (``acquire``). The still-image path tries ACQUIRE_SCALES;
    # the tracker only the detector's own: with ACQUIRE_SCALES the synthetic source measured the same
    # (one acquisition) and the Hamilton clip (v0.3.0) got its face back 2 frames after its first cut
    # instead of 8 but lost it for longer later (face rate 86.6 -> 85.5%).
    acquire_scales: tuple[float, ...] = (1.0,)
    min_inside: float = 0.5                # the face box must be at least this much inside the image
    # Read every crop and its mirror, averaged (LandmarkModel.predict): +0.26 ms per frame. On the
    # synthetic source (measure synthetic, one loop, v0.3.0): landmark NME median 4.74 -> 4.58%,
    # pose error median 2.34 -> 1.96 deg, blinks 5/5 either way.
    mirror: bool = True
    # Stage timings: wall clock (what a frame costs live); "cpu" = this thread's CPU time, for
    # benchmarks on a machine shared with other work (onnxruntime with 1 thread runs on this thread).
    clock: str = "wall"


class Pipeline:
    """One camera's pipeline: call ``process`` for each frame in order. Not thread-safe: one capture
    loop owns it; ``set_params``/``calibrate`` from other threads are applied at the next frame."""

    def __init__(self, options: PipelineOptions | None = None, model: LandmarkModel | None = None,
                 detector: CascadeDetector | None = None):
        self.options = options or PipelineOptions()
        self.detector = detector or CascadeDetector(self.options.detector)
        self.model = model
        self.degraded_reason: str | None = None
        if self.model is None:
            try:
                self.model = LandmarkModel.load(self.options.model_path, threads=self.options.threads)
            except ModelUnavailable as e:
                self.degraded_reason = f"landmark model unavailable, cascade only: {e.reason}"
                log.warning("%s", self.degraded_reason)
        self.filter = make_filter(self.options.filter, **self.options.filter_params)
        self.pose = PoseEstimator(self.options.pose)
        self.features = FeatureExtractor(self.options.features)
        self._track: np.ndarray | None = None     # last raw points: the next crop comes from them
        self._frame_id = 0
        self._pending: list = []                   # changes from other threads, applied between frames
        self._lock = threading.Lock()
        self._clock = time.thread_time_ns if self.options.clock == "cpu" else time.perf_counter_ns
        self.counters = {"frames": 0, "faces": 0, "detections": 0, "acquired": 0, "lost": 0, "errors": 0}

    # -- description --------------------------------------------------------------------------------
    @property
    def feature_names(self) -> list[str]:
        return list(FEATURE_NAMES)

    @property
    def stage_names(self) -> list[str]:
        return list(STAGES)

    @property
    def tracking(self) -> bool:
        return self._track is not None

    def health(self) -> tuple[str, str]:
        if self.degraded_reason:
            return "DEGRADED", self.degraded_reason
        return "SERVING", ""

    def describe(self) -> dict:
        return {"model": None if self.model is None else self.model.info.describe(),
                "degraded": self.degraded_reason, "params": self.get_params()}

    # -- parameters (any thread) --------------------------------------------------------------------
    def get_params(self) -> dict:
        return {"filter": self.filter.name, "filter_params": dict(self.options.filter_params),
                "track_threshold": self.options.track_threshold,
                "acquire_threshold": self.options.acquire_threshold,
                "calibration": self.features.calibration}

    def set_params(self, params: dict) -> dict:
        """Change the filter (``filter``, ``filter_params``) or thresholds; validated now, applied
        at the next frame. Unknown keys are an error (nothing is half-applied)."""
        allowed = {"filter", "filter_params", "track_threshold", "acquire_threshold"}
        unknown = set(params) - allowed
        if unknown:
            raise ValueError(f"unknown parameters {sorted(unknown)}; settable: {sorted(allowed)}")
        name = params.get("filter", self.filter.name)
        fparams = params.get("filter_params", self.options.filter_params if name == self.filter.name else {})
        if not isinstance(fparams, dict):
            raise ValueError("filter_params must be a map")
        new_filter = make_filter(name, **fparams) if ("filter" in params or "filter_params" in params) else None
        thresholds = {}
        for key in ("track_threshold", "acquire_threshold"):
            if key in params:
                v = params[key]
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
                    raise ValueError(f"{key} must be a number in 0..1")
                thresholds[key] = float(v)

        def apply() -> None:
            if new_filter is not None:
                self.filter = new_filter
                self.options.filter, self.options.filter_params = name, dict(fparams)
            for k, v in thresholds.items():
                setattr(self.options, k, v)

        with self._lock:
            self._pending.append(apply)
        return {**self.get_params(), **({"filter": name, "filter_params": dict(fparams)} if new_filter else {}),
                **thresholds}

    def calibrate(self, frames: int = 15) -> dict:
        """Take the user's neutral face from the next ``frames`` frames with a face."""
        with self._lock:
            self._pending.append(lambda: self.features.calibrate(frames))
        return {"calibration": "collecting", "frames": int(frames)}

    def reset(self) -> None:
        self._lose()

    # -- per frame ----------------------------------------------------------------------------------
    def process(self, image: np.ndarray, t_capture_ns: int, ground_truth: dict | None = None) -> Frame:
        with self._lock:
            pending, self._pending = self._pending, []
        for change in pending:
            change()
        t_start = self._clock()
        h, w = image.shape[:2]
        frame = Frame(frame_id=self._frame_id, t_capture_ns=int(t_capture_ns), image_size=(int(w), int(h)),
                      ground_truth=ground_truth)
        self._frame_id += 1
        self.counters["frames"] += 1
        timings = {name: 0.0 for name in STAGES}
        try:
            if self.model is None:
                self._cascade_only(image, frame, timings)
            else:
                self._track_face(image, frame, timings)
        except Exception as e:  # noqa: BLE001 - one bad frame must not end the capture loop
            self.counters["errors"] += 1
            log.exception("frame %d failed; tracking reset", frame.frame_id)
            self._lose()
            frame.face, frame.landmarks, frame.pose, frame.features, frame.events = False, None, None, {}, []
            frame.box = frame.face_confidence = frame.confidence = None
            del e
        timings["total"] = (self._clock() - t_start) / 1e6
        frame.timings_ms = timings
        frame.t_processed_ns = time.monotonic_ns()
        if frame.face:
            self.counters["faces"] += 1
        return frame

    def _lose(self) -> None:
        if self._track is not None:
            self.counters["lost"] += 1
        self._track = None
        self.filter.reset()
        self.pose.reset()
        self.features.reset()

    def _detect(self, image: np.ndarray, timings: dict, confirm=None):
        t = self._clock()
        found = self.detector.detect(image, confirm)
        timings["detect"] += (self._clock() - t) / 1e6
        self.counters["detections"] += 1
        return found[0] if found else None

    def _cascade_only(self, image: np.ndarray, frame: Frame, timings: dict) -> None:
        found = self._detect(image, timings)
        if found is not None:
            frame.face, frame.box, frame.face_confidence = True, found.box, None

    def _inside(self, points: np.ndarray, w: int, h: int) -> bool:
        x0, y0, x1, y1 = box_of(points)
        area = max(x1 - x0, 1e-6) * max(y1 - y0, 1e-6)
        ix = max(0.0, min(x1, w) - max(x0, 0.0))
        iy = max(0.0, min(y1, h) - max(y0, 0.0))
        return ix * iy / area >= self.options.min_inside

    def _track_face(self, image: np.ndarray, frame: Frame, timings: dict) -> None:
        o, model = self.options, self.model
        h, w = image.shape[:2]
        scale = model.info.crop_scale
        result = None
        t = self._clock()
        if self._track is not None:
            result = model.predict(image, *crop_for_points(self._track, scale), mirror=o.mirror)
            if result.face_confidence < o.track_threshold or not self._inside(result.points, w, h):
                result = None
                self._lose()
        timings["landmarks"] += (self._clock() - t) / 1e6
        if result is None:
            # the model's first pass on each candidate is its confirmation (timed as detection)
            found = self._detect(image, timings, confirmed_by(model, image, o.acquire_threshold, o.mirror))
            if found is None:
                return
            t = self._clock()
            result = acquire(model, image, found, int(o.refine_on_acquire), o.mirror, o.acquire_scales)
            timings["landmarks"] += (self._clock() - t) / 1e6
            if result.face_confidence < o.acquire_threshold or not self._inside(result.points, w, h):
                return
            self.counters["acquired"] += 1
        raw = result.points.astype(np.float64)
        self._track = raw
        t_s = frame.t_capture_ns / 1e9

        t = self._clock()
        smooth = self.filter(raw, t_s)
        timings["filter"] = (self._clock() - t) / 1e6

        t = self._clock()
        try:
            frame.pose = self.pose.estimate(smooth, (w, h))
        except (ValueError, cv2.error):
            frame.pose = None                        # degenerate points: no pose this frame
        timings["pose"] = (self._clock() - t) / 1e6

        t = self._clock()
        feats = self.features.update(raw, t_s, result.eye_open)   # raw points: the filter's lag would blunt blinks
        timings["features"] = (self._clock() - t) / 1e6

        frame.face = True
        frame.landmarks = smooth.astype(np.float32)
        frame.confidence = result.point_confidence
        frame.face_confidence = result.face_confidence
        frame.box = box_of(smooth)
        frame.features = feats.values
        frame.events = feats.events
