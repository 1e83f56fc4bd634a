"""The VMC bridge: frames -> one OSC bundle per frame over UDP (VSeeFace, Warudo, VMagicMirror, EVMC4U).

Each bundle holds, in this order:

* ``/VMC/Ext/Blend/Val (s name, f value)`` for every ARKit-named feature the daemon sent (clamped to
  0..1), then the VRM presets ``Blink_L``, ``Blink_R``, ``A``, ``I``, ``U``, ``E``, ``O`` derived from them;
* ``/VMC/Ext/Blend/Apply``;
* ``/VMC/Ext/Bone/Pos (s "Head", f px, py, pz, qx, qy, qz, qw)`` in Unity's left-handed frame;
* ``/VMC/Ext/OK (i 1)`` and ``/VMC/Ext/T (f seconds since the bridge started)``.

Frames without a face send nothing (receivers keep the last values). UDP never blocks on a receiver,
so this bridge cannot slow anything down; it also never coalesces (one datagram per bundle).

Axes (docs/bridges.md has the derivation). OpenCV's camera frame is right-handed, x right, y down,
z forward; the pose is camera-from-model, the model being x = image right (the face's left), y up, z out
of the face. A face looking into the camera has R = diag(1, -1, -1) (``pose.FRONTAL``). The head's
rotation relative to that neutral is H = FRONTAL^T R, in the model's axes (face's left, up, forward).
Unity's avatar axes are x = the avatar's right, y up, z forward (left-handed), so mapping the face's
left to -x is a reflection S = diag(-1, 1, 1): the Unity rotation is S H S, i.e. for H's quaternion
(w, x, y, z) Unity gets (w, x, -y, -z). The result is anatomical, not mirrored: the avatar turns to its
own left when the user turns to theirs (receivers mirror the view if they want). The position, when
sent, is the nose tip in metres in the same axes: (-tx, -ty, -tz)/1000 with t in the camera frame.
"""

from __future__ import annotations

import logging
import math
import socket
import threading
import time
from dataclasses import dataclass
from typing import Callable, Iterable

import cv2
import numpy as np

from facemocap.client import osc
from facemocap.protocol.frame import Frame
from facemocap.server.pose import FRONTAL

log = logging.getLogger("facemocap.bridge.vmc")

DEFAULT_VMC_HOST = "127.0.0.1"
DEFAULT_VMC_PORT = 39539   # the VMC "marionette" port; performers take assistants on 39540
VMC_FIELDS = ["pose", "features"]  # all it reads (the daemon sends only these)

# Apple ARKit's 52 blendshape names (ARFaceAnchor.BlendShapeLocation): the lingua franca receivers
# map by name. Any feature of the frame with one of these names is forwarded as is.
ARKIT_52 = (
    "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
    "cheekPuff", "cheekSquintLeft", "cheekSquintRight",
    "eyeBlinkLeft", "eyeBlinkRight", "eyeLookDownLeft", "eyeLookDownRight", "eyeLookInLeft",
    "eyeLookInRight", "eyeLookOutLeft", "eyeLookOutRight", "eyeLookUpLeft", "eyeLookUpRight",
    "eyeSquintLeft", "eyeSquintRight", "eyeWideLeft", "eyeWideRight",
    "jawForward", "jawLeft", "jawOpen", "jawRight",
    "mouthClose", "mouthDimpleLeft", "mouthDimpleRight", "mouthFrownLeft", "mouthFrownRight",
    "mouthFunnel", "mouthLeft", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthPressLeft",
    "mouthPressRight", "mouthPucker", "mouthRight", "mouthRollLower", "mouthRollUpper",
    "mouthShrugLower", "mouthShrugUpper", "mouthSmileLeft", "mouthSmileRight", "mouthStretchLeft",
    "mouthStretchRight", "mouthUpperUpLeft", "mouthUpperUpRight", "noseSneerLeft", "noseSneerRight",
    "tongueOut",
)
_ARKIT = frozenset(ARKIT_52)
VRM_PRESETS = ("Blink_L", "Blink_R", "A", "I", "U", "E", "O")


def _clamp01(v: float) -> float:
    return min(max(v, 0.0), 1.0)


def vrm_presets(arkit: dict[str, float]) -> dict[str, float]:
    """VRM 0.x presets from ARKit values (each 0..1; missing ones count as 0).

    Blinks are the ARKit blinks (the face's left and right, as VRM's Blink_L/Blink_R). The five
    vowels split the mouth by how open it is (jawOpen), how rounded (max of pucker and funnel) and how
    spread (smile/stretch): A open, E open and spread, O open and rounded, I closed and spread, U closed
    and rounded (rounding wins over spreading). A + E + O = open and I + U <= 1 - open, so a wide-open mouth never gets two full vowels at once.
    """
    g = lambda n: _clamp01(arkit.get(n, 0.0))  # noqa: E731
    open_ = g("jawOpen")
    rounded = max(g("mouthPucker"), g("mouthFunnel"))
    spread = max((g("mouthSmileLeft") + g("mouthSmileRight")) / 2,
                 (g("mouthStretchLeft") + g("mouthStretchRight")) / 2) * (1 - rounded)
    return {
        "Blink_L": g("eyeBlinkLeft"),
        "Blink_R": g("eyeBlinkRight"),
        "A": open_ * (1 - rounded - spread),  # >= 0: spread <= 1 - rounded
        "I": (1 - open_) * spread,
        "U": (1 - open_) * rounded,
        "E": open_ * spread,
        "O": open_ * rounded,
    }


def unity_head(rvec: np.ndarray, translation: np.ndarray) -> tuple[tuple[float, float, float],
                                                                   tuple[float, float, float, float]]:
    """((px, py, pz) metres, (qx, qy, qz, qw)) of the head in Unity's frame (module docstring)."""
    r_cam, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))
    h = FRONTAL.T @ r_cam
    w, x, y, z = _quaternion_from_matrix(h)
    t = np.asarray(translation, dtype=np.float64).reshape(3) / 1000.0
    return (float(-t[0]), float(-t[1]), float(-t[2])), (x, -y, -z, w)


def _quaternion_from_matrix(m: np.ndarray) -> tuple[float, float, float, float]:
    """(w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method: stable for every angle)."""
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = ((m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s)
    n = math.sqrt(sum(c * c for c in q))
    sign = -1.0 if q[0] < 0 else 1.0
    return tuple(sign * c / n for c in q)  # type: ignore[return-value]


@dataclass
class VmcOptions:
    host: str = DEFAULT_VMC_HOST
    port: int = DEFAULT_VMC_PORT
    head_position: str = "zero"   # "zero": rotation only (iFacialMocap's convention); "camera": metres
    arkit: bool = True            # forward ARKit-named blendshapes
    vrm: bool = True              # add the VRM presets

    def __post_init__(self):
        if self.head_position not in ("zero", "camera"):
            raise ValueError(f"head_position must be 'zero' or 'camera', not {self.head_position!r}")
        if not 0 < self.port < 65536:
            raise ValueError(f"bad VMC port {self.port}")


class VmcEncoder:
    """Frame -> one OSC bundle (bytes), or None when there is no face."""

    def __init__(self, options: VmcOptions | None = None, clock: Callable[[], float] = time.monotonic):
        self.options = options or VmcOptions()
        self._clock = clock
        self._t0 = clock()

    def blendshapes(self, frame: Frame) -> dict[str, float]:
        arkit = {n: _clamp01(float(v)) for n, v in frame.features.items()
                 if n in _ARKIT and math.isfinite(v)}
        out = dict(arkit) if self.options.arkit else {}
        if self.options.vrm:
            out.update(vrm_presets(arkit))
        return out

    def encode(self, frame: Frame) -> bytes | None:
        if not frame.face:
            return None
        messages = [osc.message("/VMC/Ext/Blend/Val", name, float(v))
                    for name, v in self.blendshapes(frame).items()]
        messages.append(osc.message("/VMC/Ext/Blend/Apply"))
        pose = frame.pose
        if pose is not None and np.all(np.isfinite(pose.rvec)) and np.all(np.isfinite(pose.translation)):
            (px, py, pz), (qx, qy, qz, qw) = unity_head(pose.rvec, pose.translation)
            if self.options.head_position == "zero":
                px = py = pz = 0.0
            messages.append(osc.message("/VMC/Ext/Bone/Pos", "Head", px, py, pz, qx, qy, qz, qw))
        messages.append(osc.message("/VMC/Ext/OK", 1))
        messages.append(osc.message("/VMC/Ext/T", float(self._clock() - self._t0)))
        return osc.bundle(messages)


@dataclass
class VmcStats:
    sent: int = 0
    send_errors: int = 0


def resolve(host: str, port: int) -> tuple:
    """The receiver's socket address, looked up once (not per datagram). ValueError if unknown."""
    try:
        family, _, _, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
    except OSError as e:
        raise ValueError(f"cannot resolve the VMC target {host}:{port}: {e}") from None
    return family, address


class VmcSender:
    """UDP to the receiver. A missing receiver costs nothing (on some systems a later sendto reports
    the ICMP "port unreachable" of an earlier one: counted and ignored, logged once)."""

    def __init__(self, options: VmcOptions | None = None):
        self.options = options or VmcOptions()
        self.stats = VmcStats()
        family, self._address = resolve(self.options.host, self.options.port)
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self._warned = False

    def send(self, datagram: bytes) -> bool:
        try:
            self._sock.sendto(datagram, self._address)
        except OSError as e:  # includes BlockingIOError: a full buffer drops this frame, never blocks
            self.stats.send_errors += 1
            if not self._warned:
                self._warned = True
                log.warning("VMC send to %s:%d failed (%s); still sending, said once",
                            self.options.host, self.options.port, e)
            return False
        self.stats.sent += 1
        return True

    def close(self) -> None:
        self._sock.close()


def run_vmc_bridge(daemon_host: str, daemon_port: int, options: VmcOptions | None = None,
                   stop: threading.Event | None = None, frames: Iterable[Frame] | None = None,
                   token: str | None = None) -> VmcStats:
    """Subscribe to the daemon (latest-wins) and send one bundle per face frame until ``stop``."""
    options = options or VmcOptions()
    log.info("sending VMC to %s:%d", options.host, options.port)
    from facemocap.client.bridges import run_bridge   # bridges.py imports this module
    return run_bridge(VmcEncoder(options).encode, VmcSender(options), VMC_FIELDS, daemon_host, daemon_port,
                      token=token, stop=stop, frames=frames)
