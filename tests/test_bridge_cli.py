"""``facemocap bridge unity|vmc``: arguments reach the bridges as typed options."""

from __future__ import annotations

import argparse

import pytest

from facemocap.client import bridges, unity, vmc
from facemocap.protocol import DEFAULT_PORT


def parse(argv):
    parser = argparse.ArgumentParser(prog="facemocap")
    bridges.register(parser.add_subparsers(dest="command"))
    return parser.parse_args(argv)


@pytest.fixture
def captured(monkeypatch):
    calls = {}
    monkeypatch.setattr(unity, "run_unity_bridge",
                        lambda h, p, o, token: calls.update(unity=(h, p, o), token=token) or unity.LinkStats())
    monkeypatch.setattr(vmc, "run_vmc_bridge",
                        lambda h, p, o, token: calls.update(vmc=(h, p, o), token=token) or vmc.VmcStats())
    return calls


def test_unity_defaults_are_the_originals(captured):
    args = parse(["bridge", "unity"])
    assert args.func(args) == 0
    host, port, o = captured["unity"]
    assert (host, port) == ("127.0.0.1", DEFAULT_PORT)
    assert (o.host, o.port, o.pose, o.smoothing, o.blink_threshold) == ("127.0.0.1", 1755, "seed", None, None)
    assert o.max_rate_hz == 60


def test_unity_options(captured):
    args = parse(["bridge", "unity", "--port", "5000", "--unity", "192.168.1.20:1756", "--rate", "30",
                  "--pose", "filtered", "--smooth", "--M", "4", "--KP", "0.05", "--blink-threshold", "0.05"])
    args.func(args)
    host, port, o = captured["unity"]
    assert port == 5000 and (o.host, o.port, o.max_rate_hz, o.pose) == ("192.168.1.20", 1756, 30, "filtered")
    assert o.smoothing == unity.MassParams(T=0.1, ALPHA=0.7, KP=0.05, KD=1.0, M=4.0)
    assert o.blink_threshold == 0.05 and o.eye_alpha == 0.8 and not o.continuous_quaternion


def test_vmc_options(captured):
    args = parse(["bridge", "vmc", "--target", "127.0.0.1:39540", "--head-position", "camera", "--no-vrm",
                  "--token", "s3cret"])
    args.func(args)
    assert captured["token"] == "s3cret"
    _, _, o = captured["vmc"]
    assert (o.host, o.port, o.head_position, o.arkit, o.vrm) == ("127.0.0.1", 39540, "camera", True, False)


@pytest.mark.parametrize("argv", [["bridge", "unity", "--unity", "host:notaport"],
                                  ["bridge", "unity", "--unity", "host:70000"],
                                  ["bridge", "vmc", "--head-position", "world"],
                                  ["bridge"]])
def test_bad_arguments_are_refused(argv, capsys):
    with pytest.raises(SystemExit):
        parse(argv)


def test_invalid_smoothing_is_a_clear_error_not_a_traceback(captured, capsys):
    args = parse(["bridge", "unity", "--smooth", "--ALPHA", "1.5"])
    assert args.func(args) == 2
    assert "ALPHA" in capsys.readouterr().err and "unity" not in captured


def test_unknown_vmc_host_is_a_clear_error(captured, capsys):
    args = parse(["bridge", "vmc", "--target", "no-such-host.invalid:39539"])
    assert args.func(args) == 2
    assert "cannot resolve" in capsys.readouterr().err and "vmc" not in captured


def test_a_daemon_refusing_the_bridge_is_one_line_exit_3(capsys):
    from facemocap.protocol.frame import FrameCodec
    from facemocap.server.transport import FrameServer, ServerOptions

    server = FrameServer(ServerOptions(port=0, token="right"), codec=FrameCodec([], [])).start()
    try:
        args = parse(["bridge", "vmc", "--port", str(server.port), "--token", "wrong"])
        assert args.func(args) == 3
    finally:
        server.close()
    err = capsys.readouterr().err
    assert "refused" in err and len(err.strip().splitlines()) == 1
