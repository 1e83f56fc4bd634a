"""Client side: the client library, viewers, engine bridges, recorder and latency bench."""
