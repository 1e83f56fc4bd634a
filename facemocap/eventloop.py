"""The event loop both ends of a connection run on: uvloop where it is installed, else asyncio's own.

uvloop (libuv, in C) is a drop-in asyncio loop. Here it takes the 16-subscriber publish -> decoded
p99 from about 1.05 to 0.76 ms on a 2-core machine and cuts the server's publish -> fan-out hand-off
from 42 to 29 µs (docs/benchmarks.md, session 4), because a subscriber's cost per frame is mostly
the loop's, not ours. It has no Windows build: there the standard loop serves, only slower.
"""

from __future__ import annotations

import asyncio
from typing import Any, Coroutine

EVENT_LOOPS = ("auto", "uvloop", "asyncio")


def new_event_loop(kind: str = "auto") -> asyncio.AbstractEventLoop:
    """A new loop: "uvloop", "asyncio", or "auto" (uvloop when installed)."""
    if kind not in EVENT_LOOPS:
        raise ValueError(f"event loop must be one of {EVENT_LOOPS}, got {kind!r}")
    if kind == "asyncio":
        return asyncio.new_event_loop()
    try:
        import uvloop
    except ImportError:
        if kind == "uvloop":
            raise RuntimeError("uvloop is not installed (pip install uvloop; there is none for Windows)") from None
        return asyncio.new_event_loop()
    return uvloop.new_event_loop()


def loop_name(loop: asyncio.AbstractEventLoop) -> str:
    return "uvloop" if type(loop).__module__.startswith("uvloop") else "asyncio"


def run(main: Coroutine[Any, Any, Any], kind: str = "auto") -> Any:
    """``asyncio.run(main)`` on the loop ``new_event_loop(kind)`` makes: the way to run an
    ``AsyncClient`` application (``facemocap.client.run``)."""
    with asyncio.Runner(loop_factory=lambda: new_event_loop(kind)) as runner:
        return runner.run(main)
