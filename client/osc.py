"""A minimal Open Sound Control 1.0 encoder: what the VMC bridge sends, nothing more.

Only the argument types VMC uses (int32 ``i``, float32 ``f``, string ``s``) and bundles. Ours rather
than python-osc's builders because it is a few lines of ``struct`` with no runtime dependency, and it
builds a whole frame's bundle in one pass (python-osc builds an object per message). It is tested
against python-osc's *decoder*, which is independent of this code (tests/test_bridge_vmc.py).

Spec: OSC 1.0. Strings are ASCII, NUL-terminated and padded with NULs to a multiple of 4 bytes; numbers
are big-endian; a bundle is ``#bundle\\0``, an 8-byte NTP time tag (1 = "immediately") and elements each
prefixed by their int32 size.
"""

from __future__ import annotations

import functools
import math
import struct

IMMEDIATELY = 1  # the OSC time tag meaning "apply on receipt"
_INT32 = (-(2 ** 31), 2 ** 31 - 1)
_FLOAT32_MAX = 3.4028234663852886e38

OscArgument = int | float | str


@functools.lru_cache(maxsize=1024)  # addresses, type tags and blendshape names repeat every frame
def _string(s: str) -> bytes:
    try:
        b = s.encode("ascii")
    except UnicodeEncodeError:
        raise ValueError(f"OSC strings must be ASCII: {s!r}") from None
    if b"\0" in b:
        raise ValueError(f"OSC strings cannot contain NUL: {s!r}")
    return b + b"\0" * (4 - len(b) % 4)  # always at least one NUL


def message(address: str, *args: OscArgument) -> bytes:
    """One OSC message. ``bool`` is refused (OSC's T/F types are not used by VMC)."""
    if not address.startswith("/"):
        raise ValueError(f"OSC address must start with '/': {address!r}")
    tags = [","]
    data = []
    for a in args:
        if isinstance(a, bool):
            raise TypeError("bool is not an OSC argument type here; send an int")
        if isinstance(a, int):
            if not _INT32[0] <= a <= _INT32[1]:
                raise ValueError(f"int out of int32 range: {a}")
            tags.append("i")
            data.append(struct.pack(">i", a))
        elif isinstance(a, float):
            if math.isfinite(a) and abs(a) > _FLOAT32_MAX:
                raise ValueError(f"float out of float32 range: {a}")
            tags.append("f")
            data.append(struct.pack(">f", a))
        elif isinstance(a, str):
            tags.append("s")
            data.append(_string(a))
        else:
            raise TypeError(f"unsupported OSC argument type {type(a).__name__}")
    return _string(address) + _string("".join(tags)) + b"".join(data)


def bundle(elements: list[bytes], timetag: int = IMMEDIATELY) -> bytes:
    """An OSC bundle of already-encoded messages (or bundles)."""
    parts = [b"#bundle\0", struct.pack(">Q", timetag)]
    for e in elements:
        if len(e) % 4:
            raise ValueError("OSC elements are multiples of 4 bytes")
        parts.append(struct.pack(">i", len(e)))
        parts.append(e)
    return b"".join(parts)
