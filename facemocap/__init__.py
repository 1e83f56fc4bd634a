"""facemocap: real-time facial motion capture as a service.

Architecture (one folder per part, installed as ``facemocap.<part>``):

- ``facemocap.protocol`` (``protocol/``): the wire protocol, sans-IO: bytes in, events out.
- ``facemocap.server``   (``server/``):   the capture daemon, its pipeline and the socket server.
- ``facemocap.client``   (``client/``):   the client library, viewers, bridges, recorder, bench.
- ``facemocap.synth``    (``synth/``):    the face renderer used for training and the synthetic source.
- ``facemocap.tools``    (``tools/``):    dataset rendering, training, export and evaluation.
"""

__version__ = "0.22.0"
