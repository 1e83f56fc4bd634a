"""The facemocap wire protocol, sans-IO (bytes in, events out; no sockets). Spec: docs/protocol.md."""

from facemocap.protocol.status import RpcError, StatusCode, status_name

# The daemon's default TCP port. Not 1755 (OpenVHead/Unity), 11573 (OpenSeeFace) or 39539/39540 (VMC).
DEFAULT_PORT = 47011

__all__ = ["DEFAULT_PORT", "RpcError", "StatusCode", "status_name"]
