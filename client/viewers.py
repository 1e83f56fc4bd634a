"""Subcommands ``view``, ``render``, ``record`` and ``export`` (see facemocap.cli.COMMAND_MODULES).

* ``facemocap view [--web [PORT]]``: live terminal dashboard, or a live page on localhost.
* ``facemocap render VIDEO --out annotated.mp4 [--sheet sheet.png]``: a video with the results drawn.
* ``facemocap record --out take.fmcap``: a lossless subscription to disk (docs/recording.md).
* ``facemocap export take.fmcap --format csv|livelinkface|jsonl``.
"""

from __future__ import annotations

import signal
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from facemocap.client.commands import _connection_args
from facemocap.protocol.frame import Frame

EXIT_UNREACHABLE = 3   # as the client library's commands


def register(sub) -> None:
    p = sub.add_parser("view", help="live view of the stream: a terminal dashboard, or a web page with --web")
    _connection_args(p)
    p.add_argument("--web", nargs="?", type=int, const=-1, default=None, metavar="PORT",
                   help="serve a live page on http://127.0.0.1:PORT/ instead (default port 8047)")
    p.add_argument("--plain", action="store_true", help="plain lines, no redraw (automatic when not a terminal)")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("render", help="draw landmarks, pose axes and feature bars on a video")
    p.add_argument("video", help="input video file")
    p.add_argument("--out", required=True, help="annotated video to write (.mp4)")
    p.add_argument("--sheet", default=None, help="also write a contact sheet PNG of evenly spaced frames")
    p.add_argument("--sheet-frames", type=int, default=12, help="frames on the contact sheet (default 12)")
    p.add_argument("--no-bars", action="store_true", help="do not draw the feature bars")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("record", help="record every frame of the stream to a .fmcap file")
    _connection_args(p)
    p.add_argument("--out", required=True, help="recording to write, e.g. take.fmcap")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--frames", type=int, default=None, help="stop after this many frames")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists (default: refuse)")
    p.add_argument("--queue-size", type=int, default=None,
                   help="frames the daemon may hold for us before it ends the stream (daemon default)")
    p.set_defaults(func=cmd_record)

    p = sub.add_parser("export", help="convert a .fmcap recording to CSV, Live Link Face CSV or JSONL")
    p.add_argument("recording", help="a .fmcap file")
    p.add_argument("--format", choices=("csv", "livelinkface", "jsonl"), default="csv")
    p.add_argument("--out", default=None,
                   help="file to write, '-' for stdout (default: beside the recording, e.g. take.csv)")
    p.set_defaults(func=cmd_export)


# ---- view ----------------------------------------------------------------------------------------

def cmd_view(args) -> int:
    if args.web is not None:
        from facemocap.client.web_view import DEFAULT_WEB_PORT, run as run_web
        return run_web(args.host, args.port, args.token,
                       web_port=DEFAULT_WEB_PORT if args.web == -1 else args.web)
    from facemocap.client.terminal_view import run as run_terminal
    return run_terminal(args.host, args.port, args.token, plain=True if args.plain else None)


# ---- record --------------------------------------------------------------------------------------

@dataclass
class RecordSummary:
    path: Path
    frames: int = 0
    first_id: int | None = None
    last_id: int | None = None
    gaps: int = 0                    # frame ids missing between recorded ones (the daemon skipped them)
    duration_s: float = 0.0          # capture time from first to last frame
    bytes: int = 0
    stopped_by: str = "end of stream"
    error: Exception | None = None   # the RpcError that ended the stream, if one did

    def text(self) -> str:
        fps = (self.frames - 1) / self.duration_s if self.duration_s > 0 else 0.0
        ids = f"frames #{self.first_id}–#{self.last_id}" if self.frames else "no frames"
        return (f"recorded {self.frames} frames, {self.duration_s:.2f} s ({fps:.1f} fps), {ids}, "
                f"{self.gaps} missing ids, {self.bytes / 1024:.0f} KiB → {self.path} ({self.stopped_by})")


def record(host: str, port: int, out: str | Path, *, token: str | None = None, timeout: float = 5.0,
           duration_s: float | None = None, max_frames: int | None = None, queue_size: int | None = None,
           on_frame: Callable[[Frame], None] | None = None) -> RecordSummary:
    """Record the daemon's stream losslessly ("queue" policy) until the limits, Ctrl-C or its end.

    Raises ``RpcError`` if the daemon cannot be reached. A stream the daemon ends with an error
    (RESOURCE_EXHAUSTED when we fell behind, UNAVAILABLE when it went away) ends the recording:
    the file is closed cleanly and ``summary.error`` says why."""
    from facemocap.client import Client
    from facemocap.protocol.status import RpcError
    from facemocap.protocol.recording import RecordingHeader, RecordingWriter

    summary = RecordSummary(Path(out))
    with Client(host, port, token=token, timeout=timeout) as client:
        described = client.describe()
        clock = client.welcome.clock if client.welcome is not None else {}
        header = RecordingHeader(
            feature_names=described["frame"]["feature_names"], stage_names=described["frame"]["stage_names"],
            clock_monotonic_ns=clock.get("monotonic_ns"), clock_unix_ns=clock.get("wall_ns"),
            source={"host": host, "port": port, "server": described.get("server"), "info": _info(client)})
        writer = RecordingWriter(out, header)
        t_start = time.monotonic()
        try:
            for frame in client.subscribe(policy="queue", queue_size=queue_size):
                writer.write(frame)
                if summary.last_id is not None and frame.frame_id > summary.last_id + 1:
                    summary.gaps += frame.frame_id - summary.last_id - 1
                summary.first_id = frame.frame_id if summary.first_id is None else summary.first_id
                summary.last_id = frame.frame_id
                summary.frames += 1
                if on_frame is not None:
                    on_frame(frame)
                if max_frames is not None and summary.frames >= max_frames:
                    summary.stopped_by = f"{max_frames} frames"
                    break
                if duration_s is not None and time.monotonic() - t_start >= duration_s:
                    summary.stopped_by = f"{duration_s:g} s"
                    break
        except KeyboardInterrupt:
            summary.stopped_by = "interrupted"
        except RpcError as e:
            summary.stopped_by, summary.error = f"stream ended: {e.name}", e
        finally:
            writer.close(stopped_by=summary.stopped_by)
            if writer.first_t_ns is not None:
                summary.duration_s = (writer.last_t_ns - writer.first_t_ns) / 1e9
            summary.bytes = Path(out).stat().st_size
    return summary


def _info(client) -> dict:
    try:
        info = client.info()
    except Exception:  # noqa: BLE001 - provenance only; never stop a recording for it
        return {}
    info.pop("transport", None)   # connection counters say nothing about the take
    return info


def cmd_record(args) -> int:
    from facemocap.protocol.status import RpcError, StatusCode
    from rich.console import Console

    if Path(args.out).exists() and not args.overwrite:
        print(f"facemocap record: {args.out} exists; pass --overwrite to replace it", file=sys.stderr)
        return 1
    console = Console(stderr=True)
    # SIGTERM (a service manager, `kill`) closes the file cleanly like Ctrl-C does.
    previous = signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)
    shown = [0.0]

    def progress(frame: Frame) -> None:
        now = time.monotonic()
        if console.is_terminal and now - shown[0] > 0.25:
            shown[0] = now
            console.print(f"recording… frame #{frame.frame_id}", end="\r", highlight=False)

    try:
        summary = record(args.host, args.port, args.out, token=args.token, timeout=args.timeout,
                         duration_s=args.duration, max_frames=args.frames, queue_size=args.queue_size,
                         on_frame=progress)
    except RpcError as e:
        print(f"facemocap record: {args.host}:{args.port}: {e}", file=sys.stderr)
        return EXIT_UNREACHABLE if e.code in (StatusCode.UNAVAILABLE, StatusCode.DEADLINE_EXCEEDED,
                                              StatusCode.UNAUTHENTICATED) else 1
    except OSError as e:
        print(f"facemocap record: cannot write {args.out}: {e}", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(summary.text(), file=sys.stderr)
    e = summary.error
    if e is not None and e.code != StatusCode.UNAVAILABLE:   # UNAVAILABLE: the daemon stopped; take kept
        why = ("the recorder fell behind and the daemon ended the lossless stream rather than drop frames"
               if e.code == StatusCode.RESOURCE_EXHAUSTED else "the stream ended with an error")
        print(f"facemocap record: {why} ({e}); {args.out} holds every frame up to that point",
              file=sys.stderr)
        return 1
    return 0


def _raise_keyboard_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


# ---- export --------------------------------------------------------------------------------------

EXPORT_SUFFIX = {"csv": ".csv", "livelinkface": ".livelinkface.csv", "jsonl": ".jsonl"}


def cmd_export(args) -> int:
    from facemocap.client.export import export
    from facemocap.protocol.recording import RecordingError, RecordingTruncatedWarning, open_recording

    out_path = args.out or str(Path(args.recording).with_suffix(EXPORT_SUFFIX[args.format]))
    if out_path != "-" and Path(out_path).resolve() == Path(args.recording).resolve():
        print(f"facemocap export: {out_path} is the recording itself; pass --out", file=sys.stderr)
        return 1
    try:
        rec = open_recording(args.recording)
    except (RecordingError, OSError) as e:
        print(f"facemocap export: {e}", file=sys.stderr)
        return 1
    with rec, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RecordingTruncatedWarning)
        try:
            out = sys.stdout if out_path == "-" else open(out_path, "w", newline="", encoding="utf-8")
        except OSError as e:
            print(f"facemocap export: cannot write {out_path}: {e}", file=sys.stderr)
            return 1
        try:
            result = export(rec.header, rec, out, args.format)
        except RecordingError as e:
            print(f"facemocap export: {e}", file=sys.stderr)
            return 1
        finally:
            if out is not sys.stdout:
                out.close()
    for w in caught:
        print(f"facemocap export: warning: {w.message}", file=sys.stderr)
    where = "stdout" if out_path == "-" else out_path
    print(f"exported {result.frames} frames as {args.format} ({result.rows} rows) → {where}", file=sys.stderr)
    return 0


# ---- render --------------------------------------------------------------------------------------

@dataclass
class RenderSummary:
    frames: int = 0
    faces: int = 0
    fps: float = 0.0
    sheet: Path | None = None
    sheet_frames: list[int] = field(default_factory=list)


def _default_processor() -> Callable[[np.ndarray, int], Frame]:
    from facemocap.server.pipeline import Pipeline   # the capture engineer's offline pipeline
    return Pipeline().process


def render_video(video: str | Path, out: str | Path, *, sheet: str | Path | None = None,
                 sheet_frames: int = 12, process: Callable[[np.ndarray, int], Frame] | None = None,
                 bars: bool = True, progress: bool = True) -> RenderSummary:
    """Run every frame of ``video`` through ``process`` (default: the product's pipeline), draw
    the result, write ``out`` (mp4v) and optionally a contact sheet of evenly spaced frames."""
    import cv2
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from facemocap.client.overlay import OverlayOptions, contact_sheet, draw_overlay

    if Path(out).resolve() == Path(video).resolve():
        raise ValueError(f"--out {out!s} is the input video itself")
    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise ValueError(f"cannot open video {video!s} (missing, or a format OpenCV cannot read)")
    fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
    total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) or None
    width, height = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    if not writer.isOpened():
        cap.release()
        raise ValueError(f"cannot write video {out!s}")
    process = process or _default_processor()
    options = OverlayOptions(feature_bars=bars)
    summary = RenderSummary(fps=fps)
    # contact sheet picks: evenly spaced when the length is known, else every k-th (k doubling)
    wanted = set(np.linspace(0, total - 1, min(sheet_frames, total)).round().astype(int)) if total else None
    picks: list[tuple[int, np.ndarray]] = []
    stride = 1
    bar = Progress(TextColumn("rendering"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                   console=Console(stderr=True), disable=not progress)
    try:
        with bar:
            task = bar.add_task("render", total=total)
            i = 0
            while True:
                ok, image = cap.read()
                if not ok:
                    break
                frame = process(image, int(round(i * 1e9 / fps)))
                draw_overlay(image, frame, options)
                writer.write(image)
                summary.frames += 1
                summary.faces += bool(frame.face)
                if sheet is not None:
                    if wanted is not None:
                        if i in wanted:
                            picks.append((i, image.copy()))
                    elif i % stride == 0:
                        picks.append((i, image.copy()))
                        if len(picks) >= 2 * sheet_frames:
                            stride *= 2
                            picks = [p for p in picks if p[0] % stride == 0]
                bar.advance(task)
                i += 1
    finally:
        cap.release()
        writer.release()
    if sheet is not None and picks:
        if len(picks) > sheet_frames:
            keep = np.linspace(0, len(picks) - 1, sheet_frames).round().astype(int)
            picks = [picks[k] for k in keep]
        cols = 4 if len(picks) > 4 else len(picks)
        if not cv2.imwrite(str(sheet), contact_sheet([p[1] for p in picks], columns=cols)):
            raise ValueError(f"cannot write contact sheet {sheet!s}")
        summary.sheet, summary.sheet_frames = Path(sheet), [p[0] for p in picks]
    return summary


def cmd_render(args) -> int:
    try:
        summary = render_video(args.video, args.out, sheet=args.sheet, sheet_frames=args.sheet_frames,
                               bars=not args.no_bars, progress=sys.stderr.isatty())
    except ValueError as e:
        print(f"facemocap render: {e}", file=sys.stderr)
        return 1
    except (ImportError, FileNotFoundError) as e:   # pipeline or model missing
        print(f"facemocap render: the tracking pipeline is not available: {e}", file=sys.stderr)
        return 1
    msg = f"rendered {summary.frames} frames ({summary.faces} with a face) → {args.out}"
    if summary.sheet is not None:
        msg += f"; contact sheet of frames {summary.sheet_frames} → {summary.sheet}"
    print(msg, file=sys.stderr)
    return 0
