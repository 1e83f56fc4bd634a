"""The web view as a real subscriber: it asks the server for previews, and Chromium shows them."""

from __future__ import annotations

import importlib.util
import json
import threading
import time
import urllib.request
from pathlib import Path

import pytest

from facemocap.client.terminal_view import follow_stream
from facemocap.client.web_view import WebView
from facemocap.protocol.frame import FrameCodec
from facemocap.server.transport import FrameServer, ServerOptions

# the frame/screenshot helpers of the offline web view test, loaded by path (tests are not a package)
_spec = importlib.util.spec_from_file_location("web_view_helpers", Path(__file__).with_name("test_web_view.py"))
helpers = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(helpers)


@pytest.fixture
def server():
    s = FrameServer(ServerOptions(port=0), codec=FrameCodec(["jawOpen", "eyeBlinkLeft", "eyeBlinkRight",
                                                             "browInnerUp", "mouthSmileLeft"], [])).start()
    stop = threading.Event()
    jpeg = helpers.preview_jpeg()

    def publish():
        i = 0
        while not stop.is_set():
            # a preview with every 6th frame (10 a second, the daemon's default); the transport
            # strips it for subscribers that did not ask
            s.publish(helpers.make_frame(i, preview=jpeg if i % 6 == 0 else None))
            i += 1
            time.sleep(1 / 60)

    t = threading.Thread(target=publish, daemon=True)
    t.start()
    yield s
    stop.set()
    t.join()
    s.close()


def test_web_view_subscribes_with_preview_and_the_page_gets_it(server, tmp_path):
    assert not server.wants_preview
    view = WebView(port=0).start()
    follower = threading.Thread(target=follow_stream, args=("127.0.0.1", server.port, None, view.update,
                                                            view.set_state),
                                kwargs={"preview": True, "retry": False}, daemon=True)
    follower.start()
    try:
        deadline = time.monotonic() + 10
        state = {}
        while time.monotonic() < deadline:
            state = json.loads(urllib.request.urlopen(view.url + "frame?after=0&wait=0", timeout=5).read())
            if state["preview"]:
                break
            time.sleep(0.05)
        assert state["stats"]["state"] == "connected" and state["preview"], "no preview reached the page"
        assert server.wants_preview    # the daemon knows someone wants previews now
        assert state["stats"]["latency_ms"] is not None and state["stats"]["latency_ms"] < 1000
        if helpers.CHROMIUM:
            img = helpers.screenshot(view.url, tmp_path / "live.png", tmp_path)
            assert helpers.mask(img, helpers.PREVIEW_RGB, 12).sum() > 100_000
            assert helpers.mask(img, helpers.LANDMARK_RGB, 40).sum() > 200
    finally:
        server.close()          # ends the subscription; follow_stream returns (retry=False)
        follower.join(10)
        view.close()
    assert not follower.is_alive()
