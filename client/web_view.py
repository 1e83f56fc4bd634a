"""``facemocap view --web [PORT]``: a live page on localhost (one ordinary subscriber, preview=True).

The page (``web_view.html`` beside this file) shows the camera preview JPEG with the landmarks and
pose axes of *that* frame drawn over it, a 3D head gizmo following the pose, the feature bars and
the stream's state. It long-polls ``/frame?after=VERSION`` (JSON) and loads ``/preview.jpg?id=N``;
standard library only (http.server in a thread), bound to 127.0.0.1 unless told otherwise.

The daemon encodes previews only while some subscriber asks for them, so this view costs the
daemon nothing once it is closed.
"""

from __future__ import annotations

import json
import sys
import threading
from collections import OrderedDict
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any
from urllib.parse import parse_qs, urlsplit

from facemocap.client.commands import frame_json
from facemocap.client.overlay import group_features
from facemocap.client.terminal_view import StreamStats, follow_stream
from facemocap.protocol.frame import Frame

DEFAULT_WEB_PORT = 8047
KEEP_PREVIEWS = 8         # previews kept for the page to fetch by id
MAX_WAIT_S = 1.0          # longest a /frame request is held waiting for a newer frame
LOCAL_HOSTS = ("127.0.0.1", "localhost", "[::1]")


class _Item:
    """A received frame and its JSON for the page, built on first request and kept."""

    __slots__ = ("frame", "clock_offset_ns", "_json")

    def __init__(self, frame: Frame, clock_offset_ns: int):
        self.frame, self.clock_offset_ns, self._json = frame, clock_offset_ns, None

    def json(self) -> dict[str, Any]:
        if self._json is None:
            data = frame_json(self.frame, self.clock_offset_ns)
            data.pop("confidence", None)   # the page does not use it
            self._json = data
        return self._json


def page_html() -> bytes:
    return resources.files("facemocap.client").joinpath("web_view.html").read_bytes()


class WebView:
    """Holds the newest frame and preview for the page and serves both. Thread-safe ``update``."""

    def __init__(self, port: int = DEFAULT_WEB_PORT, host: str = "127.0.0.1"):
        self.stats = StreamStats()
        self._cond = threading.Condition()
        self._version = 0
        self._frame: _Item | None = None
        self._groups: dict[str, list[str]] = {}
        self._group_names: set[str] = set()
        # Recent previews by frame id: the page asks for the exact JPEG whose landmarks it holds.
        self._previews: OrderedDict[int, tuple[bytes, _Item]] = OrderedDict()
        self._server = ThreadingHTTPServer((host, port), _Handler)
        self._server.daemon_threads = True
        self._server.view = self  # type: ignore[attr-defined]
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        return self._server.server_address[1]

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/"

    def start(self) -> "WebView":
        self._thread = threading.Thread(target=self._server.serve_forever, name="facemocap-web-view",
                                        daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        with self._cond:
            self._version += 1     # wake held requests so they finish promptly
            self._cond.notify_all()
        self._server.shutdown()
        self._server.server_close()

    def __enter__(self) -> "WebView":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- fed by the subscription --
    def set_state(self, state: str) -> None:
        with self._cond:
            self.stats.state = state
            self._version += 1
            self._cond.notify_all()

    def update(self, frame: Frame, clock_offset_ns: int = 0) -> None:
        """Called per received frame; cheap: the page's JSON is built only when a page asks."""
        if not getattr(frame, "t_received_ns", 0):   # not from the client library
            frame.t_received_ns = time.monotonic_ns()
        item = _Item(frame, clock_offset_ns)
        with self._cond:
            self.stats.update(frame, clock_offset_ns=clock_offset_ns)
            self._frame = item
            if frame.features and set(frame.features) != self._group_names:
                self._groups = group_features(frame.features)
                self._group_names = set(frame.features)
            if frame.preview_jpeg:
                self._previews[frame.frame_id] = (bytes(frame.preview_jpeg), item)
                while len(self._previews) > KEEP_PREVIEWS:
                    self._previews.popitem(last=False)
            self._version += 1
            self._cond.notify_all()

    # -- read by the page --
    def snapshot(self, after: int, wait_s: float) -> dict[str, Any]:
        """The state for the page, waiting up to ``wait_s`` for something newer than ``after``."""
        with self._cond:
            if self._version <= after and wait_s > 0:
                self._cond.wait_for(lambda: self._version > after, timeout=min(wait_s, MAX_WAIT_S))
            s = self.stats
            preview = None
            if self._previews:
                pid, (_, pitem) = next(reversed(self._previews.items()))
                preview = {"id": pid, "url": f"/preview.jpg?id={pid}", "frame": pitem.json()}
            return {"version": self._version, "frame": None if self._frame is None else self._frame.json(),
                    "preview": preview,
                    "groups": self._groups, "lit_events": s.lit_events(),
                    "stats": {"state": s.state, "fps": round(s.fps, 1),
                              "capture_fps": round(s.capture_fps, 1), "drops": s.drops,
                              "latency_ms": None if s.latency_ms is None else round(s.latency_ms, 1)}}

    def preview_jpeg(self, frame_id: int | None = None) -> bytes | None:
        """The preview of that frame (default: the newest), if still kept."""
        with self._cond:
            if not self._previews:
                return None
            if frame_id is None:
                frame_id = next(reversed(self._previews))
            item = self._previews.get(frame_id)
            return None if item is None else item[0]


def _hostname(host_header: str) -> str:
    """The name part of a Host header: "localhost:8047" -> "localhost", "[::1]:80" -> "[::1]"."""
    if host_header.startswith("["):
        return host_header.split("]")[0] + "]"
    return host_header.rsplit(":", 1)[0]


class _Handler(BaseHTTPRequestHandler):
    server_version = "facemocap-web-view"

    def log_message(self, format: str, *args: Any) -> None:  # quiet: the terminal is the user's
        pass

    def _send(self, status: int, body: bytes, content_type: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        self.wfile.write(body)

    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        view: WebView = self.server.view  # type: ignore[attr-defined]
        # DNS rebinding guard: a page from another site must not read the stream through a
        # hostname that resolves to 127.0.0.1. Only literal loopback names are served.
        host = _hostname(self.headers.get("Host") or "")
        if host not in LOCAL_HOSTS and host != self.server.server_address[0]:
            self._send(HTTPStatus.FORBIDDEN, b"facemocap web view: only served to localhost\n", "text/plain")
            return
        url = urlsplit(self.path)
        query = parse_qs(url.query)
        try:
            if url.path == "/":
                self._send(HTTPStatus.OK, page_html(), "text/html; charset=utf-8")
            elif url.path == "/frame":
                after = int(query.get("after", ["0"])[0])
                wait = float(query.get("wait", [str(MAX_WAIT_S)])[0])
                body = json.dumps(view.snapshot(after, wait), separators=(",", ":")).encode()
                self._send(HTTPStatus.OK, body, "application/json")
            elif url.path == "/preview.jpg":
                jpeg = view.preview_jpeg(int(query["id"][0]) if "id" in query else None)
                if jpeg is None:
                    self._send(HTTPStatus.NOT_FOUND, b"no preview yet\n", "text/plain")
                else:
                    self._send(HTTPStatus.OK, jpeg, "image/jpeg")
            else:
                self._send(HTTPStatus.NOT_FOUND, b"not found\n", "text/plain")
        except ValueError:
            self._send(HTTPStatus.BAD_REQUEST, b"bad query\n", "text/plain")
        except (BrokenPipeError, ConnectionResetError):
            pass  # the browser went away mid-answer


def run(host: str, port: int, token: str | None = None, *, web_port: int = DEFAULT_WEB_PORT,
        web_host: str = "127.0.0.1") -> int:
    """Serve the page and feed it from the daemon at host:port until Ctrl-C."""
    try:
        view = WebView(web_port, web_host).start()
    except OSError as e:
        print(f"facemocap view --web: cannot listen on {web_host}:{web_port}: {e}\n"
              "Pick another port: facemocap view --web PORT", file=sys.stderr)
        return 1
    print(f"facemocap web view: open {view.url} in a browser (Ctrl-C to stop)", file=sys.stderr)
    try:
        return follow_stream(host, port, token, view.update, view.set_state, preview=True,
                             program="facemocap view --web")
    finally:
        view.close()
