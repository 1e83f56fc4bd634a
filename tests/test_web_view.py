"""The web view: its HTTP endpoints, and what real headless Chromium draws from a live feed."""

from __future__ import annotations

import http.client
import importlib.util
import json
import shutil
import subprocess
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from facemocap.client.web_view import WebView
from facemocap.protocol.frame import Frame, Pose
from facemocap.server.pose import quaternion_from_rvec, rotation_from_euler

PREVIEW_RGB = (40, 70, 140)   # a colour nothing else on the page uses
LANDMARK_RGB = (255, 215, 0)
AXIS_Z_RGB = (48, 128, 255)
AXIS_Y_RGB = (32, 192, 32)
BAR_RGB = (80, 200, 80)
LIGHT_RGB = (255, 212, 0)

# the same schematic 68-point face the overlay tests draw, loaded by path (tests are not a package)
_spec = importlib.util.spec_from_file_location("overlay_helpers", Path(__file__).with_name("test_overlay.py"))
_overlay = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_overlay)
face_points = _overlay.face_points


LANDMARKS = face_points(320, 220, 110)
BOX = (180.0, 60.0, 460.0, 400.0)
BOX_RGB = (200, 200, 200)


def preview_jpeg() -> bytes:
    img = np.zeros((240, 320, 3), np.uint8)       # half size: the page scales landmarks to it
    img[:] = PREVIEW_RGB[::-1]
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return buf.tobytes()


def make_frame(i: int, yaw: float = 35.0, preview: bytes | None = None) -> Frame:
    rvec, _ = cv2.Rodrigues(rotation_from_euler(yaw, 0.0, 0.0))
    rvec = rvec.reshape(3)
    f = Frame(frame_id=i, t_capture_ns=time.monotonic_ns() - 3_000_000, face=True, image_size=(640, 480),
              box=BOX, landmarks=LANDMARKS, confidence=np.ones(68, np.float32),
              pose=Pose(rvec, quaternion_from_rvec(rvec), (yaw, 0.0, 0.0), np.array([0, 0, 600.0]), 0.3),
              features={"jawOpen": 1.0, "eyeBlinkLeft": 0.5, "eyeBlinkRight": 0.5, "browInnerUp": 0.2,
                        "mouthSmileLeft": 0.0},
              events=["blink"] if i % 10 == 0 else [], preview_jpeg=preview)
    f.t_received_ns = time.monotonic_ns()
    return f


def get(view: WebView, path: str, host: str | None = None):
    conn = http.client.HTTPConnection("127.0.0.1", view.port, timeout=5)
    conn.request("GET", path, headers={"Host": host} if host else {})
    r = conn.getresponse()
    body = r.read()
    conn.close()
    return r.status, r.getheader("Content-Type"), body


@pytest.fixture
def view():
    with WebView(port=0) as v:
        yield v


def test_page_and_frame_endpoints(view):
    status, ctype, body = get(view, "/")
    assert status == 200 and ctype.startswith("text/html") and b"<canvas id=\"gizmo\"" in body
    status, _, body = get(view, "/frame?after=0&wait=0")
    assert status == 200 and json.loads(body)["frame"] is None
    view.update(make_frame(10, preview=preview_jpeg()))   # with a blink event
    view.update(make_frame(11))                           # no preview with this one
    s = json.loads(get(view, "/frame?after=0&wait=0")[2])
    assert s["frame"]["frame_id"] == 11 and len(s["frame"]["landmarks"]) == 68
    assert s["preview"]["id"] == 10 and s["preview"]["frame"]["frame_id"] == 10
    assert s["groups"]["mouth"] == ["jawOpen", "mouthSmileLeft"] and s["stats"]["state"] == "connecting"
    assert "blink" in s["lit_events"]
    status, ctype, jpeg = get(view, "/preview.jpg?id=10")
    assert status == 200 and ctype == "image/jpeg" and jpeg == preview_jpeg()
    assert get(view, "/preview.jpg?id=11")[0] == 404   # that frame had no preview


def test_frame_request_waits_for_a_newer_frame(view):
    view.update(make_frame(1))
    v = json.loads(get(view, "/frame?after=0&wait=0")[2])["version"]
    threading.Timer(0.2, lambda: view.update(make_frame(2))).start()
    t0 = time.monotonic()
    s = json.loads(get(view, f"/frame?after={v}&wait=1")[2])
    assert s["frame"]["frame_id"] == 2 and time.monotonic() - t0 < 0.9


def test_foreign_host_names_and_bad_queries_are_refused(view):
    assert get(view, "/", host="evil.example:80")[0] == 403     # DNS rebinding guard
    assert get(view, "/", host=f"localhost:{view.port}")[0] == 200
    assert get(view, "/frame?after=x")[0] == 400
    assert get(view, "/nope")[0] == 404


# ---- real headless Chromium ----------------------------------------------------------------------

CHROMIUM = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)
needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium not installed "
                                    "(Debian: apt-get install -y chromium; .ci/run installs it)")


def screenshot(url: str, path, tmp_path, size=(1280, 760), budget_ms=600) -> np.ndarray:
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--hide-scrollbars", f"--user-data-dir={tmp_path / 'chromium-profile'}",
           f"--window-size={size[0]},{size[1]}", f"--virtual-time-budget={budget_ms}",
           f"--screenshot={path}", url]
    log = tmp_path / "chromium.log"
    # Under heavy CPU load headless Chromium has been seen to stall taking the screenshot (the page
    # had stopped making requests, so not waiting on us): such a run is retried, twice at most.
    for attempt in range(3):
        with open(log, "w") as err:
            try:
                subprocess.run(cmd, check=True, timeout=90, stdout=subprocess.DEVNULL, stderr=err)
                break
            except subprocess.TimeoutExpired:
                if attempt == 2:
                    raise AssertionError(f"Chromium stalled 3 times; its log ends:\n{log.read_text()[-3000:]}")
            except subprocess.CalledProcessError as e:
                raise AssertionError(f"Chromium failed ({e}); its log ends:\n{log.read_text()[-3000:]}") from None
    img = cv2.imread(str(path))
    assert img is not None, "Chromium wrote no screenshot"
    return img[:, :, ::-1]  # RGB


def mask(img: np.ndarray, rgb, tol=30) -> np.ndarray:
    return np.abs(img.astype(int) - np.array(rgb)).max(axis=2) <= tol


@needs_chromium
def test_chromium_draws_preview_landmarks_gizmo_and_bars_from_a_live_feed(view, tmp_path):
    jpeg = preview_jpeg()
    stop = threading.Event()

    def feed():  # a live stream: 60 frames/s, a preview with every third one
        i = 0
        while not stop.is_set():
            view.update(make_frame(i, preview=jpeg if i % 3 == 0 else None))
            i += 1
            time.sleep(1 / 60)

    view.set_state("connected")
    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    try:
        img = screenshot(view.url, tmp_path / "web.png", tmp_path)
    finally:
        stop.set()
        feeder.join()

    # 1. the preview image is on the page, scaled to the 640-px video area
    ys, xs = np.nonzero(mask(img, PREVIEW_RGB, 12))
    assert xs.size > 100_000, "the camera preview is not drawn"
    x0, y0, x1, y1 = xs.min(), ys.min(), xs.max() + 1, ys.max() + 1
    assert abs((x1 - x0) - 640) <= 4 and abs((y1 - y0) - 480) <= 4
    # 2. the landmarks sit where the frame says, over the preview
    gold = mask(img, LANDMARK_RGB, 40)
    scale = (x1 - x0) / 640
    hits = 0
    for x, y in LANDMARKS:
        px, py = int(round(x0 + x * scale)), int(round(y0 + y * scale))
        hits += bool(gold[py - 2:py + 3, px - 2:px + 3].any())
    assert hits >= 64, f"only {hits}/68 landmarks drawn at their place"
    assert not gold[y0:, x1 + 2:].any()   # and not beside it (the header's lit BLINK is gold too)
    # the face box: its top edge is a light grey line across the box's width
    top = int(round(y0 + BOX[1] * scale))
    edge = mask(img[top - 1:top + 2, int(x0 + BOX[0] * scale) + 5:int(x0 + BOX[2] * scale) - 5], BOX_RGB, 40)
    assert edge.any(axis=0).mean() > 0.9, "the face box is not drawn"
    # 3. the gizmo follows the pose: yaw +35 turns the face axis (blue) to the right of the
    #    vertical head axis (green)
    side = img[:, x1:]
    blue, green = np.nonzero(mask(side, AXIS_Z_RGB, 40)), np.nonzero(mask(side, AXIS_Y_RGB, 40))
    assert blue[1].size > 50 and green[1].size > 50, "the 3D gizmo is not drawn"
    assert blue[1].mean() > green[1].mean() + 20
    assert np.ptp(green[0]) > 3 * max(1, np.ptp(green[1]))       # the y axis stays upright
    # 4. feature bars: jawOpen = 1 fills a whole track
    bars = mask(img, BAR_RGB, 25)
    assert bars.sum(axis=1).max() > 100, "no full feature bar"
    # 5. the blink light in the header is lit (a blink every 10 frames)
    assert mask(img[: y0], LIGHT_RGB, 30).sum() > 100


def test_a_busy_web_port_is_a_clear_error(capsys):
    import socket
    from facemocap.client.web_view import run
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        assert run("127.0.0.1", 1, web_port=s.getsockname()[1]) == 1
    assert "cannot listen on 127.0.0.1" in capsys.readouterr().err
