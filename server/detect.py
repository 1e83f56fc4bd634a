"""Face detection: OpenCV's Haar cascades (shipped in ``cv2.data``) on contrast-equalised gray.

The frontal cascade runs first; only when it finds nothing, the profile cascade runs on the image
and on its mirror (it knows one side only), which finds turned heads the frontal one misses (a
still photo runs every pass: ``every_pass``). It runs only when the tracker has no face. A caller
can pass ``confirm`` (the pipeline runs the landmark model on the candidate and keeps it only if its
face confidence says face): candidates the cascade finds but ``confirm`` rejects count as none, so
the profile pass still runs behind a frontal false positive. Its parameters were chosen by measurement (docs/capture.md):
the detection rate on the real frontal clips and the cost per frame. Its box is not the landmark box:
``crop_for_box`` maps it to the crop the landmark model expects, with offsets measured on renders.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np


@dataclass
class DetectorOptions:
    cascade: str = "haarcascade_frontalface_default.xml"   # a file in cv2.data.haarcascades, or a path
    # Fallback when the frontal cascade finds nothing ("" = none). Measured on renders at 40-60 deg yaw
    # (docs/capture.md): the frontal cascade alone finds 19%, with the profile fallback 56%.
    profile_cascade: str = "haarcascade_profileface.xml"
    # The fallback costs two more cascade passes (~2x23 ms at 640x480): while no face is in view it
    # runs on every n-th frontal miss only (the first miss included, so a still image always gets it).
    profile_every: int = 3
    detect_width: int = 320       # the image is downscaled to this width first (cost grows with pixels)
    # Measured (docs/capture.md): every setting finds the face on 100% of the real frontal clips' frames;
    # on 70 near-frontal renders scale 1.1 / 3 neighbours finds 67% (1.2: 63%, 1.05: 77% at ~2x the cost).
    scale_factor: float = 1.1
    min_neighbors: int = 3
    min_face_fraction: float = 0.12   # smallest face, as a fraction of the image's shorter side
    equalize: str = "hist"        # "hist", "clahe" or "none"
    max_faces: int = 1
    # With ``confirm`` the cascade can be permissive, since the model rejects its false positives:
    # fewer neighbours and up to max_candidates tries per pass (largest first). On 300 held-out
    # renders framed like AFW (tools/synth_set.py), with confirmation, 3/2/1 neighbours: faces not
    # found 111/95/71, detect-mode NME mean 23.5/21.9/19.9%.
    confirmed_min_neighbors: int = 1
    max_candidates: int = 3


@dataclass
class Detection:
    box: tuple[float, float, float, float]   # x0, y0, x1, y1 in image pixels
    score: float                             # cascade neighbours (more = surer)
    kind: str = "frontal"                    # "frontal", "profile" or "profile_mirrored"
    confirmation: Any = None                 # what ``detect``'s confirm returned for it


# Haar box -> tight 68-point box (see docs/capture.md): the landmark box's centre relative to the Haar
# box centre, and its longer side, in Haar-box widths. Medians over 47 detected near-frontal renders
# with exact labels: dx 0.01, dy 0.22, side 0.96. (Cross-check on real clips, the same cascade against
# dlib's reference landmarks on d3/d18/WDA, 385 frames: dx -0.02, dy 0.17, side 0.85; the model is
# trained for detector crops off by up to ~7% in position and +-22% in size, which covers both.)
BOX_TO_LANDMARKS = {"dx": 0.0, "dy": 0.22, "side": 0.96}
# The profile cascade's box, same measure over 97 detections on renders at up to 80 deg yaw
# (`measure detect-profile`): dx 0.00, dy 0.18, side 0.77; dx flips with the mirror.
PROFILE_TO_LANDMARKS = {"dx": 0.0, "dy": 0.18, "side": 0.77}
_MAPPINGS = {"frontal": BOX_TO_LANDMARKS, "profile": PROFILE_TO_LANDMARKS,
             "profile_mirrored": {**PROFILE_TO_LANDMARKS, "dx": -PROFILE_TO_LANDMARKS["dx"]}}


def _load_cascade(name: str) -> cv2.CascadeClassifier:
    path = Path(name) if Path(name).is_file() else Path(cv2.data.haarcascades) / name
    cascade = cv2.CascadeClassifier(str(path))
    if cascade.empty():
        raise FileNotFoundError(f"cannot load the Haar cascade {path}")
    return cascade


class CascadeDetector:
    def __init__(self, options: DetectorOptions | None = None):
        self.options = options or DetectorOptions()
        self._cascade = _load_cascade(self.options.cascade)
        self._profile = _load_cascade(self.options.profile_cascade) if self.options.profile_cascade else None
        self._misses = 0
        self._clahe = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8))

    def reset(self) -> None:
        """Forget the misses so far: the next ``detect`` runs the profile pass if the frontal finds
        nothing (``profile_every`` spaces it out over consecutive video frames only)."""
        self._misses = 0

    def gray(self, image: np.ndarray) -> np.ndarray:
        g = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
        if self.options.equalize == "hist":
            return cv2.equalizeHist(g)
        if self.options.equalize == "clahe":
            return self._clahe.apply(g)
        return g

    def detect(self, image: np.ndarray, confirm: Callable[[Detection], Any] | None = None,
               every_pass: bool = False) -> list[Detection]:
        """Faces, largest first (at most ``max_faces``). With ``confirm``, only the candidates for which
        it returns something other than None (kept in ``Detection.confirmation``). ``every_pass``: the
        profile passes run too, whatever the frontal one found, and each pass keeps up to
        ``max_candidates`` (a still photo's caller chooses among them: ``pipeline.largest_face``)."""
        o = self.options
        h, w = image.shape[:2]
        scale = min(1.0, o.detect_width / float(w)) if o.detect_width else 1.0
        small = image if scale == 1.0 else cv2.resize(image, (round(w * scale), round(h * scale)),
                                                      interpolation=cv2.INTER_AREA)
        g = self.gray(small)
        min_side = max(16, int(o.min_face_fraction * min(g.shape[:2])))
        nb = o.min_neighbors if confirm is None else o.confirmed_min_neighbors
        n = o.max_candidates if every_pass else max(1, o.max_faces)
        found = self._accept(self._run(self._cascade, g, min_side, scale, "frontal", nb), confirm, n)
        if self._profile is not None and (every_pass or (not found and self._misses % max(1, o.profile_every) == 0)):
            mirrored = np.ascontiguousarray(g[:, ::-1])
            profiles = [self._run(self._profile, g, min_side, scale, "profile", nb),
                        self._run(self._profile, mirrored, min_side, scale, "profile_mirrored", nb)]
            if every_pass:    # each pass keeps its own candidates
                found += [d for p in profiles for d in self._accept(p, confirm, n)]
            else:             # the fallback behind an empty frontal pass: both sides compete
                found = self._accept(profiles[0] + profiles[1], confirm, n)
        self._misses = 0 if found else self._misses + 1
        return found

    def _accept(self, found: list[Detection], confirm, n: int) -> list[Detection]:
        found.sort(key=lambda d: (d.box[2] - d.box[0]) * (d.box[3] - d.box[1]), reverse=True)
        if confirm is None:
            return found[:n]
        accepted = []
        for d in found[: max(n, self.options.max_candidates)]:
            d.confirmation = confirm(d)
            if d.confirmation is not None:
                accepted.append(d)
                if len(accepted) == n:
                    break
        return accepted

    def _run(self, cascade, g: np.ndarray, min_side: int, scale: float, kind: str, nb: int) -> list[Detection]:
        boxes, neighbours = cascade.detectMultiScale2(
            g, scaleFactor=self.options.scale_factor, minNeighbors=nb, minSize=(min_side, min_side))
        width = g.shape[1]
        out = []
        for (x, y, bw, bh), n in zip(np.asarray(boxes).reshape(-1, 4), np.asarray(neighbours).reshape(-1)):
            if kind == "profile_mirrored":
                x = width - x - bw
            out.append(Detection((x / scale, y / scale, (x + bw) / scale, (y + bh) / scale), float(n), kind))
        return out


def landmark_box_for(box: tuple[float, float, float, float], kind: str = "frontal") -> tuple[float, float, float, float]:
    """The tight 68-point box expected inside a Haar box of this kind (square, from the measured mapping)."""
    m = _MAPPINGS[kind]
    x0, y0, x1, y1 = box
    bw = x1 - x0
    cx = (x0 + x1) / 2 + m["dx"] * bw
    cy = (y0 + y1) / 2 + m["dy"] * bw
    half = m["side"] * bw / 2
    return cx - half, cy - half, cx + half, cy + half


def crop_for_box(box: tuple[float, float, float, float], crop_scale: float,
                 kind: str = "frontal") -> tuple[tuple[float, float], float, float]:
    """(center, size, angle) of the model's crop for a detection box of this kind."""
    x0, y0, x1, y1 = landmark_box_for(box, kind)
    return ((x0 + x1) / 2, (y0 + y1) / 2), crop_scale * (x1 - x0), 0.0
