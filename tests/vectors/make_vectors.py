"""Writes protocol-v1.json: conformance vectors for docs/protocol.md, built from the spec by hand
(struct + msgpack, not our Connection class) with the expected events written out explicitly.

    python tests/vectors/make_vectors.py

File format (language-neutral): {"protocol": 1, "cases": [case...]}, each case
  name, description
  role            "server" (the bytes are what a client sent) or "client" (what a server sent)
  opened_streams  client role only: stream ids this client had opened with REQUEST before the input
  input_hex       the byte stream
  eof             true when the peer closes after the input
  expect          the events, in order; each {"event": Name, ...fields that must match}. The last is
                  a Violation {"event", "code", "name"}, ConnectionClosed, GoAway, or "NEED_DATA" (more
                  bytes would be needed; nothing else comes). Feeding the input in one chunk or byte by
                  byte must give the same list.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import msgpack

MAGIC = b"\x89FMP\r\n\x1a\n"
HELLO, WELCOME, REQUEST, DATA, END, CANCEL, CREDIT, PING, PONG, GOAWAY = range(1, 11)
STATUS = {"OK": 0, "INVALID_ARGUMENT": 3, "DEADLINE_EXCEEDED": 4, "RESOURCE_EXHAUSTED": 8,
          "FAILED_PRECONDITION": 9, "UNIMPLEMENTED": 12, "DATA_LOSS": 15, "UNAUTHENTICATED": 16}


def frame(kind: int, stream: int, payload: bytes, flags: int = 0, reserved: int = 0, length: int | None = None) -> bytes:
    return struct.pack(">BBHII", kind, flags, reserved, stream, len(payload) if length is None else length) + payload


def pk(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


HELLO_FRAME = MAGIC + frame(HELLO, 0, pk({"versions": [1], "token": None, "client": "vectors"}))
HELLO_EV = {"event": "Hello", "versions": [1], "token": None, "client": "vectors"}
WELCOME_FRAME = MAGIC + frame(WELCOME, 0, pk({"version": 1, "server": "vectors", "limits": {"max_frame_size": 65536},
                                              "clock": {"monotonic_ns": 5, "wall_ns": 6}}))
WELCOME_EV = {"event": "Welcome", "version": 1, "server": "vectors", "clock": {"monotonic_ns": 5, "wall_ns": 6}}


def req(stream: int, method: str, params=None, **extra) -> bytes:
    return frame(REQUEST, stream, pk({"method": method, "params": {} if params is None else params, **extra}))


def violation(name: str) -> dict:
    return {"event": "Violation", "code": STATUS[name], "name": name}


def case(name, description, role, data: bytes, expect, eof=False, opened=None) -> dict:
    c = {"name": name, "description": description, "role": role, "input_hex": data.hex(), "eof": eof,
         "expect": expect}
    if opened:
        c["opened_streams"] = opened
    return c


def server_cases() -> list[dict]:
    S = "server"
    big = {"blob": "x" * 9000}
    many = b"".join(req(i, "health.watch") for i in range(1, 102))
    return [
        case("handshake", "magic + HELLO", S, HELLO_FRAME, [HELLO_EV, "NEED_DATA"]),
        case("unary_request", "HELLO, then REQUEST info on stream 1 with a deadline", S,
             HELLO_FRAME + req(1, "info", timeout_ms=250),
             [HELLO_EV, {"event": "Request", "stream_id": 1, "method": "info", "params": {}, "timeout_ms": 250},
              "NEED_DATA"]),
        case("multiplexed_calls", "a subscription, credit, a unary call beside it (ids need not be consecutive), cancel", S,
             HELLO_FRAME + req(1, "frames.subscribe", {"credits": 2}) + frame(CREDIT, 1, pk(3))
             + req(3, "info") + frame(CANCEL, 1, b""),
             [HELLO_EV, {"event": "Request", "stream_id": 1, "method": "frames.subscribe", "params": {"credits": 2}},
              {"event": "Credit", "stream_id": 1, "n": 3}, {"event": "Request", "stream_id": 3, "method": "info"},
              {"event": "Cancel", "stream_id": 1}, "NEED_DATA"]),
        case("late_cancel_is_ignored", "CANCEL twice: the second names a closed stream (a legal race)", S,
             HELLO_FRAME + req(1, "health.watch") + frame(CANCEL, 1, b"") + frame(CANCEL, 1, b"") + req(2, "info"),
             [HELLO_EV, {"event": "Request", "stream_id": 1}, {"event": "Cancel", "stream_id": 1},
              {"event": "Request", "stream_id": 2}, "NEED_DATA"]),
        case("ping", "PING [id, t1]", S, HELLO_FRAME + frame(PING, 0, pk([7, 123456789])),
             [HELLO_EV, {"event": "Ping", "ping_id": 7, "t_sent_ns": 123456789}, "NEED_DATA"]),
        case("unknown_flags_ignored", "flags are ignored in v1", S, HELLO_FRAME + frame(PING, 0, pk([1, 2]), flags=0x80),
             [HELLO_EV, {"event": "Ping", "ping_id": 1}, "NEED_DATA"]),
        case("clean_eof", "the client closes at a frame boundary", S, HELLO_FRAME, [HELLO_EV, {"event": "ConnectionClosed"}],
             eof=True),
        case("client_goaway", "GOAWAY OK from a client that is leaving", S,
             HELLO_FRAME + frame(GOAWAY, 0, pk({"code": 0, "message": "bye", "last_stream_id": 0})),
             [HELLO_EV, {"event": "GoAway", "code": 0, "message": "bye"}]),
        case("http_request", "an HTTP client: rejected on the first byte", S, b"GET / HTTP/1.1\r\nHost: x\r\n\r\n",
             [violation("INVALID_ARGUMENT")]),
        case("magic_prefix_then_wrong", "the first 3 magic bytes, then a wrong one", S, MAGIC[:3] + b"X",
             [violation("INVALID_ARGUMENT")]),
        case("magic_incomplete", "half the magic: wait for more", S, MAGIC[:4], ["NEED_DATA"]),
        case("truncated_header", "magic + 5 header bytes, then EOF", S, MAGIC + frame(HELLO, 0, b"")[:5],
             [violation("DATA_LOSS")], eof=True),
        case("truncated_payload", "a HELLO cut short, then EOF", S, HELLO_FRAME[:-3], [violation("DATA_LOSS")], eof=True),
        case("truncated_payload_waits", "a HELLO cut short, no EOF: wait", S, HELLO_FRAME[:-3], ["NEED_DATA"]),
        case("oversized_before_handshake", "header announces 9000 bytes (> 8 KiB) before the handshake; no payload follows: "
             "the limit is applied from the header alone", S, MAGIC + struct.pack(">BBHII", HELLO, 0, 0, 0, 9000),
             [violation("RESOURCE_EXHAUSTED")]),
        case("oversized_bin32", "a 1 GiB frame announced after the handshake", S,
             HELLO_FRAME + struct.pack(">BBHII", REQUEST, 0, 0, 1, 1 << 30) + b"\xc6\x40\x00\x00\x00",
             [HELLO_EV, violation("RESOURCE_EXHAUSTED")]),
        case("oversized_after_handshake", "70000 bytes > the server's 64 KiB", S,
             HELLO_FRAME + struct.pack(">BBHII", PING, 0, 0, 0, 70000), [HELLO_EV, violation("RESOURCE_EXHAUSTED")]),
        case("unknown_kind", "kind 99", S, HELLO_FRAME + frame(99, 0, pk(1)), [HELLO_EV, violation("UNIMPLEMENTED")]),
        case("bad_msgpack", "HELLO payload 0xc1 (never used in msgpack)", S, MAGIC + frame(HELLO, 0, b"\xc1"),
             [violation("INVALID_ARGUMENT")]),
        case("truncated_msgpack", "payload is a map header promising 2 pairs, with none", S,
             MAGIC + frame(HELLO, 0, b"\x82"), [violation("INVALID_ARGUMENT")]),
        case("trailing_bytes", "payload holds two msgpack objects", S, MAGIC + frame(HELLO, 0, pk({"versions": [1]}) + pk(1)),
             [violation("INVALID_ARGUMENT")]),
        case("hello_not_a_map", "HELLO payload is an array", S, MAGIC + frame(HELLO, 0, pk([1])),
             [violation("INVALID_ARGUMENT")]),
        case("hello_without_versions", "HELLO without versions", S, MAGIC + frame(HELLO, 0, pk({"client": "x"})),
             [violation("INVALID_ARGUMENT")]),
        case("request_before_hello", "REQUEST as the first frame", S, MAGIC + req(1, "info"), [violation("INVALID_ARGUMENT")]),
        case("duplicate_hello", "a second HELLO", S, HELLO_FRAME + HELLO_FRAME[len(MAGIC):],
             [HELLO_EV, violation("INVALID_ARGUMENT")]),
        case("stream_ids_out_of_order", "REQUEST 3 then REQUEST 2", S, HELLO_FRAME + req(3, "info") + req(2, "info"),
             [HELLO_EV, {"event": "Request", "stream_id": 3}, violation("INVALID_ARGUMENT")]),
        case("stream_id_reused", "REQUEST 1 twice", S, HELLO_FRAME + req(1, "info") + req(1, "info"),
             [HELLO_EV, {"event": "Request", "stream_id": 1}, violation("INVALID_ARGUMENT")]),
        case("request_on_stream_0", "REQUEST on the connection stream", S, HELLO_FRAME + req(0, "info"),
             [HELLO_EV, violation("INVALID_ARGUMENT")]),
        case("stream_id_above_2_31", "REQUEST on stream 2^31", S, HELLO_FRAME + req(2**31, "info"),
             [HELLO_EV, violation("INVALID_ARGUMENT")]),
        case("ping_on_a_stream", "PING on stream 5", S, HELLO_FRAME + frame(PING, 5, pk([1, 2])),
             [HELLO_EV, violation("INVALID_ARGUMENT")]),
        case("reserved_bits", "reserved header field 0x0001", S, HELLO_FRAME + frame(PING, 0, pk([1, 2]), reserved=1),
             [HELLO_EV, violation("INVALID_ARGUMENT")]),
        case("wrong_direction", "DATA sent to a server", S, HELLO_FRAME + req(1, "info") + frame(DATA, 1, pk(1)),
             [HELLO_EV, {"event": "Request", "stream_id": 1}, violation("INVALID_ARGUMENT")]),
        case("credit_unopened_stream", "CREDIT for stream 9, never opened", S, HELLO_FRAME + frame(CREDIT, 9, pk(1)),
             [HELLO_EV, violation("INVALID_ARGUMENT")]),
        case("credit_zero", "CREDIT 0", S, HELLO_FRAME + req(1, "frames.subscribe") + frame(CREDIT, 1, pk(0)),
             [HELLO_EV, {"event": "Request", "stream_id": 1}, violation("INVALID_ARGUMENT")]),
        case("empty_payload", "PING without payload", S, HELLO_FRAME + frame(PING, 0, b""),
             [HELLO_EV, violation("INVALID_ARGUMENT")]),
        case("bad_params_refuse_the_stream", "params is not a map: that stream is refused, the connection goes on", S,
             HELLO_FRAME + req(1, "info", 5) + req(2, "info"),
             [HELLO_EV, {"event": "StreamError", "stream_id": 1, "code": STATUS["INVALID_ARGUMENT"]},
              {"event": "Request", "stream_id": 2}, "NEED_DATA"]),
        case("request_over_metadata_size", "a 9 KB request (> 8 KiB): that stream is refused", S,
             HELLO_FRAME + req(1, "params.set", big) + req(2, "info"),
             [HELLO_EV, {"event": "StreamError", "stream_id": 1, "code": STATUS["RESOURCE_EXHAUSTED"]},
              {"event": "Request", "stream_id": 2}, "NEED_DATA"]),
        case("too_many_streams", "101 open streams: the 101st is refused", S, HELLO_FRAME + many,
             [HELLO_EV] + [{"event": "Request", "stream_id": i} for i in range(1, 101)]
             + [{"event": "StreamError", "stream_id": 101, "code": STATUS["RESOURCE_EXHAUSTED"]}, "NEED_DATA"]),
    ]


def client_cases() -> list[dict]:
    C = "client"
    return [
        case("welcome", "magic + WELCOME", C, WELCOME_FRAME, [WELCOME_EV, "NEED_DATA"]),
        case("refused_unauthenticated", "magic + GOAWAY UNAUTHENTICATED instead of WELCOME", C,
             MAGIC + frame(GOAWAY, 0, pk({"code": 16, "message": "missing or wrong token", "last_stream_id": 0})),
             [{"event": "GoAway", "code": 16}]),
        case("unary_response", "DATA then END OK on stream 1", C,
             WELCOME_FRAME + frame(DATA, 1, pk({"a": 1})) + frame(END, 1, pk({"code": 0, "message": ""})),
             [WELCOME_EV, {"event": "Data", "stream_id": 1, "message": {"a": 1}},
              {"event": "End", "stream_id": 1, "code": 0}, "NEED_DATA"], opened=[1]),
        case("error_end", "END NOT_FOUND with details", C,
             WELCOME_FRAME + frame(END, 1, pk({"code": 5, "message": "no such parameter", "details": {"name": "x"}})),
             [WELCOME_EV, {"event": "End", "stream_id": 1, "code": 5, "message": "no such parameter",
                           "details": {"name": "x"}}, "NEED_DATA"], opened=[1]),
        case("data_after_end_is_dropped", "DATA for a stream that already ended (crossed a CANCEL)", C,
             WELCOME_FRAME + frame(END, 1, pk({"code": 0, "message": ""})) + frame(DATA, 1, pk(1)) + frame(DATA, 2, pk(2)),
             [WELCOME_EV, {"event": "End", "stream_id": 1}, {"event": "Data", "stream_id": 2, "message": 2}, "NEED_DATA"],
             opened=[1, 2]),
        case("pong", "PONG [id, t1, t2, t3]", C, WELCOME_FRAME + frame(PONG, 0, pk([1, 100, 150, 160])),
             [WELCOME_EV, {"event": "Pong", "ping_id": 1, "t1_ns": 100, "t2_ns": 150, "t3_ns": 160}, "NEED_DATA"]),
        case("server_bad_magic", "not a facemocap server", C, b"SSH-2.0-OpenSSH_9.6\r\n", [violation("INVALID_ARGUMENT")]),
        case("data_before_welcome", "DATA before WELCOME", C, MAGIC + frame(DATA, 1, pk(1)), [violation("INVALID_ARGUMENT")],
             opened=[1]),
        case("welcome_unsupported_version", "server picked version 2", C,
             MAGIC + frame(WELCOME, 0, pk({"version": 2, "server": "x", "limits": {}, "clock": {}})),
             [violation("FAILED_PRECONDITION")]),
        case("data_unopened_stream", "DATA on stream 5, never opened", C, WELCOME_FRAME + frame(DATA, 5, pk(1)),
             [WELCOME_EV, violation("INVALID_ARGUMENT")], opened=[1]),
        case("end_without_code", "END {message} without code", C, WELCOME_FRAME + frame(END, 1, pk({"message": "x"})),
             [WELCOME_EV, violation("INVALID_ARGUMENT")], opened=[1]),
        case("request_to_a_client", "REQUEST sent to a client", C, WELCOME_FRAME + req(1, "info"),
             [WELCOME_EV, violation("INVALID_ARGUMENT")]),
        case("oversized_frame", "DATA announcing 5 MiB (> the client's 4 MiB)", C,
             WELCOME_FRAME + struct.pack(">BBHII", DATA, 0, 0, 1, 5 << 20), [WELCOME_EV, violation("RESOURCE_EXHAUSTED")],
             opened=[1]),
        case("server_closes_mid_frame", "EOF inside a DATA frame", C, WELCOME_FRAME + frame(DATA, 1, pk("abcdef"))[:-2],
             [WELCOME_EV, violation("DATA_LOSS")], eof=True, opened=[1]),
    ]


def main() -> None:
    out = {"protocol": 1, "spec": "docs/protocol.md", "status_names": STATUS,
           "cases": server_cases() + client_cases()}
    path = Path(__file__).with_name("protocol-v1.json")
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {len(out['cases'])} cases to {path}")


if __name__ == "__main__":
    main()
