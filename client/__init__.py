"""Client side: the client library, viewers, engine bridges, recorder and latency bench.

The library: ``from facemocap.client import Client, AsyncClient`` (see client/library.py).
"""

from facemocap.client.library import AsyncClient, Client, RpcError, StatusCode, Subscription

__all__ = ["Client", "AsyncClient", "RpcError", "StatusCode", "Subscription"]
