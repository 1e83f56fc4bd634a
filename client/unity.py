"""The OpenVHead-compatible Unity bridge: frames -> 11-field text messages -> Unity's TCP server.

The seed's Unity scene (``SocketServer.cs``) is a TCP *server* on 127.0.0.1:1755; the tracker is its
client. One message per frame, ASCII, 11 numbers joined by ``:``, no terminator:

    tx:ty:tz:w:x:y:z:leftEyeWid:rightEyeWid:mouthWid:mouthLen

The receiver treats each ``Receive()`` (1024-byte buffer) as exactly one message, so framing is ours
to get right: one ``send`` per message, TCP_NODELAY, and never two messages closer than one receiver
frame (``UnityOptions.max_rate_hz``). Numbers are formatted with ``format`` (``.`` decimals whatever
the locale, fixed notation, never ``nan``/``inf``/exponents).

Three separable pieces, so tests can drive each with hand-made frames:

* ``UnityEncoder``: Frame -> message bytes (or None: no face, nothing is sent, as the seed).
* ``UnityLink``: message bytes -> the socket. Waits for Unity with backoff, reconnects when it goes
  away, never blocks on a receiver that stopped reading (drops instead), logs state changes once.
* ``run_unity_bridge``: the daemon subscription (``bridges.daemon_frames``) feeding the two.
"""

from __future__ import annotations

import logging
import math
import select
import socket
import threading
import time
from dataclasses import dataclass, replace
from typing import Callable, Iterable

import numpy as np

from facemocap.protocol.frame import Frame
from facemocap.server.features import OPENVHEAD_NAMES, openvhead_measures
from facemocap.server.pose import (
    FACE_MODEL_MM, SEED_MODEL_POINTS, continuous_quaternion, quaternion_from_rvec, seed_pose)

log = logging.getLogger("facemocap.bridge.unity")

DEFAULT_UNITY_HOST = "127.0.0.1"
DEFAULT_UNITY_PORT = 1755
UNITY_FIELDS = ["image_size", "landmarks", "pose", "features"]  # all it reads (the daemon sends only these)
UNITY_RECEIVE_BUFFER = 1024   # SocketServer.cs reads into a 1024-byte buffer: a message must fit
_MAX_ABS = 1e9                # beyond this a number is not a pose (and would blow the fixed format up)

# The daemon's filtered pose is in millimetres; the seed's model (and so Unity's position = -t/1000)
# uses its own units. Scale by the ratio of the two models' outer-eye-corner distances.
SEED_UNITS_PER_MM = float(np.linalg.norm(SEED_MODEL_POINTS[3] - SEED_MODEL_POINTS[2])
                          / np.linalg.norm(np.subtract(FACE_MODEL_MM[45], FACE_MODEL_MM[36])))


# --- the seed's PD "mass" smoothing and blink dead-zone (ParameterServer.cs), optional on our side ---

@dataclass(frozen=True)
class MassParams:
    """The seed's "mass" controller: the measure is the desired position of a mass pushed by an
    incomplete-derivative PD force. Defaults are the seed's (its mouth; eyes use ALPHA 0.8, see
    ``UnityOptions.eye_alpha``). Keep KD**2 > 4*M*KP (overdamped), as the seed's README says."""

    T: float = 0.1      # time step of the simulated system (s); one step per message sent
    ALPHA: float = 0.7  # incomplete-derivative coefficient (low-pass on the D term), 0..1
    KP: float = 0.04    # proportional gain
    KD: float = 1.0     # derivative gain
    M: float = 1.0      # mass (the seed uses 1 for its head model, 4 for the eyes of its avatar)

    def __post_init__(self):
        if self.T <= 0 or self.M <= 0 or not 0 <= self.ALPHA < 1:
            raise ValueError("mass smoothing needs T > 0, M > 0 and 0 <= ALPHA < 1")


class MassFilter:
    """One channel of the seed's controller (mode 1). Starts at the first value it is given."""

    def __init__(self, params: MassParams):
        self.p = params
        self.x: float | None = None
        self.v = self.e_1 = self.d_1 = 0.0

    def __call__(self, target: float) -> float:
        p = self.p
        if self.x is None:
            self.x = float(target)
            return self.x
        e = target - self.x
        d = (1 - p.ALPHA) * p.KD * (e - self.e_1) / p.T + p.ALPHA * self.d_1
        force = p.KP * e + d
        self.e_1, self.d_1 = e, d
        self.v += force / p.M * p.T
        self.x = max(self.x + self.v * p.T, 0.0)  # the seed clamps the position at 0
        return self.x

    def hold(self, value: float) -> float:
        """Dead-zone: the seed sets the output (and so the next step's start) without stepping."""
        self.x = value
        return value


# --- frames -> messages -------------------------------------------------------------------------

@dataclass
class UnityOptions:
    host: str = DEFAULT_UNITY_HOST
    port: int = DEFAULT_UNITY_PORT
    max_rate_hz: float = 60.0         # never two messages closer than 1/max_rate_hz (receiver frames)
    pose: str = "seed"                # "seed": the original's six-point model (SQPnP); "filtered": the daemon's
    # The seed's w = cos(theta/2) >= 0 makes q flip to -q whenever the head pitches through level
    # (w = 0 there, because frontal is pi about x); a receiver that filters q per component then swings
    # through zero. True keeps q in one hemisphere (same rotations). The filtered pose always does.
    continuous_quaternion: bool = False
    smoothing: MassParams | None = None   # None: send raw measures (Unity's scene smooths them itself)
    eye_alpha: float = 0.8            # the seed's ALPHA for the two eye channels
    blink_threshold: float | None = None  # eye value below this is sent as closed_value (seed: 0.05)
    closed_value: float = 0.01
    connect_timeout_s: float = 1.0
    backoff_s: tuple[float, float] = (0.25, 5.0)   # first retry, longest wait between retries

    def __post_init__(self):
        if self.pose not in ("seed", "filtered"):
            raise ValueError(f"pose must be 'seed' or 'filtered', not {self.pose!r}")
        if not self.max_rate_hz > 0:
            raise ValueError("max_rate_hz must be > 0")
        if not 0 < self.port < 65536:
            raise ValueError(f"bad Unity port {self.port}")


def _number(x: float, decimals: int) -> str:
    # format() never consults the locale (only the 'n' presentation does): '.' decimals always.
    return format(x, f".{decimals}f")


def format_message(translation: Iterable[float], quaternion_wxyz: Iterable[float],
                   measures: Iterable[float]) -> bytes:
    """The 11-field message. Translation and measures with 6 decimals, the quaternion with 4 (the
    seed rounded it to 4). Raises ValueError on a non-finite or absurd value (never sent)."""
    t, q, m = list(translation), list(quaternion_wxyz), list(measures)
    if (len(t), len(q), len(m)) != (3, 4, 4):
        raise ValueError("a Unity message is 3 translation, 4 quaternion and 4 measure numbers")
    values = [float(v) for v in (*t, *q, *m)]
    if not all(math.isfinite(v) and abs(v) < _MAX_ABS for v in values):
        raise ValueError(f"non-finite or out-of-range value in {values}")
    fields = [_number(v, 6) for v in values[:3]] + [_number(v, 4) for v in values[3:7]] \
        + [_number(v, 6) for v in values[7:]]
    return ":".join(fields).encode("ascii")


class UnityEncoder:
    """Frame -> message bytes, or None when the frame has no face (or no usable pose)."""

    def __init__(self, options: UnityOptions | None = None):
        self.options = o = options or UnityOptions()
        self._filters: dict[str, MassFilter] = {}
        if o.smoothing is not None:
            eye = replace(o.smoothing, ALPHA=o.eye_alpha)
            self._filters = {n: MassFilter(eye if "Eye" in n else o.smoothing) for n in OPENVHEAD_NAMES}
        self._warned: set[str] = set()
        self._last_q: tuple[float, float, float, float] | None = None

    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            log.warning(text)

    def pose(self, frame: Frame) -> tuple[np.ndarray, tuple[float, float, float, float]]:
        """(translation in the seed model's units, quaternion w-first)."""
        if self.options.pose == "filtered":
            if frame.pose is None:
                raise ValueError("frame has no pose")
            return np.asarray(frame.pose.translation) * SEED_UNITS_PER_MM, tuple(frame.pose.quaternion)
        if frame.landmarks is None:
            raise ValueError("frame has no landmarks for the seed pose")
        rvec, tvec = seed_pose(frame.landmarks, frame.image_size)
        q = quaternion_from_rvec(rvec)
        if self.options.continuous_quaternion:
            q = self._last_q = continuous_quaternion(q, self._last_q)
        return tvec, q

    def measures(self, frame: Frame) -> list[float]:
        """The four OpenVHead measures: the daemon's when it sent them, else computed from landmarks."""
        feats = frame.features
        if all(n in feats and math.isfinite(feats[n]) for n in OPENVHEAD_NAMES):
            values = {n: feats[n] for n in OPENVHEAD_NAMES}
        elif frame.landmarks is not None:
            values = openvhead_measures(frame.landmarks)
        else:
            raise ValueError("frame has neither the OpenVHead measures nor landmarks")
        o = self.options
        out = []
        for name in OPENVHEAD_NAMES:
            v = float(values[name])
            f = self._filters.get(name)
            if o.blink_threshold is not None and "Eye" in name and v < o.blink_threshold:
                v = f.hold(o.closed_value) if f else o.closed_value
            elif f:
                v = f(v)
            out.append(v)
        return out

    def encode(self, frame: Frame) -> bytes | None:
        if not frame.face:
            return None
        try:
            t, q = self.pose(frame)
            return format_message(t, q, self.measures(frame))
        except (ValueError, ArithmeticError) as e:  # a degenerate frame is skipped, never sent half-made
            self._warn_once(type(e).__name__, f"skipping frames Unity cannot use ({e}); said once")
            return None


# --- messages -> socket ---------------------------------------------------------------------------

@dataclass
class LinkStats:
    sent: int = 0
    dropped_not_connected: int = 0
    dropped_stalled: int = 0     # Unity connected but not reading: latest-wins, we drop
    connects: int = 0
    disconnects: int = 0


class UnityLink:
    """The TCP client of Unity's server. ``send`` never blocks longer than one rate-cap interval
    (plus ``connect_timeout_s`` on a connect attempt), whatever Unity does."""

    def __init__(self, options: UnityOptions | None = None, *,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep):
        self.options = options or UnityOptions()
        self.stats = LinkStats()
        self._clock, self._sleep = clock, sleep
        self._sock: socket.socket | None = None
        self._pending = b""              # unsent tail of a partly written message (finished first)
        self._next_slot = 0.0            # earliest time the next message may go
        self._next_attempt = 0.0
        self._backoff = self.options.backoff_s[0]
        self._state = "idle"
        self._stalled_since_drops = 0

    @property
    def address(self) -> str:
        return f"{self.options.host}:{self.options.port}"

    @property
    def connected(self) -> bool:
        return self._sock is not None

    def _set_state(self, state: str, text: str, level: int = logging.INFO) -> None:
        if state != self._state:
            self._state = state
            log.log(level, text)

    def _connect(self) -> None:
        o = self.options
        try:
            sock = socket.create_connection((o.host, o.port), timeout=o.connect_timeout_s)
        except OSError as e:
            self._next_attempt = self._clock() + self._backoff
            self._backoff = min(self._backoff * 2, o.backoff_s[1])
            self._set_state("waiting", f"waiting for Unity at {self.address} ({e.strerror or e}); "
                            "retrying with backoff. Is the scene playing and its socket server started?")
            return
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        # A small send buffer bounds the backlog a stalled receiver later reads as coalesced messages.
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 8192)
        sock.setblocking(False)
        self._sock, self._pending = sock, b""
        self._backoff = o.backoff_s[0]
        self.stats.connects += 1
        self._set_state("connected", f"connected to Unity at {self.address}")

    def _disconnect(self, why: str) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            except OSError:
                pass
            self._sock = None
            self.stats.disconnects += 1
        self._pending = b""
        self._next_attempt = self._clock() + self.options.backoff_s[0]
        self._set_state("waiting", f"lost Unity at {self.address} ({why}); waiting for it to come back",
                        logging.WARNING)

    def _peer_closed(self) -> bool:
        """Unity never sends, so a readable socket means it closed (EOF) or reset."""
        readable, _, _ = select.select([self._sock], [], [], 0)
        if not readable:
            return False
        try:
            return self._sock.recv(4096) == b""
        except BlockingIOError:
            return False
        except OSError:
            return True

    def _write(self, data: bytes) -> int:
        try:
            return self._sock.send(data)
        except (BlockingIOError, InterruptedError):
            return 0

    def send(self, msg: bytes) -> bool:
        """Send one message; True if it was written (a tail the kernel did not take is finished before
        anything else). False: dropped, because Unity is absent or not reading; its scene keeps
        applying the last values it read."""
        if len(msg) > UNITY_RECEIVE_BUFFER:
            raise ValueError(f"message of {len(msg)} bytes exceeds Unity's {UNITY_RECEIVE_BUFFER}-byte read")
        now = self._clock()
        if self._sock is None:
            if now < self._next_attempt:
                self.stats.dropped_not_connected += 1
                return False
            self._connect()
            if self._sock is None:
                self.stats.dropped_not_connected += 1
                return False
            now = self._clock()
        wait = self._next_slot - now
        if wait > 0:
            self._sleep(wait)
            now = self._clock()
        try:
            if self._peer_closed():
                self._disconnect("connection closed by Unity")
                self.stats.dropped_not_connected += 1
                return False
            if self._pending:                      # finish the message Unity has half of
                n = self._write(self._pending)
                self._pending = self._pending[n:]
                if self._pending:
                    return self._drop_stalled()
            n = self._write(msg)
        except OSError as e:
            self._disconnect(e.strerror or str(e))
            self.stats.dropped_not_connected += 1
            return False
        if n == 0:
            return self._drop_stalled()
        self._pending = msg[n:]
        self._next_slot = now + 1.0 / self.options.max_rate_hz
        if self._state == "stalled":
            self._set_state("connected", f"Unity is reading again ({self._stalled_since_drops} frames dropped)")
        self._stalled_since_drops = 0
        self.stats.sent += 1
        return True

    def _drop_stalled(self) -> bool:
        self.stats.dropped_stalled += 1
        self._stalled_since_drops += 1
        self._set_state("stalled", f"Unity at {self.address} is not reading; dropping frames until it does",
                        logging.WARNING)
        return False

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        self._state = "idle"


def run_unity_bridge(daemon_host: str, daemon_port: int, options: UnityOptions | None = None,
                     stop: threading.Event | None = None, frames: Iterable[Frame] | None = None,
                     token: str | None = None) -> LinkStats:
    """Subscribe to the daemon (latest-wins) and feed Unity until ``stop`` is set (or ``frames`` ends).
    ``frames`` replaces the subscription (tests, recordings)."""
    options = options or UnityOptions()
    from facemocap.client.bridges import run_bridge   # bridges.py imports this module
    return run_bridge(UnityEncoder(options).encode, UnityLink(options), UNITY_FIELDS, daemon_host, daemon_port,
                      token=token, stop=stop, frames=frames)
