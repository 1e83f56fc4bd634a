"""Renderer throughput on one core.

    python -m facemocap.synth.bench [--size 160 --face-px 90 --count 200 --seed 0]

Renders `count` random faces (sample_face + render, as a dataset tool does), single-threaded
(OpenCV and BLAS pinned to one thread), and prints the median time per image and images per second,
both wall-clock and CPU (CPU time is the fairer figure on a shared, busy machine).
"""

from __future__ import annotations

import argparse
import os
import time


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=160)
    ap.add_argument("--face-px", type=float, default=90)
    ap.add_argument("--count", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    import cv2
    import numpy as np

    from .scene import render, sample_face

    cv2.setNumThreads(1)
    rng = np.random.default_rng(a.seed)
    render(sample_face(rng), a.size, a.size, face_px=a.face_px, rng=rng)       # warm-up (noise banks)
    wall, cpu = [], []
    for _ in range(a.count):
        params = sample_face(rng)
        w0, c0 = time.perf_counter(), time.process_time()
        render(params, a.size, a.size, face_px=a.face_px, rng=rng)
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    mw, mc = float(np.median(wall)) * 1e3, float(np.median(cpu)) * 1e3
    load = f"; load average {os.getloadavg()[0]:.1f}" if hasattr(os, "getloadavg") else ""
    print(f"{a.count} renders at {a.size}x{a.size}, face {a.face_px:g} px, one thread: "
          f"median {mw:.1f} ms wall ({1000 / mw:.1f} img/s), {mc:.1f} ms CPU ({1000 / mc:.1f} img/s){load}")


if __name__ == "__main__":
    main()
