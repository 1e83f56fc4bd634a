"""`facemocap serve` as a process: it serves, and SIGTERM / SIGINT shut it down cleanly (GOAWAY, exit 0)."""

import os
import re
import signal
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest

from facemocap.client import Client, RpcError, StatusCode

pytestmark = pytest.mark.skipif(os.name == "nt", reason="POSIX signals")


def start_serve(tmp_path, *extra):
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"{i}.png"), np.full((60, 80, 3), 100 + i, np.uint8))
    config = tmp_path / "serve.json"
    config.write_text('{"fps": 20, "loop": true, "model": "%s"}' % (tmp_path / "no-model.onnx"))
    proc = subprocess.Popen([sys.executable, "-m", "facemocap", "serve", "--source", f"images:{folder}",
                             "--port", "0", "--config", str(config), *extra],
                            stderr=subprocess.PIPE, text=True)
    port = None
    lines = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and port is None:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        m = re.search(r"listening on 127\.0\.0\.1:(\d+)", line)
        if m:
            port = int(m.group(1))
    assert port, "".join(lines)
    return proc, port


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_serve_stops_cleanly_on_signals(tmp_path, sig):
    proc, port = start_serve(tmp_path)
    try:
        with Client("127.0.0.1", port) as c:
            info = c.info()
            assert info["source"]["kind"] == "images" and info["degraded"]      # no model: cascade only
            stream = c.subscribe(policy="queue")
            assert next(stream).image_size == (80, 60)
            proc.send_signal(sig)
            with pytest.raises(RpcError) as e:
                for _ in range(10_000):
                    next(stream)
            assert e.value.code == StatusCode.UNAVAILABLE
        assert proc.wait(20) == 0
        rest = proc.stderr.read()
        assert "shutting down" in rest and "Traceback" not in rest
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
