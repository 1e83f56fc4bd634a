"""Per-frame processing time of facemocap's pipeline and of peer pipelines, on the same clip.

Each pipeline runs in its own process, pinned to one core, over the same real clip letterboxed to
640×480; only the processing call is timed (decoding the video is not). The peers live in a
separate, optional virtual environment (they pin old numpy and their own OpenCV), never in
facemocap's runtime dependencies: see docs/benchmarks.md, ``make bench-peers``.

Run as a script by ``facemocap bench --peers``; it only needs OpenCV and numpy at import time, so
the same file serves the main venv (``--pipeline facemocap``) and the peers' venv
(``--pipeline dlib-seed`` or ``--pipeline mediapipe-facemesh``). It prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Callable, Iterator

import cv2
import numpy as np

SIZE = (640, 480)        # (width, height) of the published goal
WARMUP_FRAMES = 5        # model loading and first allocations are not per-frame cost


def letterbox(image: np.ndarray, size: tuple[int, int] = SIZE) -> np.ndarray:
    """Scale to fit inside ``size`` (never up), centre on black: a 512×512 clip becomes 480×480 in 640×480."""
    w, h = size
    ih, iw = image.shape[:2]
    s = min(w / iw, h / ih, 1.0)
    if s < 1.0:
        image = cv2.resize(image, (round(iw * s), round(ih * s)), interpolation=cv2.INTER_AREA)
    ih, iw = image.shape[:2]
    out = np.zeros((h, w, 3), np.uint8)
    y, x = (h - ih) // 2, (w - iw) // 2
    out[y:y + ih, x:x + iw] = image
    return out


def clip_frames(path: str, limit: int | None = None) -> Iterator[np.ndarray]:
    cap = cv2.VideoCapture(path)
    if not cap.isOpened():
        raise RuntimeError(f"cannot open video {path!r}")
    try:
        n = 0
        while limit is None or n < limit:
            ok, frame = cap.read()
            if not ok:
                break
            n += 1
            yield letterbox(frame)
    finally:
        cap.release()


def pin_to_one_core() -> str:
    """Pin this process to one core (the last one). Returns what was done, for the report."""
    if hasattr(os, "sched_setaffinity"):          # Linux
        cpu = max(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return f"cpu {cpu}"
    try:                                          # Windows, some BSDs
        import psutil
        p = psutil.Process()
        cpu = max(p.cpu_affinity())
        p.cpu_affinity([cpu])
        return f"cpu {cpu}"
    except (ImportError, AttributeError, OSError):
        return "not pinned (no affinity API on this platform)"


def time_per_frame(process: Callable[[np.ndarray, int], bool], frames: Iterator[np.ndarray]) -> dict:
    """Time ``process(image, t_capture_ns) -> face_found`` per frame; medians, not means, are the figure."""
    times_ms, faces = [], 0
    for i, image in enumerate(frames):
        t0 = time.perf_counter_ns()
        face = process(image, time.monotonic_ns())
        dt = (time.perf_counter_ns() - t0) / 1e6
        if i >= WARMUP_FRAMES:
            times_ms.append(dt)
            faces += bool(face)
    if not times_ms:
        raise RuntimeError("the clip has too few frames to time")
    return {**summarize(times_ms), "face_frames": faces, "times_ms": [round(t, 4) for t in times_ms]}


def summarize(times_ms: list[float]) -> dict:
    t = np.asarray(times_ms)
    return {"frames": len(t),
            "ms": {"p50": float(np.median(t)), "p90": float(np.percentile(t, 90)),
                   "p99": float(np.percentile(t, 99)), "mean": float(t.mean())},
            "fps": float(1000.0 / np.median(t))}


# --- the pipelines --------------------------------------------------------------------------

def facemocap_pipeline(model_path: str | None = None) -> tuple[Callable[[np.ndarray, int], bool], str, Callable]:
    from facemocap import __version__
    from facemocap.server.pipeline import Pipeline, PipelineOptions

    pipeline = Pipeline(PipelineOptions(model_path=model_path, threads=1))
    stages: dict[str, list[float]] = {}

    def process(image: np.ndarray, t_ns: int) -> bool:
        frame = pipeline.process(image, t_ns)
        for name, ms in frame.timings_ms.items():
            stages.setdefault(name, []).append(ms)
        return frame.face

    def details() -> dict:   # what was measured: the model, degraded or not, and each stage
        model = pipeline.model.info.describe() if pipeline.model is not None else None
        return {"model": model, "degraded": pipeline.degraded_reason,
                "stages_ms_p50": {k: float(np.median(v[WARMUP_FRAMES:] or v)) for k, v in stages.items()},
                "counters": dict(pipeline.counters)}

    return process, f"facemocap {__version__}", details


# The seed's 3D model points (mm) for landmarks 30, 8, 36, 45, 1, 15 (shared notes: openvhead-bridge).
SEED_PNP_INDICES = [30, 8, 36, 45, 1, 15]
SEED_MODEL_POINTS = np.array([(0, 0, 0), (0, -330, -65), (-225, 170, -135), (225, 170, -135),
                              (-349, 85, -300), (349, 85, -300)], np.float64)


def dlib_seed_pipeline(model_path: str | None = None) -> tuple[Callable[[np.ndarray, int], bool], str, Callable]:
    """The seed's tracker: dlib HOG on CLAHE gray every frame, 68-point model, Kalman (F=H=I, Q=1,
    R=10) + 5-frame mean for the pose points, six-point PnP (its DLS is EPnP), OpenVHead features."""
    import dlib
    import face_recognition_models

    detector = dlib.get_frontal_face_detector()
    predictor = dlib.shape_predictor(face_recognition_models.pose_predictor_model_location())
    clahe = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8))
    state = {"x": None, "p": None, "history": []}

    def kalman(z: np.ndarray) -> np.ndarray:
        if state["x"] is None:
            state["x"], state["p"] = z.copy(), np.ones_like(z)
        p = state["p"] + 1.0                      # predict, Q = 1
        k = p / (p + 10.0)                        # R = 10
        state["x"] = state["x"] + k * (z - state["x"])
        state["p"] = (1.0 - k) * p
        state["history"] = (state["history"] + [state["x"]])[-5:]
        return np.mean(state["history"], axis=0)

    def process(image: np.ndarray, t_ns: int) -> bool:
        gray = clahe.apply(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
        rects = detector(gray, 0)
        if not rects:
            return False
        rect = max(rects, key=lambda r: r.width() * r.height())
        shape = predictor(gray, rect)
        raw = np.array([(p.x, p.y) for p in shape.parts()], np.float64)
        smooth = kalman(raw)
        h, w = gray.shape
        camera = np.array([[w, 0, w / 2], [0, w, h / 2], [0, 0, 1]], np.float64)
        cv2.solvePnP(SEED_MODEL_POINTS, smooth[SEED_PNP_INDICES], camera, None, flags=cv2.SOLVEPNP_EPNP)
        d = lambda a, b: float(np.linalg.norm(raw[a] - raw[b]))  # noqa: E731
        d_ref = (d(27, 8) + d(0, 16)) / 2
        _ = (6 * ((d(37, 41) + d(38, 40)) / (2 * d_ref) - 0.02), 6 * ((d(43, 47) + d(44, 46)) / (2 * d_ref) - 0.02),
             1.27 * (d(51, 57) / d_ref - 0.13) + 0.02, d(60, 64) / d_ref)
        return True

    return process, f"dlib {dlib.__version__}", dict


def mediapipe_facemesh_pipeline(model_path: str | None = None) -> tuple[Callable[[np.ndarray, int], bool], str, Callable]:
    """MediaPipe's legacy face mesh (468 points, tracking mode), as a video app would use it."""
    import mediapipe as mp

    mesh = mp.solutions.face_mesh.FaceMesh(static_image_mode=False, max_num_faces=1,
                                           refine_landmarks=False)

    def process(image: np.ndarray, t_ns: int) -> bool:
        return mesh.process(cv2.cvtColor(image, cv2.COLOR_BGR2RGB)).multi_face_landmarks is not None

    return process, f"mediapipe {mp.__version__}", dict


PIPELINES = {"facemocap": facemocap_pipeline, "dlib-seed": dlib_seed_pipeline,
             "mediapipe-facemesh": mediapipe_facemesh_pipeline}
PEERS = ["dlib-seed", "mediapipe-facemesh"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pipeline", choices=sorted(PIPELINES), required=True)
    ap.add_argument("--video", required=True)
    ap.add_argument("--frames", type=int, default=None, help="at most this many frames")
    ap.add_argument("--model", default=None, help="facemocap only: landmark model (default: the packaged one)")
    args = ap.parse_args(argv)
    result = {"pipeline": args.pipeline, "video": args.video, "size": list(SIZE)}
    try:
        result["pinned"] = pin_to_one_core()
        process, result["version"], details = PIPELINES[args.pipeline](args.model)
        result.update(time_per_frame(process, clip_frames(args.video, args.frames)))
        result.update(details())
        result["available"] = True
    except ImportError as e:
        result.update(available=False, reason=f"not installed: {e}")
    except Exception as e:  # reported in the bench's table, never a traceback there
        result.update(available=False, reason=f"{type(e).__name__}: {e}")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
