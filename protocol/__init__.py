"""The facemocap wire protocol, sans-IO (bytes in, events out; no sockets). Spec: docs/protocol.md."""
