"""`facemocap info --json`, `health`, `subscribe --count N --json` against a real loopback server."""

from __future__ import annotations

import json
import socket

import pytest

from facemocap.cli import main
from facemocap.protocol.frame import FrameCodec
from facemocap.server.transport import DUMMY_FEATURES, DUMMY_STAGES, DummyPublisher, FrameServer, ServerOptions


@pytest.fixture
def server():
    s = FrameServer(ServerOptions(port=0), codec=FrameCodec(DUMMY_FEATURES, DUMMY_STAGES),
                    methods={"info": lambda p: {"source": "dummy test pattern"}}).start()
    yield s
    s.close()


def test_info_json(server, capsys):
    assert main(["info", "--json", "--port", str(server.port)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["source"] == "dummy test pattern" and info["transport"]["connections"] == 1


def test_health_exit_code_follows_status(server, capsys):
    assert main(["health", "--port", str(server.port)]) == 1          # UNKNOWN until the daemon says
    server.set_health("DEGRADED", "camera at 12 fps")
    assert main(["health", "--port", str(server.port)]) == 1
    assert "DEGRADED: camera at 12 fps" in capsys.readouterr().out
    server.set_health("SERVING")
    assert main(["health", "--json", "--port", str(server.port)]) == 0
    assert json.loads(capsys.readouterr().out) == {"status": "SERVING", "reason": ""}


def test_subscribe_count_json_prints_one_object_per_frame(server, capsys):
    with DummyPublisher(server, fps=100):
        assert main(["subscribe", "--count", "5", "--json", "--host", "127.0.0.1", "--port", str(server.port)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 5
    for line in lines:
        f = json.loads(line)
        assert {"frame_id", "face", "landmarks", "pose", "features", "t_capture_ns", "t_published_ns",
                "t_received_ns", "latency_ms"} <= set(f)
        assert len(f["landmarks"]) == 68 and len(f["pose"]["quaternion_wxyz"]) == 4
        assert f["latency_ms"]["published_to_received"] >= 0
        assert set(f["features"]) == set(DUMMY_FEATURES)


def test_unreachable_daemon_is_one_line_not_a_traceback(capsys):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    assert main(["info", "--port", str(port), "--timeout", "1"]) == 3
    err = capsys.readouterr().err
    assert "UNAVAILABLE" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
