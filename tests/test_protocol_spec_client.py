"""A minimal client written from docs/protocol.md alone (section 5): struct + msgpack + a socket, none of
facemocap's protocol code. If this passes, the document is enough to implement a client."""

from __future__ import annotations

import socket
import struct

import msgpack
import numpy as np

from facemocap.protocol.frame import FrameCodec
from facemocap.server.transport import DUMMY_FEATURES, DUMMY_STAGES, DummyPublisher, FrameServer, ServerOptions

MAGIC = b"\x89FMP\r\n\x1a\n"
HEADER = ">BBHII"                      # kind, flags, reserved, stream id, length
HELLO, WELCOME, REQUEST, DATA, END, CANCEL, CREDIT, PING, PONG, GOAWAY = range(1, 11)
MY_LIMIT = 4 * 1024 * 1024


class SpecClient:
    def __init__(self, port: int):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.buf = b""

    def send(self, kind: int, stream: int, obj=None, raw: bytes | None = None, prefix: bytes = b"") -> None:
        payload = raw if raw is not None else msgpack.packb(obj, use_bin_type=True)
        self.sock.sendall(prefix + struct.pack(HEADER, kind, 0, 0, stream, len(payload)) + payload)  # one write

    def read(self, n: int) -> bytes:
        while len(self.buf) < n:
            chunk = self.sock.recv(65536)
            assert chunk, "server closed"
            self.buf += chunk
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def frame(self):
        kind, _flags, reserved, stream, length = struct.unpack(HEADER, self.read(12))
        assert reserved == 0 and length <= MY_LIMIT        # refuse before reading the payload
        return kind, stream, msgpack.unpackb(self.read(length), raw=False)


def test_a_client_written_from_the_spec_alone():
    server = FrameServer(ServerOptions(port=0), codec=FrameCodec(DUMMY_FEATURES, DUMMY_STAGES)).start()
    try:
        with DummyPublisher(server, fps=100):
            c = SpecClient(server.port)
            c.send(HELLO, 0, {"versions": [1], "token": None, "client": "spec"}, prefix=MAGIC)
            assert c.read(8) == MAGIC
            kind, stream, welcome = c.frame()
            assert (kind, stream, welcome["version"]) == (WELCOME, 0, 1)
            assert {"monotonic_ns", "wall_ns"} <= set(welcome["clock"])

            c.send(REQUEST, 1, {"method": "describe", "params": {}})
            kind, stream, describe = c.frame()
            assert (kind, stream) == (DATA, 1)
            assert c.frame()[0::2] == (END, {"code": 0, "message": ""})
            names = describe["frame"]["feature_names"]
            fields = describe["frame"]["fields"]

            c.send(REQUEST, 2, {"method": "frames.subscribe", "params": {"credits": 2}})
            ids = []
            while len(ids) < 5:
                kind, stream, msg = c.frame()
                assert (kind, stream) == (DATA, 2)
                frame = dict(zip(fields, msg))
                landmarks = np.frombuffer(frame["landmarks"], "<f4").reshape(68, 2)
                features = dict(zip(names, struct.unpack(f"<{len(names)}f", frame["features"])))
                assert landmarks.shape == (68, 2) and set(features) == set(DUMMY_FEATURES)
                qw, qx, qy, qz = struct.unpack("<14d", frame["pose"])[3:7]
                assert abs(qw * qw + qx * qx + qy * qy + qz * qz - 1) < 1e-9      # a unit quaternion
                ids.append(frame["frame_id"])
                c.send(CREDIT, 2, 1)
            assert ids == sorted(ids)

            c.send(PING, 0, [1, 1000])
            while True:                     # frames may still arrive before the PONG
                kind, stream, msg = c.frame()
                if kind == PONG:
                    break
            assert msg[:2] == [1, 1000] and msg[2] <= msg[3]
            c.send(CANCEL, 2, raw=b"")
            c.send(GOAWAY, 0, {"code": 0, "message": "bye", "last_stream_id": 0})
            c.sock.close()
    finally:
        server.close()
