"""Subcommands of the client library: ``info``, ``health``, ``subscribe``, ``calibrate``
(see facemocap.cli.COMMAND_MODULES). Each takes --host/--port/--token; a daemon that cannot be
reached is reported in one line (exit 3), never a traceback."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from facemocap.protocol import DEFAULT_PORT
from facemocap.protocol.frame import Frame
from facemocap.protocol.status import RpcError, StatusCode

EXIT_UNREACHABLE = 3


def _connection_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--host", default="127.0.0.1", help="daemon address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"daemon port (default {DEFAULT_PORT})")
    p.add_argument("--token", default=None, help="shared token, if the daemon was started with one")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for an answer (default 5)")


def register(sub) -> None:
    p = sub.add_parser("info", help="show the daemon's information and transport statistics")
    _connection_args(p)
    p.add_argument("--json", action="store_true", help="print the raw info object as JSON")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("health", help="the daemon's health (exit 0 = SERVING, 1 = not serving, 3 = unreachable)")
    _connection_args(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_health)

    p = sub.add_parser("subscribe", help="print frames from the daemon (one JSON object per line with --json)")
    _connection_args(p)
    p.add_argument("--count", type=int, default=0, help="stop after N frames (default: until interrupted)")
    p.add_argument("--json", action="store_true", help="one JSON object per frame on stdout")
    p.add_argument("--policy", choices=("latest", "queue"), default="latest")
    p.add_argument("--fields", default=None, help="comma-separated fields to receive (default: all)")
    p.add_argument("--max-rate", type=float, default=None, help="at most this many frames per second")
    p.set_defaults(func=cmd_subscribe)

    p = sub.add_parser("calibrate", help="ask the daemon to take the current face as neutral")
    _connection_args(p)
    p.set_defaults(func=cmd_calibrate)


def _client(args):
    from facemocap.client.library import Client
    return Client(args.host, args.port, token=args.token, timeout=args.timeout)


def _report(err: RpcError, args) -> int:
    print(f"facemocap: {args.host}:{args.port}: {err.name}: {err.message}", file=sys.stderr)
    return EXIT_UNREACHABLE if err.code in (StatusCode.UNAVAILABLE, StatusCode.DEADLINE_EXCEEDED,
                                            StatusCode.UNAUTHENTICATED) else 1


def cmd_info(args) -> int:
    try:
        with _client(args) as c:
            info = c.info()
    except RpcError as e:
        return _report(e, args)
    if args.json:
        print(json.dumps(_jsonable(info), indent=2, sort_keys=True))
        return 0
    transport = info.pop("transport", {})
    for key, value in sorted(info.items()):
        print(f"{key}: {json.dumps(_jsonable(value))}")
    print(f"connections: {transport.get('connections')}  published: {transport.get('published')}")
    for s in transport.get("subscriptions", []):
        print(f"  {s['peer']} stream {s['stream']} {s['policy']}: sent {s['sent']} dropped {s['dropped']}"
              f" skipped {s['skipped']}")
    return 0


def cmd_health(args) -> int:
    try:
        with _client(args) as c:
            h = c.health()
    except RpcError as e:
        return _report(e, args)
    print(json.dumps(h) if args.json else f"{h['status']}{': ' + h['reason'] if h.get('reason') else ''}")
    return 0 if h["status"] == "SERVING" else 1


def cmd_calibrate(args) -> int:
    try:
        with _client(args) as c:
            result = c.call("calibrate", {})
    except RpcError as e:
        return _report(e, args)
    print(json.dumps(_jsonable(result)))
    return 0


def frame_json(frame: Frame, clock_offset_ns: int = 0) -> dict[str, Any]:
    """One frame as a JSON-ready dict (what ``facemocap subscribe --json`` prints per line)."""
    received = frame.t_received_ns + clock_offset_ns   # on the daemon's clock
    pose = None
    if frame.pose is not None:
        pose = {"quaternion_wxyz": list(frame.pose.quaternion), "euler_deg": list(frame.pose.euler_deg),
                "translation_mm": frame.pose.translation.tolist(), "rvec": frame.pose.rvec.tolist(),
                "reprojection_error_px": frame.pose.reprojection_error}
    return _jsonable({
        "frame_id": frame.frame_id, "face": frame.face,
        "t_capture_ns": frame.t_capture_ns, "t_processed_ns": frame.t_processed_ns,
        "t_published_ns": frame.t_published_ns, "t_received_ns": received,
        "latency_ms": {"capture_to_received": (received - frame.t_capture_ns) / 1e6,
                       "published_to_received": (received - frame.t_published_ns) / 1e6},
        "image_size": list(frame.image_size), "box": frame.box, "face_confidence": frame.face_confidence,
        "landmarks": None if frame.landmarks is None else frame.landmarks.tolist(),
        "confidence": None if frame.confidence is None else frame.confidence.tolist(),
        "pose": pose, "features": frame.features, "events": frame.events, "timings_ms": frame.timings_ms,
    })


def cmd_subscribe(args) -> int:
    fields = [f.strip() for f in args.fields.split(",") if f.strip()] if args.fields else None
    n = 0
    try:
        with _client(args) as c:
            for frame in c.subscribe(policy=args.policy, fields=fields, max_rate=args.max_rate):
                if args.json:
                    print(json.dumps(frame_json(frame, c.clock_offset_ns), separators=(",", ":")), flush=True)
                else:
                    pose = frame.pose
                    head = (f" yaw {pose.euler_deg[0]:+6.1f} pitch {pose.euler_deg[1]:+6.1f} "
                            f"roll {pose.euler_deg[2]:+6.1f}") if pose is not None else ""
                    lat = (frame.t_received_ns + c.clock_offset_ns - frame.t_capture_ns) / 1e6
                    print(f"#{frame.frame_id} face={'yes' if frame.face else 'no '}{head} latency {lat:.1f} ms",
                          flush=True)
                n += 1
                if args.count and n >= args.count:
                    break
    except RpcError as e:
        return _report(e, args)
    except BrokenPipeError:   # `facemocap subscribe --json | head`
        return 0
    return 0


def _jsonable(v: Any) -> Any:
    """msgpack values → JSON: bytes as their length, NaN/inf as null, tuples as lists."""
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, (bytes, bytearray, memoryview)):
        return {"bytes": len(v)}
    if hasattr(v, "tolist"):
        return _jsonable(v.tolist())
    return v
