"""``facemocap export take.fmcap --format csv|livelinkface|jsonl``: recordings to files other tools read.

* ``csv``: one row per frame: ids, times, face, pose (Euler degrees, quaternion w-first,
  translation mm), then every feature by the names in the recording's header, then events.
* ``livelinkface``: the layout Epic's Live Link Face app records (``Timecode,BlendShapeCount,
  EyeBlinkLeft,…,HeadYaw,HeadPitch,HeadRoll,…``), values keyed by ARKit name, so takes import
  into tools that read those files. Only frames with a face are written.
* ``jsonl``: one JSON object per frame, the same object as ``facemocap subscribe --json``.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import TextIO

from facemocap.protocol.frame import Frame
from facemocap.protocol.recording import RecordingHeader

FORMATS = ("csv", "livelinkface", "jsonl")

# The 52 ARKit blendshapes in Live Link Face's column order, then its 9 head/eye rotations.
ARKIT_BLENDSHAPES = (
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft", "eyeSquintLeft",
    "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight", "eyeLookOutRight", "eyeLookUpRight",
    "eyeSquintRight", "eyeWideRight", "jawForward", "jawLeft", "jawRight", "jawOpen", "mouthClose",
    "mouthFunnel", "mouthPucker", "mouthLeft", "mouthRight", "mouthSmileLeft", "mouthSmileRight",
    "mouthFrownLeft", "mouthFrownRight", "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft",
    "mouthStretchRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper",
    "mouthPressLeft", "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft",
    "mouthUpperUpRight", "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft",
    "browOuterUpRight", "cheekPuff", "cheekSquintLeft", "cheekSquintRight", "noseSneerLeft",
    "noseSneerRight", "tongueOut")
LLF_ROTATIONS = ("HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll",
                 "RightEyeYaw", "RightEyePitch", "RightEyeRoll")
LLF_COLUMNS = tuple(n[0].upper() + n[1:] for n in ARKIT_BLENDSHAPES) + LLF_ROTATIONS


@dataclass
class ExportResult:
    frames: int = 0      # frames read
    rows: int = 0        # rows (lines) written


def _num(v: float | None, digits: int = 6) -> str:
    return "" if v is None or not math.isfinite(v) else f"{v:.{digits}g}"


def write_csv(header: RecordingHeader, frames: Iterable[Frame], out: TextIO) -> ExportResult:
    names = header.feature_names
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["frame_id", "t_capture_s", "t_capture_ns", "face", "face_confidence",
                "yaw_deg", "pitch_deg", "roll_deg", "qw", "qx", "qy", "qz", "tx_mm", "ty_mm", "tz_mm",
                "reprojection_error_px", *names, "events"])
    result, t0 = ExportResult(), None
    for f in frames:
        t0 = f.t_capture_ns if t0 is None else t0
        pose = f.pose
        pose_cells = ([_num(v) for v in (*pose.euler_deg, *pose.quaternion, *pose.translation)]
                      + [_num(pose.reprojection_error)]) if pose is not None else [""] * 11
        w.writerow([f.frame_id, f"{(f.t_capture_ns - t0) / 1e9:.6f}", f.t_capture_ns, int(f.face),
                    _num(f.face_confidence), *pose_cells, *(_num(f.features.get(n)) for n in names),
                    " ".join(f.events)])
        result.frames += 1
        result.rows += 1
    return result


def livelinkface_timecode(seconds: float, fps: int) -> str:
    """Live Link Face's ``hh:mm:ss:frame.fraction`` (e.g. ``07:44:57:02.944``)."""
    whole = int(seconds)
    milli_frames = min(round((seconds - whole) * fps * 1000), fps * 1000 - 1)  # stay inside the second
    h, m, s = (whole // 3600) % 24, (whole // 60) % 60, whole % 60
    return f"{h:02d}:{m:02d}:{s:02d}:{milli_frames // 1000:02d}.{milli_frames % 1000:03d}"


def _frame_rate(frames: list[Frame]) -> int:
    """30 or 60: the two rates Live Link Face records at (Unreal's importer infers one of them)."""
    if len(frames) < 2:
        return 30
    span = (frames[-1].t_capture_ns - frames[0].t_capture_ns) / 1e9
    ids = frames[-1].frame_id - frames[0].frame_id
    return 60 if span > 0 and ids / span > 45 else 30


def write_livelinkface(header: RecordingHeader, frames: Iterable[Frame], out: TextIO) -> ExportResult:
    """Frames with a face as Live Link Face CSV rows. Blendshapes the tracker does not produce are 0;
    head rotation is in radians from our yaw/pitch/roll (signs: docs/viewers.md); eye rotations 0.
    Timecodes are the time of day (UTC) of capture when the recording has a clock anchor."""
    frames = list(frames)
    fps = _frame_rate(frames)
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["Timecode", "BlendShapeCount", *LLF_COLUMNS])
    result = ExportResult(frames=len(frames))
    t0 = frames[0].t_capture_ns if frames else 0
    for f in frames:
        if not f.face:
            continue
        unix_ns = header.unix_ns(f.t_capture_ns)
        if unix_ns is not None:
            day = datetime.fromtimestamp(unix_ns / 1e9, timezone.utc)
            seconds = day.hour * 3600 + day.minute * 60 + day.second + day.microsecond / 1e6
        else:
            seconds = (f.t_capture_ns - t0) / 1e9
        shapes = [f.features.get(n, 0.0) for n in ARKIT_BLENDSHAPES]
        yaw, pitch, roll = (math.radians(a) for a in f.pose.euler_deg) if f.pose is not None else (0.0,) * 3
        values = [*shapes, yaw, pitch, roll, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        w.writerow([livelinkface_timecode(seconds, fps), len(LLF_COLUMNS),
                    *(f"{v:.6f}" if math.isfinite(v) else "0" for v in values)])
        result.rows += 1
    return result


def frame_record(frame: Frame) -> dict:
    """A recorded frame as the ``facemocap subscribe --json`` object, minus the receive fields
    (a recording keeps what the daemon published, not when this client got it)."""
    from facemocap.client.commands import frame_json
    stamped = bool(getattr(frame, "t_received_ns", 0))
    if not stamped:
        frame.t_received_ns = frame.t_published_ns   # frame_json needs one; dropped below
    d = frame_json(frame)
    if not stamped:
        del d["t_received_ns"], d["latency_ms"]
    return d


def write_jsonl(header: RecordingHeader, frames: Iterable[Frame], out: TextIO) -> ExportResult:
    result = ExportResult()
    for f in frames:
        out.write(json.dumps(frame_record(f), separators=(",", ":")) + "\n")
        result.frames += 1
        result.rows += 1
    return result


WRITERS = {"csv": write_csv, "livelinkface": write_livelinkface, "jsonl": write_jsonl}


def export(header: RecordingHeader, frames: Iterable[Frame], out: TextIO, fmt: str) -> ExportResult:
    if fmt not in WRITERS:
        raise ValueError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
    return WRITERS[fmt](header, frames, out)
