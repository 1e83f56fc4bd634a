"""`facemocap view` in a real terminal (tmux): it draws the dashboard and redraws it in place."""

from __future__ import annotations

import shutil
import subprocess
import sys
import threading
import time
import uuid

import numpy as np
import pytest

from facemocap.protocol.frame import Frame, FrameCodec, Pose
from facemocap.server.transport import FrameServer, ServerOptions

pytestmark = pytest.mark.skipif(shutil.which("tmux") is None,
                                reason="tmux not installed (Debian: apt-get install -y tmux; .ci/run installs it)")

NAMES = ["eyeBlinkLeft", "eyeBlinkRight", "jawOpen", "mouthSmileLeft", "browInnerUp"]


def frame(i: int) -> Frame:
    pose = Pose(np.array([3.1, 0.0, 0.0]), (0.0, 1.0, 0.0, 0.0), (15.0, -5.0, 2.0), np.zeros(3), 0.5)
    return Frame(frame_id=i, t_capture_ns=time.monotonic_ns(), face=True, face_confidence=0.95, pose=pose,
                 features={n: 0.8 if n == "jawOpen" else 0.2 for n in NAMES},
                 events=["blink"] if i % 30 == 0 else [])


def tmux(*args: str) -> str:
    return subprocess.run(["tmux", *args], check=True, capture_output=True, text=True).stdout


def wait_for(session: str, text: str, timeout: float = 30.0) -> str:
    deadline = time.monotonic() + timeout
    screen = ""
    while time.monotonic() < deadline:
        screen = tmux("capture-pane", "-p", "-t", session)
        if text in screen:
            return screen
        time.sleep(0.2)
    raise AssertionError(f"{text!r} never appeared; the pane shows:\n{screen}")


def test_view_draws_and_redraws_in_place_in_a_real_terminal():
    server = FrameServer(ServerOptions(port=0), codec=FrameCodec(NAMES, [])).start()
    stop = threading.Event()

    def publish():
        i = 0
        while not stop.is_set():
            server.publish(frame(i))
            i += 1
            time.sleep(1 / 60)

    publisher = threading.Thread(target=publish, daemon=True)
    publisher.start()
    session = f"facemocap-test-{uuid.uuid4().hex[:8]}"
    cmd = f"{sys.executable} -m facemocap view --port {server.port}"
    tmux("new-session", "-d", "-s", session, "-x", "120", "-y", "30", cmd)
    try:
        first = wait_for(session, "jawOpen")
        assert "connected" in first and "face  YES" in first and "yaw  +15.0°" in first
        assert "Eyes" in first and "Mouth" in first and "Brows" in first
        time.sleep(1.0)
        second = tmux("capture-pane", "-p", "-t", session)
        ids = [int(line.split("frame #")[1].split()[0]) for s in (first, second)
               for line in s.splitlines() if "frame #" in line]
        assert len(ids) == 2, "the header must appear exactly once per screen (redrawn in place)"
        assert ids[1] > ids[0] + 20            # ~60 fps stream, 15 redraws/s: numbers move
        assert second.count("jawOpen") == 1
    finally:
        subprocess.run(["tmux", "kill-session", "-t", session], capture_output=True)
        stop.set()
        publisher.join()
        server.close()
