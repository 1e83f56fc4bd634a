"""The capture daemon: one capture-loop thread (source -> pipeline -> ``FrameServer.publish``).

Every captured frame is published, face or not. Failures never take the daemon down: a source that
fails is reported through health (NOT_SERVING with the reason) and reopened with backoff where that
makes sense (cameras, streams); a file that ends leaves the server up and says so; a missing or broken
landmark model runs the cascade alone (DEGRADED). Preview JPEGs are encoded only while a subscriber
asks for them, at a low rate and size.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from facemocap.protocol import DEFAULT_PORT
from facemocap.protocol.frame import FrameCodec
from facemocap.server.pipeline import Pipeline, PipelineOptions
from facemocap.server.sources import Source, SourceError, SourceOptions, parse_source
from facemocap.server.transport import FrameServer, RpcError, ServerOptions, StatusCode

log = logging.getLogger(__name__)


@dataclass
class DaemonOptions:
    source: str | None = None                  # a source spec (sources.parse_source); None: synthetic
    source_options: SourceOptions = field(default_factory=SourceOptions)
    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    token: str | None = None
    allow_remote: bool = False
    pipeline: PipelineOptions = field(default_factory=PipelineOptions)
    preview_fps: float = 10.0                  # at most this many preview JPEGs a second
    preview_width: int = 320
    preview_quality: int = 70
    retry_initial_s: float = 0.5               # source reopen backoff: doubles up to retry_max_s
    retry_max_s: float = 10.0
    stats_window: int = 300                    # frames behind fps and per-stage medians in ``info``


class Daemon:
    def __init__(self, options: DaemonOptions | None = None, source: Source | None = None,
                 pipeline: Pipeline | None = None):
        self.options = options or DaemonOptions()
        self.source = source or parse_source(self.options.source, self.options.source_options)
        self.pipeline = pipeline or Pipeline(self.options.pipeline)
        o = self.options
        self.server = FrameServer(
            ServerOptions(host=o.host, port=o.port, token=o.token, allow_remote=o.allow_remote),
            codec=FrameCodec(self.pipeline.feature_names, self.pipeline.stage_names),
            methods={"info": self._info, "params.get": self._params_get, "params.set": self._params_set,
                     "calibrate": self._calibrate},
            schemas={"params.set": {"params": {"filter": {"enum": ["one_euro", "kalman", "none"]},
                                               "filter_params": {"type": "map"},
                                               "track_threshold": {"type": "float", "range": [0, 1]},
                                               "acquire_threshold": {"type": "float", "range": [0, 1]}}},
                     "calibrate": {"params": {"frames": {"type": "int", "default": 15}}}})
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._source_state = ("starting", "")
        self._times: deque[tuple[int, dict[str, float]]] = deque(maxlen=o.stats_window)
        self._last_preview = 0.0
        self.counters = {"published": 0, "source_errors": 0, "source_reopens": 0, "previews": 0}
        self._started = time.monotonic()

    # -- lifecycle ----------------------------------------------------------------------------------
    def start(self) -> "Daemon":
        self.server.start()
        self._update_health()
        self._thread = threading.Thread(target=self._capture_loop, name="facemocap-capture", daemon=True)
        self._thread.start()
        log.info("capturing from %s; model: %s", self.source.describe(),
                 "none (cascade only)" if self.pipeline.model is None else self.pipeline.model.info.path)
        return self

    @property
    def port(self) -> int:
        return self.server.port

    def stop(self) -> None:
        """Stop capturing, then close the server (END on streams, GOAWAY to every client)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        try:
            self.source.close()
        except Exception:  # noqa: BLE001 - closing a broken device must not block shutdown
            log.debug("source close failed", exc_info=True)
        self.server.close()
        log.info("stopped after %d frames", self.counters["published"])

    def __enter__(self) -> "Daemon":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def run_until_signalled(self) -> int:
        """Serve until SIGINT/SIGTERM (main thread only), then shut down cleanly."""
        done = threading.Event()

        def on_signal(signum, _frame):
            log.info("signal %s: shutting down", signal.Signals(signum).name)
            done.set()

        previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            self.start()
            while not done.wait(0.5):
                if self._thread is not None and not self._thread.is_alive() and not self._stop.is_set():
                    log.error("capture loop ended unexpectedly")
                    break
        finally:
            for s, h in previous.items():
                signal.signal(s, h)
            self.stop()
        return 0

    # -- health -------------------------------------------------------------------------------------
    def _set_source_state(self, state: str, reason: str = "") -> None:
        if self._source_state != (state, reason):
            (log.info if state == "ok" else log.warning)("source %s%s", state, f": {reason}" if reason else "")
            self._source_state = (state, reason)
            self._update_health()

    def _update_health(self) -> None:
        state, reason = self._source_state
        model_status, model_reason = self.pipeline.health()
        if state in ("failed", "ended", "retrying"):
            self.server.set_health("NOT_SERVING", f"source {state}: {reason}")
        elif model_status != "SERVING":
            self.server.set_health(model_status, model_reason)
        elif state == "ok":
            self.server.set_health("SERVING", "")
        else:
            self.server.set_health("UNKNOWN", f"source {state}")

    # -- the capture loop ---------------------------------------------------------------------------
    def _capture_loop(self) -> None:
        delay = self.options.retry_initial_s
        opened = False
        while not self._stop.is_set():
            try:
                if not opened:
                    self.source.open()
                    opened = True
                captured = self.source.read()
            except SourceError as e:
                self.counters["source_errors"] += 1
                opened = False
                try:
                    self.source.close()
                except Exception:  # noqa: BLE001
                    pass
                if not self.source.retry:
                    self._set_source_state("failed", str(e))
                    return
                self._set_source_state("retrying", f"{e}; reopening in {delay:.1f} s")
                if self._stop.wait(delay):
                    return
                delay = min(delay * 2, self.options.retry_max_s)
                self.counters["source_reopens"] += 1
                continue
            except Exception as e:  # noqa: BLE001 - a bug in a source must not kill the loop silently
                log.exception("source failed")
                self._set_source_state("failed", f"{type(e).__name__}: {e}")
                return
            if captured is None:
                self._set_source_state("ended", "end of input (use --loop to repeat)")
                return
            delay = self.options.retry_initial_s
            if self._source_state[0] != "ok":
                self._set_source_state("ok")
            self._handle(captured)

    def _handle(self, captured) -> None:
        if captured.frame is not None:                   # a recording: republish, already processed
            frame = captured.frame
            frame.t_capture_ns, frame.t_processed_ns, frame.t_published_ns = captured.t_capture_ns, time.monotonic_ns(), 0
            frame.preview_jpeg = None
        else:
            frame = self.pipeline.process(captured.image, captured.t_capture_ns, captured.ground_truth)
            if self.server.wants_preview:
                now = time.monotonic()
                if now - self._last_preview >= 1.0 / max(self.options.preview_fps, 0.1):
                    self._last_preview = now
                    frame.preview_jpeg = self._preview(captured.image)
        self._times.append((frame.t_capture_ns, dict(frame.timings_ms)))
        self.server.publish(frame)
        self.counters["published"] += 1

    def _preview(self, image: np.ndarray) -> bytes | None:
        h, w = image.shape[:2]
        width = min(self.options.preview_width, w)
        small = cv2.resize(image, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)
        ok, jpeg = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, int(self.options.preview_quality)])
        if not ok:
            return None
        self.counters["previews"] += 1
        return jpeg.tobytes()

    # -- methods (run in the transport's worker threads) --------------------------------------------
    def stats(self) -> dict[str, Any]:
        times = list(self._times)
        fps = 0.0
        if len(times) >= 2 and times[-1][0] > times[0][0]:
            fps = (len(times) - 1) / ((times[-1][0] - times[0][0]) / 1e9)
        stages = {}
        for name in self.pipeline.stage_names:
            values = np.array([t.get(name, 0.0) for _, t in times]) if times else np.zeros(0)
            if values.size:
                stages[name] = {"median_ms": round(float(np.median(values)), 3),
                                "p99_ms": round(float(np.percentile(values, 99)), 3)}
        transport = self.server.stats()
        drops = sum(int(s.get("dropped", 0)) for s in transport.get("subscriptions", []) if isinstance(s, dict))
        return {"fps": round(fps, 2), "stages": stages, "frames": dict(self.pipeline.counters),
                "published": self.counters["published"], "drops": drops + int(transport.get("publish_overruns", 0)),
                "source_errors": self.counters["source_errors"], "source_reopens": self.counters["source_reopens"],
                "previews": self.counters["previews"]}

    def _info(self, params: dict) -> dict[str, Any]:
        """Daemon state: source, model, fps, per-stage times (median/p99), drops, counters."""
        state, reason = self._source_state
        return {"source": {**self.source.describe(), "state": state, "reason": reason},
                "model": self.pipeline.describe()["model"], "degraded": self.pipeline.degraded_reason,
                "uptime_s": round(time.monotonic() - self._started, 1), "tracking": self.pipeline.tracking,
                "params": self.pipeline.get_params(), **self.stats()}

    def _params_get(self, params: dict) -> dict[str, Any]:
        """The pipeline's settable parameters and their values."""
        return self.pipeline.get_params()

    def _params_set(self, params: dict) -> dict[str, Any]:
        """Change filter / filter_params / thresholds; applied from the next frame."""
        if not isinstance(params, dict):
            raise RpcError(StatusCode.INVALID_ARGUMENT, "params must be a map")
        try:
            return self.pipeline.set_params(params)
        except (TypeError, ValueError) as e:
            raise RpcError(StatusCode.INVALID_ARGUMENT, str(e)) from None

    def _calibrate(self, params: dict) -> dict[str, Any]:
        """Take the user's neutral face from the next frames (hold a relaxed face, eyes open)."""
        frames = (params or {}).get("frames", 15)
        if isinstance(frames, bool) or not isinstance(frames, int) or not 1 <= frames <= 300:
            raise RpcError(StatusCode.INVALID_ARGUMENT, "frames must be an integer 1..300")
        if self.pipeline.model is None:
            raise RpcError(StatusCode.FAILED_PRECONDITION, "no landmark model (cascade-only mode): nothing to calibrate")
        return self.pipeline.calibrate(frames)
