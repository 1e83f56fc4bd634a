"""The sans-IO protocol (protocol/connection.py): conformance vectors, properties, fuzzing."""

from __future__ import annotations

import dataclasses
import json
import random
import struct
from pathlib import Path

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from facemocap.protocol.connection import (
    CLIENT, CLOSED, HEADER_SIZE, MAGIC, NEED_DATA, SERVER, Connection, ConnectionClosed, Data, End, GoAway, Hello,
    Kind, Ping, Pong, ProtocolUsageError, Request, StreamError, Violation, Welcome, check_token, choose_version)
from facemocap.protocol.frame import N_LANDMARKS, Frame, FrameCodec, Pose
from facemocap.protocol.status import RpcError, StatusCode, status_name

VECTORS = json.loads((Path(__file__).parent / "vectors" / "protocol-v1.json").read_text())


def drain(conn: Connection) -> list:
    """Every event until the connection needs data or is closed (NEED_DATA itself is not listed)."""
    events = []
    while True:
        ev = conn.next_event()
        if ev is NEED_DATA or ev is CLOSED:
            return events
        events.append(ev)


def as_dict(ev) -> dict | str:
    d = dataclasses.asdict(ev)
    d["event"] = type(ev).__name__
    if isinstance(ev, Violation):
        d["name"] = status_name(ev.code)
    return d


def receiver(case: dict) -> Connection:
    conn = Connection(SERVER if case["role"] == "server" else CLIENT)
    for _ in case.get("opened_streams", []):
        conn.send_request("info")
    return conn


def run_vector(case: dict, chunks) -> list:
    conn = receiver(case)
    out = []
    for chunk in chunks:
        conn.receive_data(chunk)
        out += drain(conn)
    if case["eof"]:
        conn.receive_data(b"")
        out += drain(conn)
    got = [as_dict(e) for e in out]
    if not conn.closed:
        got.append("NEED_DATA")
    return got


def matches(got: list, expect: list) -> bool:
    if len(got) != len(expect):
        return False
    for g, e in zip(got, expect):
        if isinstance(e, str) or isinstance(g, str):
            if g != e:
                return False
        elif any(g.get(k) != v for k, v in e.items()):
            return False
    return True


@pytest.mark.parametrize("case", VECTORS["cases"], ids=[c["name"] for c in VECTORS["cases"]])
def test_conformance_vector(case):
    data = bytes.fromhex(case["input_hex"])
    one_chunk = run_vector(case, [data])
    assert matches(one_chunk, case["expect"]), (case["description"], one_chunk)
    byte_by_byte = run_vector(case, [data[i:i + 1] for i in range(len(data))])
    assert matches(byte_by_byte, case["expect"]), (case["description"], byte_by_byte)


def test_vectors_cover_the_issue_list():
    names = {c["name"] for c in VECTORS["cases"]}
    assert {"truncated_payload", "oversized_before_handshake", "http_request", "unknown_kind", "bad_msgpack",
            "stream_ids_out_of_order"} <= names


# ---- a handshaken pair ---------------------------------------------------------------------------

def pair() -> tuple[Connection, Connection]:
    client, server = Connection(CLIENT), Connection(SERVER)
    server.receive_data(client.send_hello(token="t", client="test"))
    assert isinstance(drain(server)[0], Hello)
    client.receive_data(server.send_welcome("srv", {"monotonic_ns": 1, "wall_ns": 2}))
    assert isinstance(drain(client)[0], Welcome)
    return client, server


def test_unary_round_trip_and_stream_bookkeeping():
    client, server = pair()
    sid, data = client.send_request("params.set", {"a": 1}, timeout_ms=100)
    server.receive_data(data)
    (req,) = drain(server)
    assert isinstance(req, Request) and req.params == {"a": 1} and req.timeout_ms == 100
    client.receive_data(server.send_data(sid, {"a": 1}) + server.send_end(sid))
    d, e = drain(client)
    assert isinstance(d, Data) and d.message == {"a": 1} and isinstance(e, End) and e.code == 0
    assert sid not in client.open_streams and sid not in server.open_streams
    with pytest.raises(ProtocolUsageError):
        server.send_data(sid, 1)       # closed: a bug in our code, raised locally


def test_ping_pong_gives_rtt_and_offset():
    client, server = pair()
    _, data = client.send_ping(1_000)                  # t1 on the client's clock
    server.receive_data(data)
    (ping,) = drain(server)
    assert isinstance(ping, Ping)
    client.receive_data(server.send_pong(ping, 5_000 + 400, 5_000 + 450))   # server clock runs 4_000 ahead
    (pong,) = drain(client)
    assert isinstance(pong, Pong)
    t4 = 1_000 + 1_000
    assert pong.rtt_ns(t4) == 1_000 - 50
    assert pong.offset_ns(t4) == ((5_400 - 1_000) + (5_450 - 2_000)) // 2


def test_goaway_carries_status():
    client, server = pair()
    client.receive_data(server.send_goaway(StatusCode.UNAVAILABLE, "server shutting down"))
    (ev,) = drain(client)
    assert isinstance(ev, GoAway) and ev.code == StatusCode.UNAVAILABLE and client.closed
    assert client.next_event() is CLOSED


def test_token_check_and_version_choice():
    assert check_token(None, None) and check_token("a", "a")
    assert not check_token("a", "b") and not check_token("a", None) and not check_token("a", 5)
    assert choose_version([1, 2]) == 1 and choose_version([2]) is None


def test_status_codes_are_grpcs():
    assert [c.value for c in StatusCode] == list(range(17))
    assert StatusCode(16).name == "UNAUTHENTICATED" and StatusCode(8).name == "RESOURCE_EXHAUSTED"
    assert status_name(99) == "UNKNOWN(99)"
    assert str(RpcError(5, "x")) == "NOT_FOUND: x"


# ---- properties ----------------------------------------------------------------------------------

msgpack_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**63, 2**64 - 1) | st.floats(allow_nan=False) | st.text(max_size=20)
    | st.binary(max_size=40),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(msgpack_values, min_size=1, max_size=8), st.data())
def test_any_split_of_the_byte_stream_gives_the_same_events(messages, data):
    sids = []
    stream = bytearray()
    c2, s2 = pair()
    for m in messages:
        sid, req = c2.send_request("echo")
        s2.receive_data(req)
        drain(s2)
        sids.append(sid)
        stream += s2.send_data(sid, m)
    for sid in sids:
        stream += s2.send_end(sid)
    stream = bytes(stream)

    def events_for(chunks):
        c, _ = pair()
        for _ in sids:
            c.send_request("echo")
        out = []
        for ch in chunks:
            c.receive_data(ch)
            out += drain(c)
        return out

    whole = events_for([stream])
    assert [e.message for e in whole if isinstance(e, Data)] == messages
    assert sum(isinstance(e, End) for e in whole) == len(messages)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=12)))
    pieces = [stream[a:b] for a, b in zip([0] + cuts, cuts + [len(stream)]) if b > a]   # b"" would mean EOF
    assert events_for(pieces) == whole
    assert events_for([stream[i:i + 1] for i in range(len(stream))]) == whole


finite = st.floats(-1e4, 1e4, allow_nan=False, width=32)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**62), st.booleans(), st.lists(finite, min_size=2 * N_LANDMARKS, max_size=2 * N_LANDMARKS),
       st.lists(finite, min_size=14, max_size=14), st.lists(st.floats(0, 1), min_size=3, max_size=3),
       st.lists(st.sampled_from(["blink", "wink_left"]), max_size=2))
def test_frame_round_trip(frame_id, face, pts, pose, feats, events):
    codec = FrameCodec(["a", "b", "c"], ["detect"])
    f = Frame(frame_id=frame_id, t_capture_ns=frame_id + 1, t_processed_ns=frame_id + 2, t_published_ns=frame_id + 3,
              face=face, image_size=(640, 480), landmarks=np.array(pts, np.float32).reshape(N_LANDMARKS, 2),
              pose=Pose(np.array(pose[0:3]), tuple(pose[3:7]), tuple(pose[7:10]), np.array(pose[10:13]), pose[13]),
              features=dict(zip("abc", feats)), events=events,
              timings_ms={"detect": 1.5})
    g = codec.decode(codec.encode(f))
    assert (g.frame_id, g.face, g.t_published_ns, g.events) == (frame_id, face, frame_id + 3, events)
    np.testing.assert_array_equal(g.landmarks, f.landmarks)
    assert g.pose.to_wire() == f.pose.to_wire()                  # float64 on the wire: exact
    assert g.features == pytest.approx(f.features) and g.timings_ms == {"detect": 1.5}


# ---- fuzzing -------------------------------------------------------------------------------------

def valid_client_stream() -> bytes:
    c = Connection(CLIENT)
    out = c.send_hello(token=None, client="fuzz")
    for method in ("describe", "frames.subscribe", "info"):
        out += c.send_request(method, {"credits": 2})[1]
    out += c.send_credit(2, 3) + c.send_ping(5)[1] + c.send_cancel(2)
    return out


def valid_server_stream() -> bytes:
    s = Connection(SERVER)
    s.open_streams.update({1, 2})
    s.last_stream_id = 2
    out = s.send_welcome("fuzz", {"monotonic_ns": 1, "wall_ns": 2})
    out += s.send_data(1, {"x": [1, 2, 3]}) + s.send_end(1)
    codec = FrameCodec(["a"], ["s"])
    out += s.send_data_raw(2, codec.encode(Frame(1, 2, face=True, landmarks=np.zeros((68, 2), np.float32))))
    return out + s.send_goaway(14, "bye")


def fuzz_one(role, data: bytes, chunk: int) -> list:
    conn = Connection(role)
    if role is CLIENT:
        conn.send_request("a")
        conn.send_request("b")
    events = []
    for i in range(0, len(data), chunk):
        conn.receive_data(data[i:i + chunk])
        events += drain(conn)
        # never holds more than one frame's limit (plus one chunk) of unparsed bytes
        assert conn.buffered <= HEADER_SIZE + conn.limits.max_frame_size + len(MAGIC) + chunk
    conn.receive_data(b"")
    events += drain(conn)
    assert conn.closed and conn.next_event() is CLOSED
    assert isinstance(events[-1], (Violation, ConnectionClosed, GoAway)) if events else True
    return events


@pytest.mark.parametrize("role", [SERVER, CLIENT], ids=["server", "client"])
def test_fuzz_random_bytes_never_raise(role):
    rng = random.Random(1234)
    for _ in range(400):
        n = rng.choice([1, 7, 12, 20, 100, 2000])
        prefix = MAGIC if rng.random() < 0.7 else b""
        fuzz_one(role, prefix + rng.randbytes(n), rng.choice([1, 3, 64, 4096]))


@pytest.mark.parametrize("role", [SERVER, CLIENT], ids=["server", "client"])
def test_fuzz_mutated_valid_streams_end_with_a_status(role):
    rng = random.Random(99)
    base = valid_client_stream() if role is SERVER else valid_server_stream()
    statuses = set()
    for _ in range(1500):
        data = bytearray(base)
        for _ in range(rng.randint(1, 4)):
            if not data:
                break
            op = rng.random()
            i = rng.randrange(len(data))
            if op < 0.5:
                data[i] = rng.randrange(256)
            elif op < 0.7:
                del data[i:i + rng.randint(1, 8)]
            elif op < 0.85:
                data[i:i] = rng.randbytes(rng.randint(1, 8))
            else:
                data = data[:i]
        events = fuzz_one(role, bytes(data), rng.choice([1, 5, 4096]))
        statuses |= {e.code for e in events if isinstance(e, (Violation, StreamError))}
    # mutations hit many different checks, each reported as a status
    assert {StatusCode.INVALID_ARGUMENT, StatusCode.RESOURCE_EXHAUSTED, StatusCode.DATA_LOSS} <= statuses


def test_deeply_nested_msgpack_is_a_status_not_a_crash():
    c = Connection(SERVER)
    payload = b"\x91" * 5000 + b"\xc0"    # 5000 nested one-element arrays
    c.receive_data(MAGIC + struct.pack(">BBHII", Kind.HELLO, 0, 0, 0, len(payload)) + payload)
    (ev,) = drain(c)
    assert isinstance(ev, Violation)
