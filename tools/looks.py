"""How a labelled set looks where the renders and real faces part: the inside of open mouths.

The labels place the regions, so this describes the images, not a model, and reads a real set and held-out
renders alike (``tools/synth_set.py``). It is for calibrating the renderer against real photos, as the lid gap
against mouth width was in session 28; a real set's labels never reach training.

    python -m facemocap.tools.looks ../shared/data/faces-afw data/synth-eval [--json]

Session 30 (docs/model.md, What the errors say): in AFW's open, near-frontal mouths the inside of the inner lips
is brighter than the lips (teeth) and barely any of it is dark; in the renders' mouths opened as far it is darker
than the lips and half of it is dark (a black cavity).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

from facemocap.server.features import raw_measures
from facemocap.tools.evaluate import head_turn, read_set

# An open mouth: inner-lip gap (62-66, raw_measures' "gap") this many outer-eye-corner distances, the face within FRONTAL of
# frontal (head_turn), so that the polygons lie flat enough on the image to be read (AFW: 59 such faces).
OPEN_GAP = (0.08, 0.30)
FRONTAL = 0.1
DARK = 0.5   # darker than this share of the skin between nose and upper lip is "dark"


def _mask(shape: tuple[int, int], polygon: np.ndarray) -> np.ndarray:
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [np.round(polygon).astype(np.int32)], 1)
    return m.astype(bool)


def mouth_look(gray: np.ndarray, points: np.ndarray) -> dict[str, float] | None:
    """The inside of the inner lips (60-67) against the lips' band (48-59 less the inside) and the skin under
    the nose: median gray inside over the lips', and the share of inside pixels darker than DARK x the skin.
    None when the inside covers under 5 pixels."""
    inside = _mask(gray.shape, points[60:68])
    lips = _mask(gray.shape, points[48:60]) & ~inside
    x0, x1 = int(points[31, 0]), int(points[35, 0]) + 1
    y0, y1 = int(points[33, 1]), int((points[33, 1] + points[51, 1]) / 2) + 1
    skin = gray[max(y0, 0):max(y1, 0), max(x0, 0):max(x1, 0)]
    if inside.sum() < 5 or not lips.any() or skin.size == 0:
        return None
    v = gray[inside].astype(np.float64)
    return {"inside_over_lips": float(np.median(v) / max(np.median(gray[lips]), 1.0)),
            "dark_share": float(np.mean(v < DARK * np.median(skin)))}


def open_mouths(set_dir: Path) -> dict:
    """Medians (and quartiles) of ``mouth_look`` over the set's open, near-frontal mouths."""
    looks = []
    for row in read_set(set_dir):
        p = row["points"]
        if not (OPEN_GAP[0] <= raw_measures(p)["gap"] <= OPEN_GAP[1] and abs(head_turn(p)) < FRONTAL):
            continue
        gray = cv2.imread(str(set_dir / row["image"]), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            raise FileNotFoundError(f"cannot read image {set_dir / row['image']}")
        look = mouth_look(gray, p)
        if look is not None:
            looks.append(look)
    out = {"set": str(set_dir), "open_mouths": len(looks)}
    for key in ("inside_over_lips", "dark_share"):
        v = np.array([lk[key] for lk in looks]) if looks else np.full(1, np.nan)
        out[key] = {"median": round(float(np.median(v)), 3), "p25": round(float(np.percentile(v, 25)), 3),
                    "p75": round(float(np.percentile(v, 75)), 3)}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m facemocap.tools.looks", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sets", nargs="+", type=Path, help="folders with annotations.jsonl and images")
    parser.add_argument("--json", action="store_true", help="one JSON object per set")
    args = parser.parse_args(argv)
    for set_dir in args.sets:
        try:
            r = open_mouths(set_dir)
        except (FileNotFoundError, ValueError) as e:
            print(f"looks: {e}", file=sys.stderr)
            return 2
        if args.json:
            print(json.dumps(r))
        else:
            i, d = r["inside_over_lips"], r["dark_share"]
            print(f"{set_dir}: {r['open_mouths']} open mouths; inside / lips gray {i['median']:.2f} "
                  f"({i['p25']:.2f}-{i['p75']:.2f}); inside darker than {DARK}x the skin {d['median']:.2f} "
                  f"({d['p25']:.2f}-{d['p75']:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
