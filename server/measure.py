"""Measurements behind the capture defaults (docs/capture.md). Not tests: numbers to report.

    python -m facemocap.server.measure filters            # jitter (still face) and lag (moving face)
    python -m facemocap.server.measure detect [--every N] # cascade settings on the real clips
    python -m facemocap.server.measure clips              # face-present rate / re-acquisition, real clips
    python -m facemocap.server.measure synthetic          # end to end against the synthetic ground truth
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from facemocap.server.filters import make_filter

SHARED_VIDEOS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "videos"
FRONTAL_CLIPS = ("d3", "d18", "WDA_AlexandriaOcasioCortez_000")


# --- filters ---------------------------------------------------------------------------------------

def _face(iod: float = 100.0) -> np.ndarray:
    from facemocap.server.placeholder import mean_face_crop
    p = mean_face_crop().astype(np.float64)
    return (p - p.mean(axis=0)) * iod / np.hypot(*(p[45] - p[36])) + [320.0, 240.0]


def filter_scores(name: str, params: dict, noise_px: float = 1.0, fps: float = 30.0,
                  speed_px_s: float = 150.0, seconds: float = 20.0, seed: int = 0) -> dict:
    """Jitter: RMS error of the output around a still face's true points (input noise ``noise_px``
    per coordinate). Lag: on the same face moving at a constant ``speed_px_s``, the mean distance the
    output trails the truth, in ms. Also the RMS error on a head sweeping sinusoidally (0.5 Hz, 80 px)."""
    rng = np.random.default_rng(seed)
    base = _face()
    n = int(seconds * fps)
    ts = np.arange(n) / fps
    warm = int(2 * fps)

    f = make_filter(name, **params)
    still = np.array([f(base + rng.normal(0, noise_px, base.shape), t) for t in ts])[warm:]
    jitter = float(np.sqrt(np.mean((still - base) ** 2)))

    f = make_filter(name, **params)
    shift = speed_px_s * ts
    moving = np.array([f(base + [s, 0.0] + rng.normal(0, noise_px, base.shape), t) for s, t in zip(shift, ts)])
    trail = (base[None, :, 0] + shift[:, None] - moving[:, :, 0])[warm:]
    lag_ms = float(np.mean(trail) / speed_px_s * 1000.0)

    f = make_filter(name, **params)
    sweep = 80.0 * np.sin(2 * np.pi * 0.5 * ts)
    out = np.array([f(base + [s, 0.0] + rng.normal(0, noise_px, base.shape), t) for s, t in zip(sweep, ts)])
    sweep_rms = float(np.sqrt(np.mean((out[warm:] - (base + np.c_[sweep, np.zeros(n)][:, None, :])[warm:]) ** 2)))
    return {"filter": name, **params, "jitter_px": round(jitter, 3), "lag_ms": round(lag_ms, 1),
            "sweep_rms_px": round(sweep_rms, 3)}


def cmd_filters(args) -> None:
    rows = [filter_scores("none", {}, args.noise), filter_scores("kalman", {}, args.noise)]
    for mc in (0.3, 0.5, 1.0, 2.0):
        for beta in (0.0, 0.005, 0.01, 0.02, 0.05, 0.1):
            rows.append(filter_scores("one_euro", {"min_cutoff": mc, "beta": beta}, args.noise))
    for r in rows:
        print(json.dumps(r))


# --- entry -----------------------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m facemocap.server.measure", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="what", required=True)
    p = sub.add_parser("filters")
    p.add_argument("--noise", type=float, default=1.0, help="landmark noise, px per coordinate")
    p.set_defaults(func=cmd_filters)
    args = parser.parse_args(argv)
    args.func(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
