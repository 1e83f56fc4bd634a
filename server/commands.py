"""Subcommands of the capture part: serve, demo, process, landmarks (see facemocap.cli)."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time
from pathlib import Path
from typing import Any

from facemocap.protocol import DEFAULT_PORT

log = logging.getLogger(__name__)

# Keys a --config file (JSON, or TOML by suffix) may set; command-line flags override them.
CONFIG_KEYS = {"source", "host", "port", "token", "allow_remote", "model", "threads", "filter", "filter_params",
               "size", "fps", "pace", "loop", "preview_fps", "track_threshold"}


def register(sub) -> None:
    p = sub.add_parser("serve", help="run the capture daemon", description=
                       "Capture from a camera, file or the synthetic face and serve frames (docs/capture.md).")
    _pipeline_args(p)
    _server_args(p)
    p.add_argument("--config", metavar="FILE", help="JSON or TOML file with defaults for these options")
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser("demo", help="the daemon on the synthetic face with a live terminal view")
    _pipeline_args(p, source=False)
    p.add_argument("--port", type=int, default=0, help="port (default: any free one)")
    p.add_argument("--seconds", type=float, default=None, help="stop after this long (default: Ctrl-C)")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("process", help="run the pipeline over a video, one JSON line per frame",
                       description="Offline, as fast as possible. Output format: docs/capture.md.")
    p.add_argument("video", help="video file (or a source spec such as images:DIR)")
    p.add_argument("--out", required=True, metavar="FILE.jsonl", help="output file ('-' for stdout)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    _pipeline_args(p, source=False)
    p.set_defaults(func=cmd_process)

    p = sub.add_parser("landmarks", help="68 landmarks for still photos, one JSON line per image")
    p.add_argument("images", nargs="+", metavar="IMAGE")
    p.add_argument("--box", metavar="x0,y0,x1,y1", help="the face's box (the tight box of its 68 points) "
                   "instead of detecting it; applies to every image")
    p.add_argument("--json", action="store_true", help="JSON lines (the only output format; accepted for clarity)")
    p.add_argument("--model", help="ONNX model (default: the packaged one)")
    p.set_defaults(func=cmd_landmarks)


def _pipeline_args(p: argparse.ArgumentParser, source: bool = True) -> None:
    if source:
        p.add_argument("--source", help="camera:N | video:PATH | URL | images:DIR | recording:FILE | synthetic "
                       "(default: synthetic)")
        p.add_argument("--size", help="camera size WxH, e.g. 640x480")
        p.add_argument("--fps", type=float, help="camera rate request / images playback rate")
        p.add_argument("--no-pace", dest="pace", action="store_false", default=None,
                       help="read files as fast as possible instead of at their frame rate")
        p.add_argument("--loop", action="store_true", default=None, help="restart files at the end")
    p.add_argument("--model", help="ONNX landmark model (default: the packaged one)")
    p.add_argument("--threads", type=int, help="onnxruntime threads (default 1)")
    p.add_argument("--filter", choices=["one_euro", "kalman", "none"], help="landmark filter (default one_euro)")


def _server_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--host", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, help=f"port (default {DEFAULT_PORT})")
    p.add_argument("--token", help="shared secret clients must present (required with --allow-remote)")
    p.add_argument("--allow-remote", action="store_true", default=None, help="allow binding a non-loopback address")
    p.add_argument("--preview-fps", type=float, help="preview JPEG rate while a client asks (default 10)")


def load_config(path: str) -> dict[str, Any]:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise SystemExit(f"--config {path}: {e.strerror or e}")
    try:
        if p.suffix.lower() == ".toml":
            import tomllib
            data = tomllib.loads(text)
        else:
            data = json.loads(text)
    except ValueError as e:
        raise SystemExit(f"--config {path}: not valid {'TOML' if p.suffix.lower() == '.toml' else 'JSON'}: {e}")
    if not isinstance(data, dict):
        raise SystemExit(f"--config {path}: must be a map of options")
    unknown = sorted(set(data) - CONFIG_KEYS)
    if unknown:
        raise SystemExit(f"--config {path}: unknown keys {unknown}; known: {sorted(CONFIG_KEYS)}")
    return data


def _settings(args: argparse.Namespace) -> dict[str, Any]:
    """Config file values overridden by the flags given on the command line."""
    settings = load_config(args.config) if getattr(args, "config", None) else {}
    for key in CONFIG_KEYS:
        value = getattr(args, key, None)
        if value is not None:
            settings[key] = value
    return settings


def _parse_size(value) -> tuple[int, int] | None:
    if value is None:
        return None
    if isinstance(value, (list, tuple)) and len(value) == 2:
        return int(value[0]), int(value[1])
    try:
        w, h = str(value).lower().split("x")
        return int(w), int(h)
    except ValueError:
        raise SystemExit(f"size must be WxH, e.g. 640x480, not {value!r}") from None


def _pipeline_options(s: dict[str, Any]):
    from facemocap.server.pipeline import PipelineOptions
    o = PipelineOptions(model_path=s.get("model"), threads=int(s.get("threads", 1)))
    if "filter" in s:
        o.filter = s["filter"]
    if "filter_params" in s:
        o.filter_params = dict(s["filter_params"])
    if "track_threshold" in s:
        o.track_threshold = float(s["track_threshold"])
    return o


def daemon_options(s: dict[str, Any]):
    from facemocap.server.daemon import DaemonOptions
    from facemocap.server.sources import SourceOptions
    return DaemonOptions(
        source=s.get("source"),
        source_options=SourceOptions(size=_parse_size(s.get("size")), fps=s.get("fps"),
                                     pace=bool(s.get("pace", True)), loop=bool(s.get("loop", False))),
        host=s.get("host", "127.0.0.1"), port=int(s.get("port", DEFAULT_PORT)), token=s.get("token"),
        allow_remote=bool(s.get("allow_remote", False)), pipeline=_pipeline_options(s),
        preview_fps=float(s.get("preview_fps", 10.0)))


def cmd_serve(args: argparse.Namespace) -> int:
    from facemocap.server.daemon import Daemon
    try:
        daemon = Daemon(daemon_options(_settings(args)))
    except ValueError as e:                  # a bad source spec, or refusing a remote bind
        print(f"facemocap serve: {e}", file=sys.stderr)
        return 2
    try:
        return daemon.run_until_signalled()
    except OSError as e:                     # cannot listen (port in use, ...)
        print(f"facemocap serve: {e}", file=sys.stderr)
        return 1


def cmd_demo(args: argparse.Namespace) -> int:
    from facemocap.server.daemon import Daemon
    s = _settings(args)
    s.update(source="synthetic", port=args.port)
    daemon = Daemon(daemon_options(s)).start()
    try:
        try:
            from facemocap.client.terminal_view import run as terminal_view
        except ImportError:
            terminal_view = None
        if args.seconds is not None:
            threading.Timer(args.seconds, lambda: __import__("_thread").interrupt_main()).start()
        if terminal_view is not None:
            return int(terminal_view("127.0.0.1", daemon.port) or 0)
        return _plain_lines(daemon.port)
    except KeyboardInterrupt:
        return 0
    finally:
        daemon.stop()


def _plain_lines(port: int) -> int:
    """A minimal subscriber (used only if the terminal view is unavailable): one line per second."""
    from facemocap.client import Client
    with Client("127.0.0.1", port) as client:
        last = 0.0
        for frame in client.subscribe(policy="latest"):
            if time.monotonic() - last >= 1.0:
                last = time.monotonic()
                pose = "-" if frame.pose is None else " ".join(f"{v:+.0f}" for v in frame.pose.euler_deg)
                print(f"frame {frame.frame_id} face={frame.face} ypr={pose} "
                      f"jawOpen={frame.features.get('jawOpen', float('nan')):.2f}", flush=True)
    return 0


# --- process ---------------------------------------------------------------------------------------

def frame_record(frame) -> dict[str, Any]:
    """One line of ``facemocap process`` output (the stable format of docs/capture.md)."""
    rec: dict[str, Any] = {"frame": int(frame.frame_id), "t": round(frame.t_capture_ns / 1e9, 6),
                           "face": bool(frame.face)}
    rec["points"] = None if frame.landmarks is None else [[round(float(x), 2), round(float(y), 2)]
                                                          for x, y in frame.landmarks]
    if frame.pose is None:
        rec["pose"] = None
    else:
        rec["pose"] = {"quaternion": [round(float(v), 6) for v in frame.pose.quaternion],
                       "euler_deg": [round(float(v), 3) for v in frame.pose.euler_deg],
                       "translation": [round(float(v), 3) for v in frame.pose.translation],
                       "reprojection_error": round(float(frame.pose.reprojection_error), 3)}
    rec["features"] = {k: round(float(v), 5) for k, v in frame.features.items()}
    rec["events"] = list(frame.events)
    rec["box"] = None if frame.box is None else [round(float(v), 2) for v in frame.box]
    rec["face_confidence"] = None if frame.face_confidence is None else round(float(frame.face_confidence), 4)
    return rec


def _progress(done: int, total: int | None, started: float) -> None:
    rate = done / max(time.monotonic() - started, 1e-9)
    if total:
        filled = int(30 * done / total)
        bar = "#" * filled + "-" * (30 - filled)
        sys.stderr.write(f"\r[{bar}] {done}/{total} frames, {rate:.0f} fps")
    else:
        sys.stderr.write(f"\r{done} frames, {rate:.0f} fps")
    sys.stderr.flush()


def cmd_process(args: argparse.Namespace) -> int:
    from facemocap.server.pipeline import Pipeline
    from facemocap.server.sources import SourceError, SourceOptions, VideoSource, parse_source
    spec = args.video
    options = SourceOptions(pace=False, loop=False)
    try:
        source = VideoSource(spec, options) if Path(spec).is_file() else parse_source(spec, options)
        source.open()
    except (ValueError, SourceError) as e:     # not a source spec / not readable
        print(f"facemocap process: {e}", file=sys.stderr)
        return 1
    pipeline = Pipeline(_pipeline_options(_settings(args)))
    if pipeline.degraded_reason:
        print(f"facemocap process: warning: {pipeline.degraded_reason}", file=sys.stderr)
    total = getattr(source, "frames", None)
    out = sys.stdout if args.out == "-" else open(args.out, "w", encoding="utf-8")
    started, done, faces = time.monotonic(), 0, 0
    fps = source.fps or 30.0
    try:
        while True:
            try:
                captured = source.read()
            except SourceError as e:
                print(f"\nfacemocap process: {e}", file=sys.stderr)
                return 1
            if captured is None:
                break
            # Offline: time is the frame's position in the file, so filters behave as they would live.
            frame = pipeline.process(captured.image, int(captured.index * 1e9 / fps), captured.ground_truth)
            out.write(json.dumps(frame_record(frame), separators=(",", ":")) + "\n")
            done += 1
            faces += frame.face
            if not args.no_progress and (done % 10 == 0 or done == total):
                _progress(done, total, started)
    finally:
        source.close()
        if out is not sys.stdout:
            out.close()
    if not args.no_progress:
        sys.stderr.write("\n")
    print(f"{done} frames, face on {faces} ({100.0 * faces / max(done, 1):.1f}%), "
          f"{done / max(time.monotonic() - started, 1e-9):.1f} fps", file=sys.stderr)
    return 0


# --- landmarks -------------------------------------------------------------------------------------

def _parse_box(text: str | None):
    if text is None:
        return None
    try:
        box = tuple(float(v) for v in text.split(","))
    except ValueError:
        box = ()
    if len(box) != 4 or not (box[2] > box[0] and box[3] > box[1]):
        raise SystemExit(f"--box must be x0,y0,x1,y1 with x1 > x0 and y1 > y0, not {text!r}")
    return box


def cmd_landmarks(args: argparse.Namespace) -> int:
    import cv2

    from facemocap.server.detect import CascadeDetector
    from facemocap.server.landmarks import LandmarkModel, ModelUnavailable
    from facemocap.server.pipeline import landmarks_for_image
    box = _parse_box(args.box)
    try:
        model = LandmarkModel.load(args.model)
    except ModelUnavailable as e:
        print(f"facemocap landmarks: {e.reason}", file=sys.stderr)
        return 1
    detector = CascadeDetector()
    failures = 0
    for path in args.images:
        image = cv2.imread(path, cv2.IMREAD_COLOR)
        rec: dict[str, Any] = {"image": path, "points": None, "box": None}
        if image is None:
            rec["error"] = "cannot read the image"
            failures += 1
        else:
            r = landmarks_for_image(image, box=box, model=model, detector=detector)
            if r.points is not None:
                rec["points"] = [[round(float(x), 2), round(float(y), 2)] for x, y in r.points]
                rec["box"] = [round(float(v), 2) for v in r.box]
                rec["face_confidence"] = round(float(r.face_confidence), 4)
        print(json.dumps(rec, separators=(",", ":")), flush=True)
    return 1 if failures == len(args.images) else 0
