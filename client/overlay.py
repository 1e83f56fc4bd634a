"""Drawing a frame's results on a BGR image: landmarks, pose axes, feature bars, status text.

Shared by ``facemocap render`` (annotated videos, contact sheets) and anything else that draws.
Also home of :func:`group_features`, the one place that decides which features a viewer shows and
under which heading (the terminal and web views use it too).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from facemocap.protocol.frame import Frame, Pose

# iBUG 300-W contours: (first, last, closed)
CONTOURS = ((0, 16, False), (17, 21, False), (22, 26, False), (27, 30, False), (31, 35, False),
            (36, 41, True), (42, 47, True), (48, 59, True), (60, 67, True))
NOSE_TIP = 30

# BGR. Axes follow the usual convention x red, y green, z blue.
LANDMARK_COLOR = (0, 215, 255)
LOW_CONFIDENCE_COLOR = (60, 60, 255)
CONTOUR_COLOR = (0, 150, 190)
AXIS_COLORS = ((0, 0, 255), (0, 200, 0), (255, 80, 0))
BOX_COLOR = (200, 200, 200)
BAR_COLOR = (80, 200, 80)
TEXT_COLOR = (255, 255, 255)
EVENT_COLOR = (0, 255, 255)
FONT = cv2.FONT_HERSHEY_SIMPLEX

# Headings and the name fragments that put a feature under them (first match wins).
FEATURE_GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("eyes", ("eye",)), ("brows", ("brow",)), ("mouth", ("mouth", "jaw", "tongue", "cheek")),
)
# Shown first when present: what people look for (ARKit names, then the OpenVHead ones).
PREFERRED_FEATURES = ("eyeBlinkLeft", "eyeBlinkRight", "leftEyeWid", "rightEyeWid", "jawOpen",
                      "mouthWid", "mouthLen", "mouthSmileLeft", "mouthSmileRight", "browInnerUp",
                      "browOuterUpLeft", "browOuterUpRight", "browDownLeft", "browDownRight",
                      "mouthPucker", "mouthFunnel", "eyeWideLeft", "eyeWideRight")


def group_features(names: Iterable[str]) -> dict[str, list[str]]:
    """Feature names by heading (eyes, brows, mouth, other), preferred names first in each."""
    rank = {n: i for i, n in enumerate(PREFERRED_FEATURES)}
    groups: dict[str, list[str]] = {g: [] for g, _ in FEATURE_GROUPS} | {"other": []}
    for name in sorted(names, key=lambda n: (rank.get(n, len(rank)), n)):
        lower = name.lower()
        heading = next((g for g, parts in FEATURE_GROUPS if any(p in lower for p in parts)), "other")
        groups[heading].append(name)
    return {g: v for g, v in groups.items() if v}


def default_bar_features(names: Iterable[str], limit: int = 12) -> list[str]:
    """The features worth a bar when there is room for ``limit``: preferred ones, then the rest."""
    names = list(names)
    rank = {n: i for i, n in enumerate(PREFERRED_FEATURES)}
    return sorted(names, key=lambda n: (rank.get(n, len(rank)), n))[:limit]


@dataclass
class OverlayOptions:
    box: bool = True
    landmarks: bool = True
    pose_axes: bool = True
    feature_bars: bool = True
    status_text: bool = True
    bar_features: Sequence[str] | None = None   # None: default_bar_features of the frame's features
    max_bars: int = 12


def _scale(image: np.ndarray, frame: Frame) -> tuple[float, float]:
    """Landmarks are in the frame's image pixels; the image drawn on may be a smaller preview."""
    w, h = frame.image_size
    if not w or not h:
        return 1.0, 1.0
    return image.shape[1] / w, image.shape[0] / h


def _text_scale(image: np.ndarray) -> float:
    return max(0.35, min(image.shape[0], image.shape[1]) / 900)


def draw_landmarks(image: np.ndarray, points: np.ndarray, confidence: np.ndarray | None = None,
                   scale: tuple[float, float] = (1.0, 1.0), min_confidence: float = 0.5) -> None:
    """68 points and their contours; points below ``min_confidence`` are drawn red."""
    pts = np.asarray(points, np.float64) * np.asarray(scale)
    thickness = max(1, round(min(image.shape[:2]) / 400))
    radius = max(1, round(min(image.shape[:2]) / 250))
    for first, last, closed in CONTOURS:
        poly = np.round(pts[first:last + 1]).astype(np.int32)
        cv2.polylines(image, [poly], closed, CONTOUR_COLOR, thickness, cv2.LINE_AA)
    for i, (x, y) in enumerate(np.round(pts).astype(int)):
        low = confidence is not None and float(confidence[i]) < min_confidence
        cv2.circle(image, (int(x), int(y)), radius, LOW_CONFIDENCE_COLOR if low else LANDMARK_COLOR,
                   -1, cv2.LINE_AA)


def axis_directions(pose: Pose) -> np.ndarray:
    """(3, 2): image-plane directions of the head's x, y, z axes (camera x right, y down)."""
    rotation, _ = cv2.Rodrigues(np.asarray(pose.rvec, np.float64).reshape(3, 1))
    return rotation[:2, :].T


def draw_pose_axes(image: np.ndarray, pose: Pose, origin: tuple[float, float], length: float) -> None:
    """The head's axes from ``origin`` (the nose tip): x red, y green, z blue (out of the face).

    Rotation only, projected orthographically: the axes stay on the face whatever camera model the
    pose was solved with, and a foreshortened z shows how far the head is turned."""
    thickness = max(2, round(min(image.shape[:2]) / 240))
    o = np.asarray(origin, np.float64)
    ends = o + axis_directions(pose) * length
    # draw the axis pointing most towards the viewer last, so it stays on top
    rotation, _ = cv2.Rodrigues(np.asarray(pose.rvec, np.float64).reshape(3, 1))
    for i in np.argsort(-rotation[2, :]):
        cv2.arrowedLine(image, tuple(np.round(o).astype(int)), tuple(np.round(ends[i]).astype(int)),
                        AXIS_COLORS[i], thickness, cv2.LINE_AA, tipLength=0.15)


def draw_feature_bars(image: np.ndarray, features: Mapping[str, float], names: Sequence[str],
                      top_left: tuple[int, int] = (8, 8)) -> None:
    """One labelled bar per feature (0..1 fills the bar; the number shows the raw value)."""
    if not names:
        return
    s = _text_scale(image)
    row = int(22 * s / 0.5)
    label_w, bar_w = int(150 * s / 0.5), int(120 * s / 0.5)
    x0, y0 = top_left
    panel = image[y0:y0 + row * len(names) + 6, x0:x0 + label_w + bar_w + int(60 * s / 0.5)]
    panel[:] = (panel * 0.45).astype(image.dtype)  # darken behind the bars so they read on any video
    for k, name in enumerate(names):
        y = y0 + 4 + k * row
        value = float(features.get(name, float("nan")))
        cv2.putText(image, name, (x0 + 4, y + row - 7), FONT, s, TEXT_COLOR, 1, cv2.LINE_AA)
        bx = x0 + label_w
        cv2.rectangle(image, (bx, y + 3), (bx + bar_w, y + row - 4), (90, 90, 90), 1)
        if np.isfinite(value):
            fill = int(round(bar_w * min(1.0, max(0.0, value))))
            if fill > 0:
                cv2.rectangle(image, (bx, y + 3), (bx + fill, y + row - 4), BAR_COLOR, -1)
            cv2.putText(image, f"{value:.2f}", (bx + bar_w + 6, y + row - 7), FONT, s, TEXT_COLOR, 1,
                        cv2.LINE_AA)


def draw_status(image: np.ndarray, frame: Frame) -> None:
    """Frame id, pose angles and events along the bottom edge."""
    s = _text_scale(image)
    parts = [f"#{frame.frame_id}"]
    if not frame.face:
        parts.append("no face")
    elif frame.landmarks is None:
        parts.append("face box only (no landmarks)")
    elif frame.pose is not None:
        yaw, pitch, roll = frame.pose.euler_deg
        parts.append(f"yaw {yaw:+.1f}  pitch {pitch:+.1f}  roll {roll:+.1f}")
    y = image.shape[0] - 10
    text = "   ".join(parts)
    cv2.putText(image, text, (9, y + 1), FONT, s, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(image, text, (8, y), FONT, s, TEXT_COLOR, 1, cv2.LINE_AA)
    if frame.events:
        (w, _), _ = cv2.getTextSize(text, FONT, s, 1)
        cv2.putText(image, "  ".join(frame.events).upper(), (8 + w + 20, y), FONT, s, EVENT_COLOR, 2,
                    cv2.LINE_AA)


def draw_overlay(image: np.ndarray, frame: Frame, options: OverlayOptions | None = None) -> np.ndarray:
    """Draw everything the frame carries onto ``image`` (BGR uint8, modified in place; returned)."""
    opt = options or OverlayOptions()
    sx, sy = _scale(image, frame)
    if opt.box and frame.face and frame.box is not None:
        x0, y0, x1, y1 = frame.box
        cv2.rectangle(image, (round(x0 * sx), round(y0 * sy)), (round(x1 * sx), round(y1 * sy)), BOX_COLOR, 1,
                      cv2.LINE_AA)
    if frame.face and frame.landmarks is not None:
        if opt.landmarks:
            draw_landmarks(image, frame.landmarks, frame.confidence, (sx, sy))
        if opt.pose_axes and frame.pose is not None:
            pts = np.asarray(frame.landmarks, np.float64) * (sx, sy)
            size = float(np.linalg.norm(pts[16] - pts[0]))  # jaw width: the face's size in the image
            draw_pose_axes(image, frame.pose, tuple(pts[NOSE_TIP]), 0.6 * size)
    if opt.feature_bars and frame.features:
        names = list(opt.bar_features) if opt.bar_features is not None else \
            default_bar_features(frame.features, opt.max_bars)
        draw_feature_bars(image, frame.features, names)
    if opt.status_text:
        draw_status(image, frame)
    return image


def contact_sheet(images: Sequence[np.ndarray], columns: int = 4, tile_width: int = 320,
                  gap: int = 4) -> np.ndarray:
    """Tile images (BGR) into one sheet, each scaled to ``tile_width``, in reading order."""
    if not images:
        raise ValueError("a contact sheet needs at least one image")
    columns = max(1, min(columns, len(images)))
    h0, w0 = images[0].shape[:2]
    tile_h = max(1, round(tile_width * h0 / w0))
    rows = -(-len(images) // columns)
    sheet = np.full((rows * (tile_h + gap) + gap, columns * (tile_width + gap) + gap, 3), 32, np.uint8)
    for k, img in enumerate(images):
        r, c = divmod(k, columns)
        y, x = gap + r * (tile_h + gap), gap + c * (tile_width + gap)
        sheet[y:y + tile_h, x:x + tile_width] = cv2.resize(img, (tile_width, tile_h),
                                                           interpolation=cv2.INTER_AREA)
    return sheet
