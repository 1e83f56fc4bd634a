"""Measurements behind the capture defaults (docs/capture.md). Not tests: numbers to report.

    python -m facemocap.server.measure filters            # jitter (still face) and lag (moving face)
    python -m facemocap.server.measure jitter             # the whole pipeline on a still face + camera noise
    python -m facemocap.server.measure detect             # cascade settings: real clips and renders
    python -m facemocap.server.measure detect-profile     # the profile fallback: hit rate by yaw, box mapping
    python -m facemocap.server.measure pipeline           # per-stage ms, one core, a real clip at 640x480
    python -m facemocap.server.measure clips              # face-present rate / re-acquisition, real clips
    python -m facemocap.server.measure events             # blink/wink events: labelled real clips, synthetic face
    python -m facemocap.server.measure events --moves     # ... and each clip moved by a pixel or two (test-retest)
    python -m facemocap.server.measure events --synthetic-seeds 10   # ... and ten synthetic faces, not one
    python -m facemocap.server.measure events --synthetic-only --closure-lead 0.2 --feature wink_min_s=0.3
    python -m facemocap.server.measure events --synthetic-only --readings R.jsonl; ... replay R.jsonl --feature ...
    python -m facemocap.server.measure synthetic          # end to end against the synthetic ground truth
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from dataclasses import fields
from pathlib import Path

import numpy as np

from facemocap.server.filters import make_filter

SHARED_VIDEOS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "videos"
FRONTAL_CLIPS = ("d3", "d18", "WDA_AlexandriaOcasioCortez_000")


def _pipeline(args, **options):
    """The live pipeline a measurement runs: one thread, ``--model`` and ``--eye-model`` (default: the packaged ones),
    and the FeatureOptions values given by ``--feature``."""
    from facemocap.server.features import FeatureOptions
    from facemocap.server.landmarks import LandmarkModel, eye_model_choice
    from facemocap.server.pipeline import Pipeline, PipelineOptions
    model = None
    if args.eye_model:
        model = LandmarkModel.load(args.model, eyes=eye_model_choice(args.eye_model))
    features = getattr(args, "feature", None)
    if features:
        options["features"] = FeatureOptions(**dict(features))
    return Pipeline(PipelineOptions(threads=1, model_path=args.model, **options), model=model)


_BOOLS = {"true": True, "1": True, "false": False, "0": False}


def _feature_option(text: str) -> tuple[str, float | int | bool]:
    """``NAME=VALUE`` for ``--feature``: NAME a numeric or yes/no FeatureOptions field, VALUE of its type (int, float,
    or true / false)."""
    from facemocap.server.features import FeatureOptions
    name, sep, value = text.partition("=")
    kinds = {f.name: type(f.default) for f in fields(FeatureOptions) if type(f.default) in (int, float, bool)}
    if not sep or name not in kinds:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE with NAME one of {', '.join(sorted(kinds))}; got {text!r}")
    if kinds[name] is bool:
        if value.lower() not in _BOOLS:
            raise argparse.ArgumentTypeError(f"{name}'s value must be true or false, got {value!r}")
        return name, _BOOLS[value.lower()]
    try:
        return name, kinds[name](value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name}'s value must be a{'n integer' if kinds[name] is int else ' number'}, "
                                         f"got {value!r}") from None


def _add_feature_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--feature", action="append", default=[], metavar="NAME=VALUE", type=_feature_option,
                        help="a FeatureOptions value to measure with (e.g. wink_min_s=0.3); repeatable")


# --- filters ---------------------------------------------------------------------------------------

def _face(iod: float = 100.0) -> np.ndarray:
    from facemocap.server.placeholder import mean_face_crop
    p = mean_face_crop().astype(np.float64)
    return (p - p.mean(axis=0)) * iod / np.hypot(*(p[45] - p[36])) + [320.0, 240.0]


def filter_scores(name: str, params: dict, noise_px: float = 1.0, fps: float = 30.0,
                  speed_px_s: float = 150.0, seconds: float = 20.0, seed: int = 0) -> dict:
    """Jitter: RMS error of the output around a still face's true points (input noise ``noise_px``
    per coordinate). Lag: on the same face moving at a constant ``speed_px_s``, the mean distance the
    output trails the truth, in ms. Also the RMS error on a head sweeping sinusoidally (0.5 Hz, 80 px)."""
    rng = np.random.default_rng(seed)
    base = _face()
    n = int(seconds * fps)
    ts = np.arange(n) / fps
    warm = int(2 * fps)

    f = make_filter(name, **params)
    still = np.array([f(base + rng.normal(0, noise_px, base.shape), t) for t in ts])[warm:]
    jitter = float(np.sqrt(np.mean((still - base) ** 2)))

    f = make_filter(name, **params)
    shift = speed_px_s * ts
    moving = np.array([f(base + [s, 0.0] + rng.normal(0, noise_px, base.shape), t) for s, t in zip(shift, ts)])
    trail = (base[None, :, 0] + shift[:, None] - moving[:, :, 0])[warm:]
    lag_ms = float(np.mean(trail) / speed_px_s * 1000.0)

    f = make_filter(name, **params)
    sweep = 80.0 * np.sin(2 * np.pi * 0.5 * ts)
    out = np.array([f(base + [s, 0.0] + rng.normal(0, noise_px, base.shape), t) for s, t in zip(sweep, ts)])
    sweep_rms = float(np.sqrt(np.mean((out[warm:] - (base + np.c_[sweep, np.zeros(n)][:, None, :])[warm:]) ** 2)))
    return {"filter": name, **params, "jitter_px": round(jitter, 3), "lag_ms": round(lag_ms, 1),
            "sweep_rms_px": round(sweep_rms, 3)}


def cmd_filters(args) -> None:
    rows = [filter_scores("none", {}, args.noise), filter_scores("kalman", {}, args.noise)]
    for mc in (0.3, 0.5, 1.0, 2.0):
        for beta in (0.0, 0.005, 0.01, 0.02, 0.05, 0.1):
            rows.append(filter_scores("one_euro", {"min_cutoff": mc, "beta": beta}, args.noise))
    for r in rows:
        print(json.dumps(r))


def cmd_jitter(args) -> None:
    """The whole pipeline on a still face with camera noise (Gaussian, sigma grey levels, fresh each
    frame): per filter, the RMS frame-to-frame motion and the RMS spread of the published landmarks
    around their mean, in px and in eye-corner distances (the model's own jitter, then filtered)."""
    import cv2
    from facemocap.synth import SyntheticFace
    stills = {"synthetic frame 0": SyntheticFace(width=640, height=480, fps=30, seed=0).frame(0)[0]}
    real = SHARED_VIDEOS / "d18.mp4"
    if real.is_file():
        stills["d18 frame 0 (real)"] = next(_frames(real, (640, 480)))
    rng = np.random.default_rng(0)
    for label, still in stills.items():
        for name in ("none", "kalman", "one_euro"):
            pipeline = _pipeline(args, filter=name)
            pts = []
            for i in range(args.frames):
                noisy = np.clip(still + rng.normal(0, args.sigma, still.shape), 0, 255).astype(np.uint8)
                f = pipeline.process(noisy, int(i * 1e9 / 30))
                if f.landmarks is not None and i >= 30:
                    pts.append(f.landmarks.astype(np.float64))
            if len(pts) < 2:
                print(json.dumps({"still": label, "filter": name, "error": "no face tracked"}))
                continue
            p = np.array(pts)
            iod = float(np.median(np.linalg.norm(p[:, 45] - p[:, 36], axis=1)))
            step = float(np.sqrt(np.mean(np.sum(np.diff(p, axis=0) ** 2, axis=2))))
            spread = float(np.sqrt(np.mean(np.sum((p - p.mean(axis=0)) ** 2, axis=2))))
            print(json.dumps({"still": label, "filter": name, "sigma": args.sigma, "frames": len(p),
                              "frame_to_frame_px": round(step, 3), "spread_px": round(spread, 3),
                              "spread_iod": round(spread / iod, 5), "iod_px": round(iod, 1)}))


# --- video clips ------------------------------------------------------------------------------------

def clip_fps(path: Path) -> float:
    """The clip's own frame rate (30 when the container does not say): frames are timed by it."""
    import cv2
    cap = cv2.VideoCapture(str(path))
    fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
    cap.release()
    return fps


def _frames(path: Path, pad_to: tuple[int, int] | None = None):
    import cv2
    cap = cv2.VideoCapture(str(path))
    while True:
        ok, image = cap.read()
        if not ok:
            break
        if pad_to is not None:
            h, w = image.shape[:2]
            scale = min(1.0, pad_to[0] / w, pad_to[1] / h)
            if scale < 1.0:
                image = cv2.resize(image, (int(w * scale), int(h * scale)), interpolation=cv2.INTER_AREA)
                h, w = image.shape[:2]
            left, top = (pad_to[0] - w) // 2, (pad_to[1] - h) // 2
            image = cv2.copyMakeBorder(image, top, pad_to[1] - h - top, left, pad_to[0] - w - left,
                                       cv2.BORDER_CONSTANT, value=(0, 0, 0))
        yield image
    cap.release()


def _one_core() -> str:
    import os
    if hasattr(os, "sched_setaffinity"):
        core = sorted(os.sched_getaffinity(0))[-1]
        os.sched_setaffinity(0, {core})
        return f"pinned to core {core}"
    return "not pinned (no sched_setaffinity here)"


def cmd_pipeline(args) -> None:
    """Per-stage processing time of tracked frames on one core: a real clip padded to 640x480."""
    pinned = _one_core()
    clip = Path(args.clip) if args.clip else SHARED_VIDEOS / "d18.mp4"
    frames = list(_frames(clip, (640, 480)))
    pipeline = _pipeline(args, clock=args.clock)
    rows = []
    for rep in range(args.repeat):
        for i, image in enumerate(frames):
            f = pipeline.process(image, int((rep * len(frames) + i) * 1e9 / 30))
            if rep or i >= 10:
                rows.append((f.timings_ms, f.face and f.timings_ms["detect"] == 0.0))
    tracked = [t for t, is_tracked in rows if is_tracked]
    out = {"clip": clip.name, "frames": len(rows), "tracked_frames": len(tracked), "cpu": pinned, "clock": args.clock,
           "model": None if pipeline.model is None else pipeline.model.info.describe()}
    for name in pipeline.stage_names:
        v = np.array([t[name] for t in tracked]) if tracked else np.zeros(1)
        out[name] = {"median_ms": round(float(np.median(v)), 3), "p99_ms": round(float(np.percentile(v, 99)), 3)}
    print(json.dumps(out, indent=1))


def clip_report(pipeline, path: Path) -> dict:
    """On a clip, timed at its own frame rate: face-present rate, acquisitions, no-face runs, and for each
    scene cut (a frame whose mean absolute difference from the previous one exceeds 22 grey levels; the
    clips' median is 5) the frames until a face is tracked again (0 = the cut frame itself already has one)."""
    import cv2
    faces, acquired_at, lost_at, cuts = [], [], [], []
    was = False
    previous = None
    fps = clip_fps(path)
    for i, image in enumerate(_frames(path)):
        gray = cv2.cvtColor(cv2.resize(image, (160, 90)), cv2.COLOR_BGR2GRAY).astype(np.float32)
        if previous is not None and float(np.mean(np.abs(gray - previous))) > 22.0:
            cuts.append(i)
        previous = gray
        acquired = pipeline.counters["acquired"]
        f = pipeline.process(image, int(i * 1e9 / fps))
        if pipeline.counters["acquired"] > acquired:
            acquired_at.append(i)
        faces.append(bool(f.face))
        if was and not f.face:
            lost_at.append(i)
        was = f.face
    faces_arr = np.array(faces)
    gaps = []   # lengths of no-face runs after a face had been seen
    run = 0
    for i, face in enumerate(faces):
        if not face:
            run += 1
        else:
            if run and i - run > 0:
                gaps.append(run)
            run = 0
    reacquire, redetect = [], []
    for c in cuts:
        later = [j for j in range(c, len(faces)) if faces[j]]
        reacquire.append(later[0] - c if later else None)
        fresh = [j for j in acquired_at if j >= c]
        redetect.append(fresh[0] - c if fresh else None)   # frames until a new detection took over
    return {"frames": len(faces), "face_rate": round(float(faces_arr.mean()), 4),
            "cuts": cuts, "frames_to_face_after_cut": reacquire, "frames_to_new_acquisition_after_cut": redetect,
            "acquisitions": pipeline.counters["acquired"], "detections": pipeline.counters["detections"],
            "lost": pipeline.counters["lost"], "no_face_runs": gaps}


def cmd_clips(args) -> None:
    """Face-present rate on the frontal clips; acquisitions and no-face runs on the Hamilton clip."""
    for name in (*FRONTAL_CLIPS, "d13", "short_hamilton_clip"):
        path = SHARED_VIDEOS / f"{name}.mp4"
        if not path.is_file():
            print(json.dumps({"clip": name, "error": "not found"}))
            continue
        pipeline = _pipeline(args)
        report = clip_report(pipeline, path)
        print(json.dumps({"clip": name, **report}))


# --- detection settings ----------------------------------------------------------------------------

def _renders(count: int, seed: int = 4):
    """Near-frontal random renders (no occluders) with their tight landmark boxes."""
    from dataclasses import replace

    from facemocap.server.crop import box_of
    from facemocap.synth import render, sample_face
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        fp = sample_face(rng)
        if abs(fp.yaw) > 30 or abs(fp.pitch) > 20:
            continue
        fp = replace(fp, scene=replace(fp.scene, hand=False, bars=0, distractors=0))
        img, pts, _ = render(fp, width=320, height=320, face_px=float(rng.uniform(90, 160)))
        out.append((img, np.array(box_of(pts))))
    return out


def cmd_detect(args) -> None:
    """Cascade settings: detection rate on the real clips (every 3rd frame) and on renders (a hit is a
    box centred within half a face of the true one), the median cost, and the box->landmark mapping."""
    from facemocap.server.detect import CascadeDetector, DetectorOptions
    clips = {name: list(_frames(SHARED_VIDEOS / f"{name}.mp4"))[::3] for name in (*FRONTAL_CLIPS, "d13")
             if (SHARED_VIDEOS / f"{name}.mp4").is_file()}
    renders = _renders(args.renders)
    for cascade in ("haarcascade_frontalface_default.xml", "haarcascade_frontalface_alt2.xml"):
        for equalize in ("hist", "clahe", "none"):
            for scale, neighbours in ((1.05, 3), (1.1, 3), (1.1, 4), (1.2, 3), (1.2, 5)):
                det = CascadeDetector(DetectorOptions(cascade=cascade, equalize=equalize, scale_factor=scale,
                                                      min_neighbors=neighbours))
                cost, row = [], {}
                for name, frames in clips.items():
                    hits = 0
                    for image in frames:
                        t = time.perf_counter()
                        hits += bool(det.detect(image))
                        cost.append(time.perf_counter() - t)
                    row[name] = round(hits / len(frames), 3)
                hit = wrong = 0
                mapping = []
                for image, tb in renders:
                    found = det.detect(image)
                    if not found:
                        continue
                    x0, y0, x1, y1 = found[0].box
                    bw = x1 - x0
                    c, tc = np.array([(x0 + x1) / 2, (y0 + y1) / 2]), (tb[:2] + tb[2:]) / 2
                    if np.linalg.norm(c - tc) < 0.5 * (tb[2] - tb[0]):
                        hit += 1
                        mapping.append([(tc[0] - c[0]) / bw, (tc[1] - c[1]) / bw, max(tb[2] - tb[0], tb[3] - tb[1]) / bw])
                    else:
                        wrong += 1
                m = np.median(mapping, axis=0) if mapping else [np.nan] * 3
                print(json.dumps({"cascade": cascade, "equalize": equalize, "scale": scale, "neighbours": neighbours,
                                  "real_clips": row, "renders_hit": round(hit / len(renders), 3),
                                  "renders_wrong": round(wrong / len(renders), 3),
                                  "median_ms_real": round(1e3 * float(np.median(cost)), 2),
                                  "box_to_landmarks": {"dx": round(float(m[0]), 3), "dy": round(float(m[1]), 3),
                                                       "side": round(float(m[2]), 3)}}))


def cmd_detect_profile(args) -> None:
    """Frontal cascade alone vs with the profile fallback, by |yaw| on renders (no occluders), and the
    median profile-box -> landmark-box mapping (as BOX_TO_LANDMARKS; mirrored boxes folded back)."""
    from dataclasses import replace

    from facemocap.server.crop import box_of
    from facemocap.server.detect import CascadeDetector, DetectorOptions
    from facemocap.synth import render, sample_face
    rng = np.random.default_rng(args.seed)
    detectors = {"frontal": CascadeDetector(DetectorOptions(profile_cascade="")),
                 "with_profile": CascadeDetector(DetectorOptions(profile_every=1))}
    bins = ((0, 20), (20, 40), (40, 60), (60, 81))
    hits = {name: {b: [] for b in bins} for name in detectors}
    mapping, wrong, cost = [], 0, []
    while sum(len(v) for v in hits["frontal"].values()) < args.renders:
        fp = sample_face(rng)
        if abs(fp.pitch) > 25:
            continue
        fp = replace(fp, yaw=float(rng.uniform(-80, 80)), scene=replace(fp.scene, hand=False, bars=0, distractors=0))
        img, pts, _ = render(fp, width=320, height=320, face_px=float(rng.uniform(90, 150)))
        tb = np.array(box_of(pts))
        tc, side = (tb[:2] + tb[2:]) / 2, max(tb[2] - tb[0], tb[3] - tb[1])
        b = next(b for b in bins if b[0] <= abs(fp.yaw) < b[1])
        for name, det in detectors.items():
            t = time.perf_counter()
            found = det.detect(img)
            cost.append((name, time.perf_counter() - t))
            ok = False
            if found:
                x0, y0, x1, y1 = found[0].box
                c, bw = np.array([(x0 + x1) / 2, (y0 + y1) / 2]), x1 - x0
                ok = bool(np.linalg.norm(c - tc) < 0.5 * (tb[2] - tb[0]))
                if name == "with_profile" and found[0].kind != "frontal":
                    wrong += not ok
                    if ok:
                        sign = -1.0 if found[0].kind == "profile_mirrored" else 1.0
                        mapping.append([sign * (tc[0] - c[0]) / bw, (tc[1] - c[1]) / bw, side / bw])
            hits[name][b].append(ok)
    m = np.median(mapping, axis=0) if mapping else [np.nan] * 3
    print(json.dumps({"renders": args.renders,
                      "hit_rate_by_abs_yaw": {name: {f"{lo}-{hi}": round(float(np.mean(v)), 3) if v else None
                                                     for (lo, hi), v in h.items()} for name, h in hits.items()},
                      "median_ms": {name: round(1e3 * float(np.median([c for n, c in cost if n == name])), 2) for name in detectors},
                      "profile_detections_off_face": wrong, "profile_detections_used": len(mapping),
                      "profile_to_landmarks": {"dx": round(float(m[0]), 3), "dy": round(float(m[1]), 3), "side": round(float(m[2]), 3)}}))


# --- synthetic end to end --------------------------------------------------------------------------

def _allocentric(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """The rotation relative to the ray from the camera to the face (what the renderer's ground truth
    is: it renders every face as if centred on the optical axis, then places it in the image)."""
    import cv2
    ray = np.asarray(translation, np.float64) / max(np.linalg.norm(translation), 1e-9)
    axis = np.cross([0.0, 0.0, 1.0], ray)
    angle = np.arcsin(np.clip(np.linalg.norm(axis), -1.0, 1.0))
    r_ray, _ = cv2.Rodrigues(axis / max(np.linalg.norm(axis), 1e-12) * angle)
    return r_ray.T @ rotation


# The renderer names eyes by image side (its "left" is points 36-41); our events follow ARKit, which
# names them by the face's own side (wink_left = points 42-47).
TRUTH_EVENT_NAMES = {"blink": "blink", "wink_left": "wink_right", "wink_right": "wink_left"}


def matched_episodes(episodes, found, slack: int = 3) -> list[int]:
    """The true episodes ``(name, first, last)`` (their indices) that a found event ``(name, frame)``
    matches: the same kind, fired within the episode or ``slack`` frames around it, at most one event
    per episode. A found event that matches nothing (a wrong kind included) is a false event."""
    hits, used = [], set()
    for j, (name, a, b) in enumerate(episodes):
        for k, (e, i) in enumerate(found):
            if k not in used and e == name and a - slack <= i <= b + slack:
                hits.append(j)
                used.add(k)
                break
    return hits


def match_events(episodes, found, slack: int = 3) -> int:
    """How many true episodes the found events match (``matched_episodes``)."""
    return len(matched_episodes(episodes, found, slack))


def synthetic_report(pipeline, face, frames: int, truth_points: bool = False) -> dict:
    """Landmark error (px and NME), pose error (deg) and blink/wink detection against the truth.
    ``truth_points``: feed the true landmarks to filter/pose/features instead of the model's (the floor
    of everything after the landmarks). ``readings`` in the report: what the event logic was given, frame by frame
    (``EyeEvents.record``), for ``replay``."""
    import cv2
    from facemocap.server.pose import euler_from_rotation, rotation_error_deg, rotation_from_euler
    nme, px, rot_err, ypr_err, faces = [], [], [], [], 0
    events_true, events_found = [], []
    readings = pipeline.features.eye_events.record = []
    for i in range(frames):
        image, truth = face.frame(i)
        gt = np.asarray(truth["landmarks"], np.float64)
        if truth_points:
            f = _process_points(pipeline, gt, image.shape[1::-1], int(i * 1e9 / face.fps))
        else:
            f = pipeline.process(image, int(i * 1e9 / face.fps), None)
        iod = np.linalg.norm(gt[45] - gt[36])
        if f.face and f.landmarks is not None:
            faces += 1
            d = np.linalg.norm(f.landmarks - gt, axis=1)
            px.append(d.mean())
            nme.append(d.mean() / iod)
        if f.pose is not None:
            r_est, _ = cv2.Rodrigues(f.pose.rvec)
            r_est = _allocentric(r_est, f.pose.translation)
            r_true = rotation_from_euler(truth["yaw"], truth["pitch"], truth["roll"])
            rot_err.append(rotation_error_deg(r_est, r_true))
            ypr_err.append(np.abs(np.array(euler_from_rotation(r_est)) - [truth["yaw"], truth["pitch"], truth["roll"]]))
        for name in ("blink", "wink_left", "wink_right"):
            if truth.get(name):
                events_true.append((TRUTH_EVENT_NAMES[name], i))
        events_found += [(e, i) for e in f.events]
    # Truth episodes: runs of frames flagged blink / wink_*.
    episodes = []
    for name in ("blink", "wink_left", "wink_right"):
        idx = sorted(i for n, i in events_true if n == name)
        for i in idx:
            if episodes and episodes[-1][0] == name and i - episodes[-1][2] <= 1:
                episodes[-1][2] = i
            else:
                episodes.append([name, i, i])
    matched = match_events(episodes, events_found)
    ypr = np.array(ypr_err) if ypr_err else np.zeros((1, 3))
    return {
        "frames": frames, "face_rate": round(faces / frames, 4),
        "landmark_nme_median": round(float(np.median(nme)), 4) if nme else None,
        "landmark_nme_mean": round(float(np.mean(nme)), 4) if nme else None,
        "landmark_px_median": round(float(np.median(px)), 2) if px else None,
        "pose_error_deg_median": round(float(np.median(rot_err)), 2) if rot_err else None,
        "pose_error_deg_p90": round(float(np.percentile(rot_err, 90)), 2) if rot_err else None,
        "yaw_pitch_roll_abs_error_deg_median": [round(float(v), 2) for v in np.median(ypr, axis=0)],
        "true_eye_episodes": len(episodes), "detected_events": len(events_found), "matched": matched,
        "false_events": len(events_found) - matched,
        "episodes": [f"{n}@{a}-{b}" for n, a, b in episodes], "events": [f"{e}@{i}" for e, i in events_found],
        "episode_frames": episodes, "fps": face.fps, "readings": readings,
    }


def replay_events(readings: list, fps: float, options) -> list[tuple[str, int]]:
    """The events ``EyeEvents`` with ``options`` reports on recorded readings (``synthetic_report``'s), as
    ``(name, frame)``: the event logic judged again without running the models. Exact for the options that only
    decide events (``wink_min_s``, ``wink_margin``); ``close_at`` and ``open_at`` also decide which frames feed the
    automatic neutral, so a replay with other values of those is an approximation."""
    from facemocap.server.features import EyeEvents
    events = EyeEvents(options)
    found = []
    for r in readings:
        if r is None:
            events.reset()
        else:
            t, left, right, seen_l, seen_r = r
            found += [(e, int(round(t * fps))) for e in events.update(t, left, right, {"L": seen_l, "R": seen_r})]
    return found


def _process_points(pipeline, points: np.ndarray, size, t_ns: int):
    """The pipeline's stages after the landmarks, on given points (a Frame like ``process`` makes)."""
    from facemocap.protocol.frame import Frame
    smooth = pipeline.filter(points, t_ns / 1e9)
    feats = pipeline.features.update(points, t_ns / 1e9)
    return Frame(frame_id=0, t_capture_ns=t_ns, face=True, landmarks=smooth.astype(np.float32),
                 pose=pipeline.pose.estimate(smooth, tuple(size)), features=feats.values, events=feats.events)


def cmd_synthetic(args) -> None:
    from facemocap.synth import SyntheticFace
    face = SyntheticFace(width=640, height=480, fps=30, seed=args.seed)
    frames = args.loops * face.frames
    for name in args.filters.split(","):
        pipeline = _pipeline(args, filter=name)
        report = synthetic_report(pipeline, face, frames, truth_points=args.truth_points)
        print(json.dumps({"filter": name, "seed": args.seed, "points": "truth" if args.truth_points else "model",
                          **{k: v for k, v in report.items() if k not in ("readings", "episode_frames")}}))


# --- blink and wink events on real clips -----------------------------------------------------------
# Eye-closure episodes of the three reference clips, labelled by eye from contact sheets of every
# frame's eye band (session 22): (event, first frame, last frame). Names follow ARKit: wink_left is the
# face's left eye, the image's right in these unmirrored clips. d3's closures from 56 and from 210 last
# seconds (eyes shut, then looking down with the lids at most a slit) and are one blink each.
# d13 (glasses, a webcam-like portrait clip; its smiles, about frames 160-280, narrow the eyes without
# closing them) was labelled the same way in session 28, before any model's events on it were seen:
# frames with the lids at least half shut.
CLIP_EVENTS = {
    "d3": [("wink_left", 5, 21), ("wink_right", 31, 52), ("blink", 56, 164), ("blink", 210, 273)],
    "d18": [("blink", 93, 98), ("blink", 185, 188)],
    "WDA_AlexandriaOcasioCortez_000": [("blink", a, b) for a, b in ((9, 12), (25, 27), (34, 36), (56, 58), (80, 82),
                                                                     (96, 98), (110, 111), (129, 130), (150, 151),
                                                                     (177, 178))],
    "d13": [("blink", 42, 46), ("blink", 78, 82), ("blink", 102, 105), ("blink", 314, 317)],
}


# Test-retest (session 34): the same clip moved by a pixel or two, or scaled by 2 %, as two takes of one
# scene would be framed. Events are thresholds on eye openness, and the shipped pair's own events on d3,
# d18 and WDA came out 13 to 16 matched with 0 or 1 false over these moves (unmoved: 15 / 0): one run's
# count can differ between two takes as much as between two models. The first move is none.
EVENT_MOVES = ((0, 0, 1.0), (1, 0, 1.0), (0, 1, 1.0), (-1, 0, 1.0), (0, -1, 1.0), (2, 1, 1.0), (-1, 2, 1.0),
               (1, -2, 1.0), (0, 0, 0.98), (0, 0, 1.02))


def moved(image: np.ndarray, dx: float, dy: float, scale: float) -> np.ndarray:
    """``image`` scaled about its centre and shifted by (dx, dy) pixels, the border repeated."""
    import cv2
    if (dx, dy, scale) == (0, 0, 1.0):
        return image
    h, w = image.shape[:2]
    cx, cy = (w - 1) / 2, (h - 1) / 2                 # the centre pixel stays put (pixel centres at integers)
    m = np.array([[scale, 0.0, (1 - scale) * cx + dx], [0.0, scale, (1 - scale) * cy + dy]])
    return cv2.warpAffine(image, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def clip_events_report(pipeline, path: Path, episodes, move: tuple[float, float, float] = (0, 0, 1.0)) -> dict:
    """The live pipeline's blink/wink events on a clip (timed at its own frame rate) against labelled
    episodes; ``move`` (dx, dy, scale) moves every frame first (``moved``)."""
    fps, found = clip_fps(path), []
    for i, image in enumerate(_frames(path)):
        found += [(e, i) for e in pipeline.process(moved(image, *move), int(i * 1e9 / fps)).events]
    hits = matched_episodes(episodes, found)
    return {"episodes": len(episodes), "detected_events": len(found), "matched": len(hits),
            "false_events": len(found) - len(hits), "events": [f"{e}@{i}" for e, i in found], "hits": hits}


def retest_summary(episodes, reports: list[dict]) -> dict:
    """One clip's events over several moves: matched and false (mean, fewest, most), and each episode's
    share of the moves that found it ("<event>@<first frame>": share)."""
    matched = np.array([r["matched"] for r in reports], float)
    false = np.array([r["false_events"] for r in reports], float)
    found = {f"{name}@{a}": sum(j in r["hits"] for r in reports) / len(reports)
             for j, (name, a, _) in enumerate(episodes)}
    return {"moves": len(reports), "matched_mean": float(matched.mean()), "matched_range": [int(matched.min()), int(matched.max())],
            "false_mean": float(false.mean()), "false_range": [int(false.min()), int(false.max())], "episodes_found": found}


# A synthetic face's event counts, in the order the totals over faces add them up.
EVENT_COUNTS = ("true_eye_episodes", "matched", "false_events")


def cmd_events(args) -> None:
    """Blink/wink events on the labelled real clips, then on the synthetic source (the daemon's defaults).
    ``--moves``: each real clip also under every EVENT_MOVES move, and a summary line per clip.
    ``--synthetic-seeds N``: the synthetic source as N faces (seeds 0..N-1: identity, look, background), and
    their totals; its second wink comes with the head turned about 30 degrees, where eye stages read open eyes
    narrow (docs/model.md, session 34: the shipped pair 49 of 50 over ten seeds, one false)."""
    if args.synthetic_seeds < 1:
        raise SystemExit(f"--synthetic-seeds must be 1 or more, not {args.synthetic_seeds}")
    for name, episodes in ({} if args.synthetic_only else CLIP_EVENTS).items():
        path = SHARED_VIDEOS / f"{name}.mp4"
        if not path.is_file():
            print(json.dumps({"clip": name, "error": "not found"}))
            continue
        reports = []
        for move in EVENT_MOVES if args.moves else EVENT_MOVES[:1]:
            reports.append(clip_events_report(_pipeline(args), path, episodes, move))
            print(json.dumps({"clip": name, **({"move": list(move)} if args.moves else {}), **reports[-1]}), flush=True)
        if args.moves:
            print(json.dumps({"clip": name, "retest": retest_summary(episodes, reports)}), flush=True)
    totals = np.zeros(3, int)
    with open(args.readings, "w") if args.readings else contextlib.nullcontext() as kept:
        _synthetic_events(args, totals, kept)
    if args.synthetic_seeds > 1:
        print(json.dumps({"clip": "synthetic", "seeds": args.synthetic_seeds,
                          **dict(zip(EVENT_COUNTS, map(int, totals)))}))


def _synthetic_events(args, totals: np.ndarray, kept) -> None:
    """``cmd_events``' synthetic faces: a line each, their counts added to ``totals``, their readings to ``kept``."""
    from facemocap.synth import SyntheticFace
    for seed in range(args.synthetic_seeds):
        face = SyntheticFace(width=640, height=480, fps=30, seed=seed, wink_squint=args.wink_squint,
                             closure_lead=args.closure_lead, wink_reopen=args.wink_reopen)
        report = synthetic_report(_pipeline(args), face, face.frames)
        totals += [report[k] for k in EVENT_COUNTS]
        if kept is not None:
            kept.write(json.dumps({"seed": seed, **{k: report[k] for k in ("fps", "episode_frames", "readings")}}) + "\n")
        print(json.dumps({"clip": "synthetic", **({"seed": seed} if args.synthetic_seeds > 1 else {}),
                          **({"wink_squint": args.wink_squint} if args.wink_squint else {}),
                          **({"closure_lead": args.closure_lead} if args.closure_lead is not None else {}),
                          **({"wink_reopen": args.wink_reopen} if args.wink_reopen is not None else {}), **{k: report[k] for k in (
            "true_eye_episodes", "detected_events", "matched", "false_events", "events")}}), flush=True)


def cmd_replay(args) -> None:
    """The synthetic faces' recorded eye readings (``events --readings``) through the event logic with ``--feature``
    values: each face's matched / false events, then the totals. Seconds, where measuring again takes minutes."""
    from facemocap.server.features import FeatureOptions
    options = FeatureOptions(**dict(args.feature))
    totals = np.zeros(3, int)
    with open(args.readings) as f:
        for line in f:
            face = json.loads(line)
            episodes = [tuple(e) for e in face["episode_frames"]]
            found = replay_events(face["readings"], face["fps"], options)
            matched = match_events(episodes, found)
            counts = (len(episodes), matched, len(found) - matched)
            totals += counts
            print(json.dumps({"seed": face["seed"], **dict(zip(EVENT_COUNTS, counts)),
                              "events": [f"{e}@{i}" for e, i in found]}))
    print(json.dumps({"faces": "all", **dict(zip(EVENT_COUNTS, map(int, totals)))}))


# --- entry -----------------------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m facemocap.server.measure", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", help="ONNX landmark model (default: the packaged one)")
    parser.add_argument("--eye-model", help="ONNX eye model (default: the packaged one; none: off)")
    sub = parser.add_subparsers(dest="what", required=True)
    p = sub.add_parser("filters")
    p.add_argument("--noise", type=float, default=1.0, help="landmark noise, px per coordinate")
    p.set_defaults(func=cmd_filters)
    p = sub.add_parser("jitter")
    p.add_argument("--sigma", type=float, default=4.0, help="camera noise, grey levels")
    p.add_argument("--frames", type=int, default=150)
    p.set_defaults(func=cmd_jitter)
    p = sub.add_parser("detect")
    p.add_argument("--renders", type=int, default=70)
    p.set_defaults(func=cmd_detect)
    p = sub.add_parser("detect-profile")
    p.add_argument("--renders", type=int, default=240)
    p.add_argument("--seed", type=int, default=7)
    p.set_defaults(func=cmd_detect_profile)
    p = sub.add_parser("pipeline")
    p.add_argument("--clip", help="video (default ../shared/data/videos/d18.mp4), padded to 640x480")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--clock", choices=["wall", "cpu"], default="wall",
                   help="cpu: this thread's CPU time (use on a machine shared with other work)")
    p.set_defaults(func=cmd_pipeline)
    p = sub.add_parser("clips")
    p.set_defaults(func=cmd_clips)
    p = sub.add_parser("events")
    p.add_argument("--moves", action="store_true",
                   help="also each real clip moved by 1-2 px or scaled by 2 %% (test-retest), with a summary")
    p.add_argument("--synthetic-seeds", type=int, default=1, metavar="N",
                   help="the synthetic source as N faces, seeds 0..N-1 (default 1: the daemon's demo face)")
    p.add_argument("--synthetic-only", action="store_true", help="skip the real clips")
    p.add_argument("--wink-squint", type=float, default=0.0, metavar="S",
                   help="the synthetic faces' open eye closes by S of each wink, as real winks narrow it (default 0)")
    p.add_argument("--closure-lead", type=float, default=None, metavar="L",
                   help="append to each synthetic face's loop a long closure of both eyes, one eye shutting L s "
                        "before the other (default: none)")
    p.add_argument("--wink-reopen", type=float, default=None, metavar="R",
                   help="append instead a wink that runs into a long closure of both eyes, the winking eye reopening "
                        "to R of its opening for about 0.1 s between (default: none)")
    _add_feature_option(p)
    p.add_argument("--readings", metavar="PATH", help="keep the synthetic faces' eye readings here, for replay")
    p.set_defaults(func=cmd_events)
    p = sub.add_parser("replay")
    p.add_argument("readings", help="a file from events --readings")
    _add_feature_option(p)
    p.set_defaults(func=cmd_replay)
    p = sub.add_parser("synthetic")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--loops", type=int, default=1)
    p.add_argument("--filters", default="one_euro,kalman,none")
    p.add_argument("--truth-points", action="store_true", help="true landmarks instead of the model's")
    p.set_defaults(func=cmd_synthetic)
    args = parser.parse_args(argv)
    args.func(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
