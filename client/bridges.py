"""``facemocap bridge unity`` and ``facemocap bridge vmc``: engine bridges as ordinary subscribers.

Each bridge subscribes to the daemon with the latest-wins policy (a slow engine only ever sees the
newest frame; the daemon never waits for it) and survives the daemon restarting: ``daemon_frames``
reconnects with backoff and logs each state change once. The engine-specific halves live in
``client/unity.py`` and ``client/vmc.py``; docs/bridges.md has the engine-side steps.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from typing import Any, Callable, Iterable, Iterator

from facemocap.protocol.frame import Frame

log = logging.getLogger("facemocap.bridge")


def daemon_frames(host: str, port: int, *, token: str | None = None, fields: list[str] | None = None,
                  stop: threading.Event | None = None, backoff_s: tuple[float, float] = (0.25, 5.0),
                  timeout_s: float = 5.0) -> Iterator[Frame]:
    """Frames from the daemon, latest-wins, until ``stop`` is set (checked at each frame and each retry;
    a running daemon publishes every captured frame, face or not): reconnects with backoff whenever the
    daemon is unreachable or goes away, and logs each change of state once. ``fields``: the frame
    fields the bridge uses (the daemon then sends only those). A refusal that retrying cannot fix (a
    wrong token, an unknown field) is raised as ``RpcError``."""
    from facemocap.client import Client, RpcError
    from facemocap.protocol.status import RETRYABLE

    stop = stop or threading.Event()
    delay, state = backoff_s[0], None
    while not stop.is_set():
        try:
            with Client(host, port, token=token, timeout=timeout_s) as c:
                for frame in c.subscribe(policy="latest", fields=fields):
                    if state != "up":
                        state, delay = "up", backoff_s[0]
                        log.info("subscribed to the daemon at %s:%d", host, port)
                    yield frame
                    if stop.is_set():
                        return
            why = "it ended the subscription"
        except RpcError as e:
            if e.code not in RETRYABLE:
                raise
            why = str(e)
        except OSError as e:
            why = str(e)
        if state != "down":
            state = "down"
            log.warning("daemon at %s:%d unavailable (%s); retrying with backoff", host, port, why)
        stop.wait(delay)
        delay = min(delay * 2, backoff_s[1])


def feed(frames: Iterable[Frame], encode: Callable[[Frame], bytes | None], send: Callable[[bytes], Any],
         stop: threading.Event | None = None) -> None:
    """The loop every bridge runs: encode each frame, send what the encoder returns (None = nothing
    for this frame), until the frames end or ``stop`` is set."""
    for frame in frames:
        if stop is not None and stop.is_set():
            break
        message = encode(frame)
        if message is not None:
            send(message)


def run_bridge(encode: Callable[[Frame], bytes | None], sink, fields: list[str], daemon_host: str,
               daemon_port: int, *, token: str | None = None, stop: threading.Event | None = None,
               frames: Iterable[Frame] | None = None):
    """A whole bridge: subscribe to the daemon (unless ``frames`` is given: tests, recordings), feed
    ``sink.send`` until stopped, close the sink; returns its ``stats``."""
    if frames is None:
        frames = daemon_frames(daemon_host, daemon_port, token=token, fields=fields, stop=stop)
    try:
        feed(frames, encode, sink.send, stop)
    finally:
        sink.close()
    return sink.stats


def _host_port(text: str, default_port: int) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep:
        return text, default_port
    try:
        p = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not HOST:PORT: {text!r}") from None
    if not 0 < p < 65536:
        raise argparse.ArgumentTypeError(f"port out of range in {text!r}")
    return host.strip("[]") or "127.0.0.1", p


def _unity(args: argparse.Namespace) -> int:
    from facemocap.client.unity import MassParams, UnityOptions, run_unity_bridge

    host, port = args.unity
    try:
        smoothing = MassParams(T=args.T, ALPHA=args.ALPHA, KP=args.KP, KD=args.KD, M=args.M) if args.smooth else None
        options = UnityOptions(host=host, port=port, max_rate_hz=args.rate, pose=args.pose, smoothing=smoothing,
                               eye_alpha=args.eye_alpha, blink_threshold=args.blink_threshold,
                               continuous_quaternion=args.continuous_quaternion)
    except ValueError as e:
        print(f"facemocap bridge unity: {e}", file=sys.stderr)
        return 2
    return _run("unity", run_unity_bridge, args, options)


def _vmc(args: argparse.Namespace) -> int:
    from facemocap.client.vmc import VmcOptions, resolve, run_vmc_bridge

    host, port = args.target
    try:
        options = VmcOptions(host=host, port=port, head_position=args.head_position,
                             arkit=not args.no_arkit, vrm=not args.no_vrm)
        resolve(host, port)
    except ValueError as e:
        print(f"facemocap bridge vmc: {e}", file=sys.stderr)
        return 2
    return _run("vmc", run_vmc_bridge, args, options)


def _run(name: str, bridge, args: argparse.Namespace, options) -> int:
    from facemocap.client import RpcError

    try:
        stats = bridge(args.host, args.port, options, token=args.token)
    except RpcError as e:
        print(f"facemocap bridge {name}: the daemon at {args.host}:{args.port} refused: {e}", file=sys.stderr)
        return 3
    log.info("%s bridge stopped: %s", name, stats)
    return 0


def register(sub) -> None:
    from facemocap.protocol import DEFAULT_PORT

    bridge = sub.add_parser("bridge", help="feed a game engine or VTuber app (unity, vmc)")
    kinds = bridge.add_subparsers(dest="bridge", metavar="ENGINE", required=True)

    def daemon_args(p: argparse.ArgumentParser) -> None:
        p.add_argument("--host", default="127.0.0.1", help="daemon host (default 127.0.0.1)")
        p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"daemon port (default {DEFAULT_PORT})")
        p.add_argument("--token", default=None, help="shared token, if the daemon was started with one")

    u = kinds.add_parser("unity", help="OpenVHead-compatible Unity scene (TCP client of its port 1755)",
                         description="Feeds an OpenVHead Unity scene (SocketServer.cs) unchanged. "
                                     "See docs/bridges.md.")
    daemon_args(u)
    u.add_argument("--unity", type=lambda s: _host_port(s, 1755), default=("127.0.0.1", 1755),
                   metavar="HOST:PORT", help="Unity's socket server (default 127.0.0.1:1755)")
    u.add_argument("--rate", type=float, default=60.0, metavar="HZ",
                   help="most messages per second; keep at or below Unity's frame rate (default 60)")
    u.add_argument("--pose", choices=("seed", "filtered"), default="seed",
                   help="seed: the original's six-point model (solved by SQPnP); filtered: the daemon's smoothed pose")
    u.add_argument("--continuous-quaternion", action="store_true",
                   help="keep q in one hemisphere (the seed's q flips sign as the head pitches through level)")
    u.add_argument("--smooth", action="store_true",
                   help="apply the seed's PD 'mass' smoothing here (for receivers that do not smooth)")
    for name, default, text in (("T", 0.1, "time step (s)"), ("ALPHA", 0.7, "incomplete-derivative coefficient"),
                                ("KP", 0.04, "proportional gain"), ("KD", 1.0, "derivative gain"),
                                ("M", 1.0, "mass")):
        u.add_argument(f"--{name}", type=float, default=default, help=f"--smooth {text} (default {default})")
    u.add_argument("--eye-alpha", type=float, default=0.8, help="--smooth ALPHA for the eyes (default 0.8)")
    u.add_argument("--blink-threshold", type=float, default=None, metavar="X",
                   help="send eyes below X as closed (0.01); the seed's dead-zone is 0.05 (default: off)")
    u.set_defaults(func=_unity)

    v = kinds.add_parser("vmc", help="VMC protocol (OSC/UDP) for VSeeFace, Warudo, VMagicMirror",
                         description="Sends one VMC bundle per frame. See docs/bridges.md.")
    daemon_args(v)
    v.add_argument("--target", type=lambda s: _host_port(s, 39539), default=("127.0.0.1", 39539),
                   metavar="HOST:PORT", help="the VMC receiver (default 127.0.0.1:39539)")
    v.add_argument("--head-position", choices=("zero", "camera"), default="zero",
                   help="zero: rotation only, position 0 (default, as iFacialMocap); "
                        "camera: the head's position in metres from the camera")
    v.add_argument("--no-arkit", action="store_true", help="do not send ARKit-named blendshapes")
    v.add_argument("--no-vrm", action="store_true", help="do not send VRM presets (Blink_L, A, ...)")
    v.set_defaults(func=_vmc)
