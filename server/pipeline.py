"""The capture pipeline: detect (when lost) -> track -> landmarks -> filters -> pose -> features.

``landmarks_for_image`` is the still-photo path (``facemocap landmarks``, ``facemocap eval``);
``Pipeline`` is the per-frame path of the daemon and of ``facemocap process``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from facemocap.server.crop import crop_for_points
from facemocap.server.detect import CascadeDetector, crop_for_box
from facemocap.server.landmarks import LandmarkModel


@dataclass
class StillResult:
    points: np.ndarray | None                          # (68, 2) float32 image pixels, None: no face
    box: tuple[float, float, float, float] | None      # the face box used (detected or given)
    face_confidence: float | None = None


def crop_for_face_box(box: tuple[float, float, float, float], crop_scale: float):
    """Crop for a user-given face box, read as the tight box of the 68 points (as in 300-W/AFW labels)."""
    x0, y0, x1, y1 = box
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"box must be x0,y0,x1,y1 with x1 > x0 and y1 > y0, got {box}")
    return ((x0 + x1) / 2.0, (y0 + y1) / 2.0), crop_scale * max(x1 - x0, y1 - y0), 0.0


def landmarks_for_image(image: np.ndarray, box: tuple[float, float, float, float] | None = None,
                        model: LandmarkModel | None = None, detector: CascadeDetector | None = None,
                        refine: int = 1) -> StillResult:
    """68 landmarks for the largest face in a photo (BGR or gray uint8), or for the face in ``box``.

    The first crop comes from the box (no roll known); ``refine`` more passes re-crop from the
    predicted points, levelled by the eye line, which is the crop the tracker feeds the model live.
    """
    model = model or LandmarkModel.load()
    scale = model.info.crop_scale
    if box is None:
        detections = (detector or CascadeDetector()).detect(image)
        if not detections:
            return StillResult(None, None)
        box = detections[0].box
        center, size, angle = crop_for_box(box, scale)
    else:
        center, size, angle = crop_for_face_box(box, scale)
    result = model.predict(image, center, size, angle)
    for _ in range(max(0, refine)):
        center, size, angle = crop_for_points(result.points, scale)
        result = model.predict(image, center, size, angle)
    return StillResult(result.points, tuple(float(v) for v in box), result.face_confidence)
