"""Contact sheet of random renders with their 68 labels drawn (docs/renders.png).

    python -m facemocap.synth.sheet docs/renders.png [--rows 5 --cols 8 --seed 0]
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np

from .scene import render, sample_face

# Colours per region so that a misplaced group stands out.
_REGIONS = [(range(0, 17), (0, 255, 255)), (range(17, 27), (255, 128, 0)), (range(27, 36), (0, 200, 0)),
            (range(36, 48), (255, 0, 255)), (range(48, 68), (0, 80, 255))]


def draw_labels(img: np.ndarray, pts: np.ndarray, radius: int = 1) -> np.ndarray:
    out = img.copy()
    for idx, color in _REGIONS:
        for k in idx:
            x, y = pts[k]
            cv2.circle(out, (int(round(x * 4)), int(round(y * 4))), radius * 4, color, -1, cv2.LINE_AA, shift=2)
    return out


def contact_sheet(rows: int = 5, cols: int = 8, seed: int = 0, size: int = 128, face_px: float = 64) -> np.ndarray:
    rng = np.random.default_rng(seed)
    tiles = []
    for _ in range(rows * cols):
        params = sample_face(rng)
        img, pts, info = render(params, size, size, face_px=face_px * rng.uniform(0.8, 1.1), rng=rng)
        tile = draw_labels(img, pts)
        cv2.putText(tile, f"y{info['yaw']:+.0f} p{info['pitch']:+.0f}", (3, size - 5), cv2.FONT_HERSHEY_PLAIN,
                    0.8, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(tile)
    grid = [np.hstack(tiles[r * cols:(r + 1) * cols]) for r in range(rows)]
    return np.vstack(grid)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--rows", type=int, default=5)
    ap.add_argument("--cols", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    cv2.imwrite(a.out, contact_sheet(a.rows, a.cols, a.seed))


if __name__ == "__main__":
    main()
