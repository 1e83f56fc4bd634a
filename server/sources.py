"""Frame sources: ``camera:N``, ``video:PATH`` (or a URL OpenCV can open), ``images:DIR``,
``recording:FILE`` and ``synthetic`` (an animated rendered face with ground truth, the default).

A source yields ``Captured`` items until it ends. ``read()`` raises ``SourceError`` when the device
or file fails; the daemon reports that through health and reopens the source where that makes sense
(``retry`` tells it so). Paced sources sleep until each frame is due, so a file plays at its own rate.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from facemocap.protocol.frame import Frame

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm"}
MAX_SIDE = 8192   # refuse frames larger than this on a side (memory), before processing them


class SourceError(RuntimeError):
    """The source cannot deliver frames now (reason in the message)."""


@dataclass
class Captured:
    image: np.ndarray | None               # BGR uint8, or None for a recorded frame
    t_capture_ns: int                      # time.monotonic_ns() when the frame was taken
    index: int = 0                         # frame number within the source
    ground_truth: dict[str, Any] | None = None
    frame: Frame | None = None             # a recording's already-processed frame (republished as is)


@dataclass
class SourceOptions:
    size: tuple[int, int] | None = None    # camera: requested (width, height)
    fps: float | None = None               # camera: requested rate; images: playback rate
    pace: bool = True                      # files: play at the file's rate (False: as fast as possible)
    loop: bool = False                     # files: start again at the end
    seed: int = 0                          # synthetic


class _Pacer:
    """Sleeps so that frame i is delivered at start + i / fps (no drift; late frames are not delayed).

    A source more than a frame behind (a slow render, a stall, a suspended process) starts the
    schedule again from now instead of racing to catch up: a burst of frames at full speed is what a
    camera never sends, and latest-wins subscribers would drop all but the last of it. (Before, only a
    lag over a second did: the synthetic face's first loop, rendered at ~11 fps, ended in a burst.)
    """

    def __init__(self, fps: float | None, enabled: bool):
        self.period = 1.0 / fps if (enabled and fps and fps > 0) else 0.0
        self.start = None
        self.count = 0

    def wait(self) -> None:
        if not self.period:
            return
        now = time.monotonic()
        if self.start is None:
            self.start = now
        due = self.start + self.count * self.period
        if due > now:
            time.sleep(due - now)
        elif now - due > self.period:
            self.start, self.count = now, 0
        self.count += 1

    def restart(self) -> None:
        self.start, self.count = None, 0


class Source:
    """Base: ``open()``, iterate ``read()`` until it returns None (the end), ``close()``."""

    kind = "source"
    retry = False             # worth reopening after a SourceError (cameras, streams)
    fps: float | None = None

    def open(self) -> None: ...

    def read(self) -> Captured | None:
        raise NotImplementedError

    def close(self) -> None: ...

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "fps": self.fps}

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc):
        self.close()


def _check_image(image: np.ndarray | None, what: str) -> np.ndarray:
    if image is None or image.ndim not in (2, 3) or image.size == 0:
        raise SourceError(f"{what}: not an image")
    if max(image.shape[:2]) > MAX_SIDE:
        raise SourceError(f"{what}: {image.shape[1]}x{image.shape[0]} is larger than {MAX_SIDE} px a side")
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    elif image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return image


class CameraSource(Source):
    kind = "camera"
    retry = True

    def __init__(self, index: int, options: SourceOptions):
        self.index, self.options = index, options
        self._cap: cv2.VideoCapture | None = None
        self._count = 0

    def open(self) -> None:
        cap = cv2.VideoCapture(self.index)
        if not cap.isOpened():
            cap.release()
            raise SourceError(f"camera {self.index} cannot be opened (unplugged, busy, or no permission)")
        if self.options.size:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.options.size[0])
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.options.size[1])
        if self.options.fps:
            cap.set(cv2.CAP_PROP_FPS, self.options.fps)
        self.fps = cap.get(cv2.CAP_PROP_FPS) or self.options.fps
        self._cap = cap

    def read(self) -> Captured | None:
        if self._cap is None:
            self.open()
        ok, image = self._cap.read()
        t = time.monotonic_ns()
        if not ok:
            raise SourceError(f"camera {self.index} stopped delivering frames")
        self._count += 1
        return Captured(_check_image(image, f"camera {self.index}"), t, self._count - 1)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "index": self.index, "fps": self.fps,
                "requested_size": self.options.size, "requested_fps": self.options.fps}


class VideoSource(Source):
    """A video file, or a URL OpenCV can open (a URL is retried when it drops; a file just ends)."""

    kind = "video"

    def __init__(self, location: str, options: SourceOptions):
        self.location, self.options = location, options
        self.retry = "://" in location
        self._cap: cv2.VideoCapture | None = None
        self._pacer = _Pacer(None, False)
        self._index = 0
        self.frames: int | None = None

    def open(self) -> None:
        if not self.retry and not Path(self.location).is_file():
            raise SourceError(f"video {self.location}: no such file")
        cap = cv2.VideoCapture(self.location)
        if not cap.isOpened():
            cap.release()
            raise SourceError(f"video {self.location}: OpenCV cannot open it")
        self.fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        self.frames = n if n > 0 else None
        self._cap = cap
        self._pacer = _Pacer(self.fps, self.options.pace)
        self._index = 0

    def read(self) -> Captured | None:
        if self._cap is None:
            self.open()
        ok, image = self._cap.read()
        if not ok:
            if self.options.loop and self._index > 0:
                self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                self._index = 0
                ok, image = self._cap.read()
            if not ok:
                if self.retry:
                    raise SourceError(f"stream {self.location} ended or dropped")
                return None
        self._pacer.wait()
        self._index += 1
        return Captured(_check_image(image, self.location), time.monotonic_ns(), self._index - 1)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "location": self.location, "fps": self.fps, "frames": self.frames,
                "pace": self.options.pace, "loop": self.options.loop}


class ImagesSource(Source):
    """The image files of a folder in name order (unreadable files are skipped with a warning)."""

    kind = "images"

    def __init__(self, folder: str, options: SourceOptions):
        self.folder, self.options = Path(folder), options
        self.fps = options.fps or 30.0
        self._files: list[Path] = []
        self._pos = 0
        self._index = 0
        self._pacer = _Pacer(self.fps, options.pace)
        self.skipped = 0

    def open(self) -> None:
        if not self.folder.is_dir():
            raise SourceError(f"images {self.folder}: not a folder")
        self._files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self._files:
            raise SourceError(f"images {self.folder}: no image files ({', '.join(sorted(IMAGE_SUFFIXES))})")
        self._pos = 0

    def read(self) -> Captured | None:
        if not self._files:
            self.open()
        while True:
            if self._pos >= len(self._files):
                if not self.options.loop:
                    return None
                self._pos = 0
            path = self._files[self._pos]
            self._pos += 1
            image = cv2.imread(str(path), cv2.IMREAD_COLOR)
            try:
                image = _check_image(image, str(path))
            except SourceError as e:
                self.skipped += 1
                log.warning("skipping %s", e)
                if self.skipped >= len(self._files) and self._index == 0:
                    raise SourceError(f"images {self.folder}: none of the files can be read") from None
                continue
            self._pacer.wait()
            self._index += 1
            return Captured(image, time.monotonic_ns(), self._index - 1, ground_truth={"file": path.name})

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "folder": str(self.folder), "files": len(self._files), "fps": self.fps,
                "skipped": self.skipped, "loop": self.options.loop}


class RecordingSource(Source):
    """Replays a ``.fmcap`` recording's frames at their recorded pace (already processed: no pipeline)."""

    kind = "recording"

    def __init__(self, path: str, options: SourceOptions):
        self.path, self.options = path, options
        self._frames = None
        self._first_t: int | None = None
        self._start: int | None = None
        self._index = 0
        self.header = None

    def open(self) -> None:
        from facemocap.protocol.recording import RecordingError, open_recording
        try:
            self._rec = open_recording(self.path)
        except (OSError, RecordingError) as e:
            raise SourceError(f"recording {self.path}: {e}") from None
        self.header = getattr(self._rec, "header", None)
        self._frames = iter(self._rec)
        self._first_t = self._start = None

    def read(self) -> Captured | None:
        if self._frames is None:
            self.open()
        frame = next(self._frames, None)
        if frame is None:
            if not self.options.loop or self._index == 0:
                return None
            self.close()
            self.open()
            frame = next(self._frames, None)
            if frame is None:
                return None
        now = time.monotonic_ns()
        if self._first_t is None:
            self._first_t, self._start = frame.t_capture_ns, now
        if self.options.pace:
            due = self._start + (frame.t_capture_ns - self._first_t)
            if due > now:
                time.sleep((due - now) / 1e9)
        self._index += 1
        return Captured(None, time.monotonic_ns(), self._index - 1, frame.ground_truth, frame=frame)

    def close(self) -> None:
        rec = getattr(self, "_rec", None)
        if rec is not None:
            rec.close()
        self._frames = None

    @property
    def feature_names(self) -> list[str] | None:
        return None if self.header is None else list(self.header.feature_names)

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "path": self.path, "pace": self.options.pace, "loop": self.options.loop}


class SyntheticSource(Source):
    """The animated synthetic face (``facemocap.synth.SyntheticFace``) with its ground truth per frame,
    looping forever, paced at its fps (or as fast as possible). ``prerender()`` renders the loop now."""

    kind = "synthetic"

    def __init__(self, options: SourceOptions, width: int = 640, height: int = 480, **face_options: Any):
        self.options = options
        self.width, self.height = width, height
        self.face_options = face_options     # passed on to SyntheticFace (e.g. loop_seconds)
        self.fps = options.fps or 30.0
        self._face = None
        self._index = 0
        self._pacer = _Pacer(self.fps, options.pace)

    def open(self) -> None:
        try:
            from facemocap.synth import SyntheticFace
        except ImportError as e:
            raise SourceError(f"the synthetic face is not available: {e}") from None
        self._face = SyntheticFace(width=self.width, height=self.height, fps=self.fps, seed=self.options.seed,
                                   **self.face_options)
        # Each frame of the loop is rendered on first use (0.1-0.3 s each), so the first pass plays
        # slowly and shows life at once; from the second pass on, frames come from memory at full rate.
        log.info("synthetic face: rendering its %d-frame loop during the first pass (slower until done)",
                 self._face.frames)

    def prerender(self) -> None:
        if self._face is None:
            self.open()
        self._face.prerender()

    def read(self) -> Captured | None:
        if self._face is None:
            self.open()
        image, truth = self._face.frame(self._index)
        self._pacer.wait()
        self._index += 1
        return Captured(image, time.monotonic_ns(), self._index - 1, ground_truth=_plain(truth))

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "fps": self.fps, "size": [self.width, self.height], "seed": self.options.seed}


def _plain(value: Any) -> Any:
    """Ground truth as msgpack-able plain values (numpy arrays -> lists)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.astype(float).tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    return value


def parse_source(spec: str | None, options: SourceOptions | None = None) -> Source:
    """``camera:N`` | ``video:PATH`` | ``images:DIR`` | ``recording:FILE`` | ``synthetic``; a bare
    path or URL is taken as a video (or a folder of images)."""
    options = options or SourceOptions()
    spec = (spec or "synthetic").strip()
    kind, _, rest = spec.partition(":")
    if kind == "synthetic" and not rest:
        return SyntheticSource(options)
    if kind == "camera":
        try:
            return CameraSource(int(rest or 0), options)
        except ValueError:
            raise ValueError(f"camera needs a device number, e.g. camera:0, not {spec!r}") from None
    if kind == "video" and rest:
        return VideoSource(rest, options)
    if kind == "images" and rest:
        return ImagesSource(rest, options)
    if kind == "recording" and rest:
        return RecordingSource(rest, options)
    if "://" in spec or Path(spec).is_file():
        return VideoSource(spec, options)
    if Path(spec).is_dir():
        return ImagesSource(spec, options)
    raise ValueError(f"unknown source {spec!r}: use camera:N, video:PATH, images:DIR, recording:FILE or synthetic")
