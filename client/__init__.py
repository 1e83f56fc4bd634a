"""Client side: the client library, viewers, engine bridges, recorder and latency bench.

The library: ``from facemocap.client import Client, AsyncClient`` (see client/library.py); ``run``
runs an ``AsyncClient`` application on uvloop where it is installed (facemocap/eventloop.py).
"""

from facemocap.client.library import AsyncClient, Client, Listener, RpcError, StatusCode, Subscription
from facemocap.eventloop import run

__all__ = ["Client", "AsyncClient", "Listener", "RpcError", "StatusCode", "Subscription", "run"]
