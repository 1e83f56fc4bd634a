"""Contact sheet of random renders with their 68 labels drawn (docs/renders.png).

    python -m facemocap.synth.sheet docs/renders.png [--rows 5 --cols 8 --seed 0] [--photos data/textures]

With ``--photos`` (a folder from ``tools/textures.py``) half the tiles sit on a view of a real photo,
as half the training renders do (``tools/render_dataset.py --photos``).
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np

from .backgrounds import load_photos, photo_backdrop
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


def contact_sheet(rows: int = 5, cols: int = 8, seed: int = 0, size: int = 128, face_px: float = 64,
                  photos=None, photo_share: float = 0.5) -> np.ndarray:
    rng = np.random.default_rng(seed)
    tiles = []
    for i in range(rows * cols):
        params = sample_face(rng)
        backdrop = photo_backdrop(size, size, np.random.default_rng([seed, i, 1]), photos, photo_share) if photos else None
        img, pts, info = render(params, size, size, face_px=face_px * rng.uniform(0.8, 1.1), rng=rng,
                                background=backdrop)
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
    ap.add_argument("--photos", help="a folder of face-free photos (python -m facemocap.tools.textures)")
    a = ap.parse_args(argv)
    photos = load_photos(a.photos) if a.photos else None
    cv2.imwrite(a.out, contact_sheet(a.rows, a.cols, a.seed, photos=photos))


if __name__ == "__main__":
    main()
