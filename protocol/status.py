"""gRPC's status codes (same numbers and names) and the one exception type used for a non-OK status.

When each code is used on this protocol is listed in docs/protocol.md ("Status codes").
"""

from __future__ import annotations

from enum import IntEnum
from typing import Any


class StatusCode(IntEnum):
    OK = 0
    CANCELLED = 1
    UNKNOWN = 2
    INVALID_ARGUMENT = 3
    DEADLINE_EXCEEDED = 4
    NOT_FOUND = 5
    ALREADY_EXISTS = 6
    PERMISSION_DENIED = 7
    RESOURCE_EXHAUSTED = 8
    FAILED_PRECONDITION = 9
    ABORTED = 10
    OUT_OF_RANGE = 11
    UNIMPLEMENTED = 12
    INTERNAL = 13
    UNAVAILABLE = 14
    DATA_LOSS = 15
    UNAUTHENTICATED = 16


# Codes a client retries with backoff: the daemon is not there (yet) or did not answer in time.
# Anything else (a wrong token, a bad argument) is not fixed by trying again (gRPC's retry policy
# likewise retries only codes the service declares retryable, UNAVAILABLE the usual one).
RETRYABLE = frozenset({StatusCode.UNAVAILABLE, StatusCode.DEADLINE_EXCEEDED})


def status_name(code: int) -> str:
    """Name of a code; unknown numbers (from a newer peer) read as UNKNOWN(n), never an exception."""
    try:
        return StatusCode(code).name
    except ValueError:
        return f"UNKNOWN({code})"


class RpcError(Exception):
    """A call ended with a non-OK status. Raised by method handlers (the server sends it as the
    call's END) and by the client library (when a call or subscription ends with it)."""

    def __init__(self, code: int, message: str = "", details: Any = None):
        self.code = int(code)
        self.message = str(message)
        self.details = details
        super().__init__(f"{status_name(self.code)}: {self.message}" if self.message else status_name(self.code))

    @property
    def name(self) -> str:
        return status_name(self.code)
