"""Landmark smoothing: the seed's Kalman + mean (the reference), the One Euro filter, or none.

Each filter takes the (68, 2) points of one frame with its timestamp and returns smoothed points;
``reset()`` when the track is lost so a new face does not inherit the old one's state. Jitter and lag
of each were measured (``python -m facemocap.server.measure filters``, docs/capture.md); the default
was picked from those numbers.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np


class PassThrough:
    name = "none"

    def __call__(self, points: np.ndarray, t_s: float) -> np.ndarray:
        return np.asarray(points, np.float64)

    def reset(self) -> None:
        pass


@dataclass
class SeedKalmanOptions:
    q: float = 1.0        # process noise (the seed's Q)
    r: float = 10.0       # measurement noise (the seed's R)
    window: int = 5       # then a moving mean over this many frames


class SeedKalman:
    """OpenVHead's scheme: an independent constant-position Kalman filter per coordinate (F = H = I,
    Q = 1, R = 10), then the mean of the last 5 filtered frames. Frame-based: timestamps are ignored."""

    name = "kalman"

    def __init__(self, options: SeedKalmanOptions | None = None):
        self.options = options or SeedKalmanOptions()
        self.reset()

    def reset(self) -> None:
        self._x: np.ndarray | None = None
        self._p: np.ndarray | None = None
        self._recent: deque[np.ndarray] = deque(maxlen=max(1, self.options.window))

    def __call__(self, points: np.ndarray, t_s: float) -> np.ndarray:
        z = np.asarray(points, np.float64)
        if self._x is None:
            self._x, self._p = z.copy(), np.ones_like(z)
        else:
            p = self._p + self.options.q
            k = p / (p + self.options.r)
            self._x = self._x + k * (z - self._x)
            self._p = (1.0 - k) * p
        self._recent.append(self._x.copy())
        return np.mean(self._recent, axis=0)


@dataclass
class OneEuroOptions:
    # Defaults from the measurement (docs/capture.md): at 1 px and 2 px landmark noise they are as steady
    # as the seed's Kalman + mean on a still face (0.25 vs 0.32 px; 0.61 vs 0.64 px) with 27 ms of lag
    # on a moving one instead of 157 ms.
    min_cutoff: float = 0.3   # Hz: smoothing when still (lower = steadier)
    beta: float = 0.02        # how fast the cutoff rises with speed (higher = less lag when moving)
    d_cutoff: float = 1.0     # Hz: smoothing of the speed estimate
    # "face": speeds in hundredths of the eye-corner distance per second, i.e. pixels per second for a
    # face whose eye corners are 100 px apart, so one beta fits near and far faces; "px": raw pixels.
    scale: str = "face"


class OneEuro:
    """Casiez, Roussel & Vogel (CHI 2012): a low-pass whose cutoff grows with the signal's speed, so it
    is steady when still and quick when moving. Speeds are measured in face sizes per second by default,
    so one setting fits near and far faces."""

    name = "one_euro"

    def __init__(self, options: OneEuroOptions | None = None):
        self.options = options or OneEuroOptions()
        self.reset()

    def reset(self) -> None:
        self._x: np.ndarray | None = None
        self._dx: np.ndarray | None = None
        self._t: float | None = None

    @staticmethod
    def _alpha(cutoff: np.ndarray | float, dt: float) -> np.ndarray | float:
        tau = 1.0 / (2.0 * math.pi * cutoff)
        return 1.0 / (1.0 + tau / dt)

    def __call__(self, points: np.ndarray, t_s: float) -> np.ndarray:
        x = np.asarray(points, np.float64)
        if self._x is None or self._t is None or t_s <= self._t:
            if self._x is None or self._t is None:
                self._x, self._dx, self._t = x.copy(), np.zeros_like(x), t_s
                return self._x.copy()
            t_s = self._t + 1e-3           # a repeated timestamp: treat as 1 ms later
        dt = t_s - self._t
        unit = 1.0
        if self.options.scale == "face" and x.shape[0] > 45:
            unit = max(float(np.hypot(*(x[45] - x[36]))), 1.0) / 100.0
        dx = (x - self._x) / dt
        a_d = self._alpha(self.options.d_cutoff, dt)
        self._dx = self._dx + a_d * (dx - self._dx)
        speed = np.abs(self._dx) / unit
        cutoff = self.options.min_cutoff + self.options.beta * speed
        a = self._alpha(cutoff, dt)
        self._x = self._x + a * (x - self._x)
        self._t = t_s
        return self._x.copy()


FILTERS = {"none": PassThrough, "kalman": SeedKalman, "one_euro": OneEuro}
DEFAULT_FILTER = "one_euro"


def make_filter(name: str = DEFAULT_FILTER, **params):
    """A filter by name with optional option overrides, e.g. make_filter("one_euro", beta=0.1)."""
    if name not in FILTERS:
        raise ValueError(f"unknown filter {name!r}; choose from {sorted(FILTERS)}")
    cls = FILTERS[name]
    if name == "none":
        if params:
            raise ValueError("the 'none' filter takes no parameters")
        return cls()
    option_cls = SeedKalmanOptions if name == "kalman" else OneEuroOptions
    unknown = set(params) - set(option_cls.__dataclass_fields__)
    if unknown:
        raise ValueError(f"unknown {name} parameters: {sorted(unknown)}")
    return cls(option_cls(**params))
