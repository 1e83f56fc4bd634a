"""Score 68-point landmarks against human labels: the numbers the model card reports.

NME is the 300-W definition: mean point-to-point error over the 68 points divided by the distance
between the outer eye corners (points 36 and 45). A face the product does not find scores
``NOT_FOUND_NME`` (0.5), as in the reference figures. The image -> landmarks step is the product's own
(``facemocap.server.pipeline.landmarks_for_image``), so this measures what users get.

    facemocap eval ../shared/data/faces-afw --box-mode detect --plot docs/ced-afw.png
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

FAILURE_NME = 0.08
AUC_LIMIT = 0.08
NOT_FOUND_NME = 0.5
REGIONS = {"jaw": range(0, 17), "brows": range(17, 27), "nose": range(27, 36),
           "eyes": range(36, 48), "mouth": range(48, 68)}
# Faces by how far the head is turned (``head_turn``: the labelled nose tip's offset from the outer
# eye corners' midpoint along their line, in their distance). Session 14's split: AFW has 162 / 118 /
# 57 faces in these; the 57 turned ones carried 1.9 points of its mean.
TURN_BUCKETS = {"frontal": (0.0, 0.1), "half": (0.1, 0.25), "turned": (0.25, float("inf"))}
TOO_LARGE = 1.15
# A face read this far off is another face, or the face at another size, not a less precise reading
# (sessions 22-26: in detect mode a handful of such photos, 25-160 % each, moved AFW's mean by one
# to two points between models whose labelled-box figures agreed within 0.15, so rules count them).
GROSS_NME = 0.25
# An eye labelled at least this open (lid gap over the outer-eye-corner distance, features.raw_measures)
# is an open eye; one read under EYE_NARROW of its labelled opening is read (half) shut. Session 27: on
# AFW the packaged eye stage read 38 % of open eyes so, and real clips' open eyes then flicker shut.
EYE_OPEN, EYE_NARROW = 0.04, 0.6
# A real set split in two fixed halves, so that a choice can be made on one and reported on the other:
# faces in order of sha256(id), even places "val", odd "test" (AFW: 169 / 168). From session 25, when
# the model card's ship rules began to use AFW's validation half; the test half and the whole set only
# report. The ids' hashes (not the file's order) decide, so the same faces split the same way however
# they are listed; a face added to the set reshuffles the halves after it.
HALVES = ("val", "test")


@dataclass
class Score:
    """Summary of one evaluation (NME values are fractions: 0.05 = 5%)."""

    faces: int
    not_found: int
    nme_mean: float
    nme_median: float
    failure_rate: float            # share of faces with NME > FAILURE_NME (not-found faces included)
    gross: int                     # faces with NME > GROSS_NME, not-found faces included
    nme_mean_not_gross: float      # NME mean over the other faces (nan when there are none)
    auc: float                     # area under the cumulative error curve up to AUC_LIMIT, 0..1
    regions: dict[str, float]      # mean region NME over the faces found
    # What is left of the NME ("all" and each region, faces found) once each point's mean offset is
    # removed (``systematic_offsets``), and that offset per point ([x, y] in the eye-corner frame).
    offset_free: dict[str, float] = field(default_factory=dict)
    mean_offsets: list[list[float]] = field(repr=False, default_factory=list)
    # Per TURN_BUCKETS bucket: faces, not_found, nme_mean, offset_free and mean_offsets (the faces
    # found, each mirrored so its nose points the same way, so that offsets of left and right turns add
    # up: x > 0 is towards the side the nose points to).
    by_turn: dict[str, dict] = field(default_factory=dict)
    # The faces found: median of read size / labelled size (each point box's longer side), and the
    # share read more than TOO_LARGE times their size (session 17: real faces in too large a crop
    # stay read too large through the re-crops; renders shrink back).
    size_ratio_median: float = float("nan")
    too_large: float = float("nan")
    # Along the labels' first principal shape components (``shape_components``), how much of each the
    # readings carry: slope and correlation of read on labelled score, and the share of the error.
    components: list[dict] = field(default_factory=list)
    # The open eyes (labelled opening >= EYE_OPEN) of the faces found: how many, the median of read over
    # labelled opening, and the share read under EYE_NARROW of it.
    eyes_open: int = 0
    eye_opening_ratio: float = float("nan")
    eyes_read_narrow: float = float("nan")
    per_face: list[float] = field(repr=False, default_factory=list)

    def as_dict(self, per_face: bool = False) -> dict:
        d = asdict(self)
        if not per_face:
            d.pop("per_face")
        return d


def eye_corner_frame(gt: np.ndarray) -> tuple[np.ndarray, float]:
    """The labelled face's axes as rows (x from outer eye corner 36 to 45, y at a right angle to
    it, down the face in image coordinates) and the corners' distance."""
    d = gt[45] - gt[36]
    iod = float(np.linalg.norm(d))
    if iod <= 0:
        raise ValueError("ground truth has coincident outer eye corners (36, 45)")
    ex = d / iod
    return np.array([ex, [-ex[1], ex[0]]]), iod


def head_turn(gt: np.ndarray) -> float:
    """Signed offset of the labelled nose tip (30) from the outer eye corners' midpoint along their
    line, in their distance: 0 frontal, > 0 nose towards point 45's side."""
    axes, iod = eye_corner_frame(gt)
    return float((gt[30] - (gt[36] + gt[45]) / 2) @ axes[0] / iod)


def mirrored(points: np.ndarray) -> np.ndarray:
    """A 68-point set as the mirrored face's (x negated, left and right points swapped)."""
    from facemocap.server.crop import FLIP_68
    return (np.asarray(points, np.float64) * [-1.0, 1.0])[FLIP_68]


def point_errors(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(68,) point errors over the outer-eye-corner distance."""
    _, iod = eye_corner_frame(gt)
    return np.linalg.norm(np.asarray(pred, np.float64) - gt, axis=1) / iod


def auc(nmes: np.ndarray, limit: float = AUC_LIMIT) -> float:
    """Area under the cumulative error distribution on [0, limit], normalised to 0..1."""
    x = np.linspace(0.0, limit, 801)
    y = (np.asarray(nmes)[:, None] <= x[None, :]).mean(axis=0)
    return float(np.sum((y[1:] + y[:-1]) * 0.5 * np.diff(x)) / limit)


def systematic_offsets(preds: list[np.ndarray], gts: list[np.ndarray]) -> tuple[np.ndarray, dict[str, float]]:
    """How much of the error is the same on every face.

    Each point's error is expressed in its labelled face's eye-corner frame, in units of the
    corners' distance; its mean over the faces is the point's systematic offset, (68, 2). The second
    result is the NME ("all" and per region) left after subtracting from each face the mean offset
    of the *other* faces (leave-one-out, so no face's error cancels itself). A large drop says the
    model and the labels differ by a convention or a shape prior (where annotators put the chin,
    say) rather than by per-face scatter. Needs two faces or more; NaN otherwise."""
    if len(preds) < 2:
        return np.full((68, 2), np.nan), {k: float("nan") for k in ("all", *REGIONS)}
    errors = []
    for pred, gt in zip(preds, gts):
        axes, iod = eye_corner_frame(gt)
        errors.append((np.asarray(pred, np.float64).reshape(68, 2) - gt) @ axes.T / iod)
    e = np.array(errors)
    others = (e.sum(axis=0) - e) / (len(e) - 1)
    left = np.linalg.norm(e - others, axis=2)                 # (faces, 68)
    rest = {"all": float(left.mean())}
    rest.update({k: float(left[:, list(idx)].mean()) for k, idx in REGIONS.items()})
    return e.mean(axis=0), rest


def _aligned(shape: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``shape`` centred and fitted to the centred unit-norm ``ref`` by rotation and scale (Procrustes)."""
    x = shape - shape.mean(axis=0)
    u, sv, vt = np.linalg.svd(x.T @ ref)
    return (sv.sum() / (x ** 2).sum()) * x @ (u @ vt)


def shape_components(preds: list[np.ndarray], gts: list[np.ndarray], n: int = 8) -> list[dict]:
    """Which ways of varying does the model read? Every shape, labelled and read, is fitted to the labels'
    mean by rotation and scale (pose in the image drops out, turn and expression stay); along each of the
    labels' first ``n`` principal components: ``variance`` (its share of the labels' variance), ``slope``
    and ``correlation`` of the read score on the labelled one (1 and 1: read fully; a slope under 1 is a
    pull to the mean shape), ``error_share`` (of the read-minus-labelled squared distance, in those
    fitted shapes) and ``points`` (the three points it moves most). Session 25, v0.19.0 with gt boxes:
    on renders every slope of the first six is 0.91-1.00, on AFW the mouth's opening 0.51, the brows'
    0.43 and the chin's sideways shift 0.03, and the jaw's ends up or down carry 22 % of the error."""
    if len(gts) < max(3, n + 1):
        return []
    g = np.array([np.asarray(x, np.float64).reshape(68, 2) for x in gts])
    ref = g[0] - g[0].mean(axis=0)
    for _ in range(3):                                     # generalised Procrustes: the mean of the fits
        ref = np.mean([_aligned(x, ref / np.linalg.norm(ref)) for x in g], axis=0)
    ref /= np.linalg.norm(ref)
    G = np.array([_aligned(x, ref) for x in g]).reshape(len(g), -1)
    P = np.array([_aligned(np.asarray(x, np.float64).reshape(68, 2), ref) for x in preds]).reshape(len(g), -1)
    mu = G.mean(axis=0)
    _, sv, vt = np.linalg.svd(G - mu, full_matrices=False)
    residual = ((P - G) ** 2).sum()
    out = []
    for k in range(min(n, len(sv))):
        gs, ps = (G - mu) @ vt[k], (P - mu) @ vt[k]
        out.append({"variance": float(sv[k] ** 2 / (sv ** 2).sum()),
                    "slope": float(np.dot(gs - gs.mean(), ps - ps.mean()) / np.dot(gs - gs.mean(), gs - gs.mean())),
                    "correlation": float(np.corrcoef(gs, ps)[0, 1]),
                    "error_share": float((((P - G) @ vt[k]) ** 2).sum() / residual) if residual > 0 else 0.0,
                    "points": [int(i) for i in np.argsort(-np.linalg.norm(vt[k].reshape(68, 2), axis=1))[:3]]})
    return out


def score(preds: list[np.ndarray | None], gts: list[np.ndarray]) -> Score:
    """Score predictions (None = face not found) against ground-truth (68, 2) point sets."""
    if len(preds) != len(gts) or not gts:
        raise ValueError(f"need equally many predictions and labels, got {len(preds)} and {len(gts)}")
    gts = [np.asarray(g, np.float64) for g in gts]
    preds = [None if p is None else np.asarray(p).reshape(68, 2) for p in preds]
    nmes, regions = [], {k: [] for k in REGIONS}
    for pred, gt in zip(preds, gts):
        if pred is None:
            nmes.append(NOT_FOUND_NME)
            continue
        e = point_errors(pred, gt)
        nmes.append(float(e.mean()))
        for name, idx in REGIONS.items():
            regions[name].append(float(e[list(idx)].mean()))
    arr = np.array(nmes)
    found = [i for i, p in enumerate(preds) if p is not None]
    read, labelled = [preds[i] for i in found], [gts[i] for i in found]      # the faces found
    offsets, offset_free = systematic_offsets(read, labelled)
    from facemocap.server.crop import face_side
    ratios = np.array([face_side(p) / face_side(g) for p, g in zip(read, labelled)])
    fine = arr[arr <= GROSS_NME]
    eyes = eye_openings(read, labelled)
    return Score(faces=len(arr), not_found=len(arr) - len(found), nme_mean=float(arr.mean()),
                 nme_median=float(np.median(arr)), failure_rate=float((arr > FAILURE_NME).mean()),
                 gross=len(arr) - len(fine), nme_mean_not_gross=float(fine.mean()) if len(fine) else float("nan"),
                 auc=auc(arr), regions={k: float(np.mean(v)) if v else float("nan") for k, v in regions.items()},
                 offset_free=offset_free, mean_offsets=np.round(offsets, 5).tolist(),
                 by_turn=score_by_turn(preds, gts, arr),
                 size_ratio_median=float(np.median(ratios)) if found else float("nan"),
                 too_large=float((ratios > TOO_LARGE).mean()) if found else float("nan"),
                 components=shape_components(read, labelled),
                 eyes_open=len(eyes), eye_opening_ratio=float(np.median(eyes)) if len(eyes) else float("nan"),
                 eyes_read_narrow=float((eyes < EYE_NARROW).mean()) if len(eyes) else float("nan"),
                 per_face=[float(v) for v in arr])


def eye_openings(preds: list[np.ndarray], gts: list[np.ndarray]) -> np.ndarray:
    """Read over labelled lid opening (``features.raw_measures`` openL / openR) of every eye labelled open."""
    from facemocap.server.features import raw_measures
    out = []
    for pred, gt in zip(preds, gts):
        read, label = raw_measures(pred), raw_measures(gt)
        out += [read[k] / label[k] for k in ("openL", "openR") if label[k] >= EYE_OPEN]
    return np.array(out)


def score_by_turn(preds: list[np.ndarray | None], gts: list[np.ndarray], nmes: np.ndarray) -> dict[str, dict]:
    """``Score.by_turn``: the faces of each TURN_BUCKETS bucket (as ``score`` passes them: (68, 2)
    arrays, labels float64; nmes: each face's NME)."""
    turns = np.array([head_turn(g) for g in gts])

    def same_way(i: int, points: np.ndarray) -> np.ndarray:     # every nose towards point 45's side
        return mirrored(points) if turns[i] < 0 else points

    out = {}
    for name, (lo, hi) in TURN_BUCKETS.items():
        idx = [i for i, t in enumerate(turns) if lo <= abs(t) < hi]
        found = [i for i in idx if preds[i] is not None]
        offsets, rest = systematic_offsets([same_way(i, preds[i]) for i in found], [same_way(i, gts[i]) for i in found])
        out[name] = {"faces": len(idx), "not_found": len(idx) - len(found),
                     "nme_mean": float(nmes[idx].mean()) if idx else float("nan"), "offset_free": rest["all"],
                     "mean_offsets": np.round(offsets, 5).tolist()}
    return out


def plot_ced(curves: dict[str, list[float]], path: Path, limit: float = 0.15, size=(640, 440)) -> None:
    """Cumulative error distribution (share of faces with NME <= x) of each named curve, as a PNG."""
    w, h = size
    left, right, top, bottom = 60, 20, 20, 50
    img = np.full((h, w, 3), 255, np.uint8)
    pw, ph = w - left - right, h - top - bottom

    def xy(x: float, y: float) -> tuple[int, int]:
        return int(left + pw * min(x, limit) / limit), int(top + ph * (1 - y))

    for i in range(6):   # grid and axis labels
        gx = limit * i / 5
        cv2.line(img, xy(gx, 0), xy(gx, 1), (225, 225, 225), 1)
        cv2.putText(img, f"{gx * 100:.0f}%", (xy(gx, 0)[0] - 12, h - bottom + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
        gy = i / 5
        cv2.line(img, xy(0, gy), xy(limit, gy), (225, 225, 225), 1)
        cv2.putText(img, f"{gy:.1f}", (left - 32, xy(0, gy)[1] + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    cv2.line(img, xy(FAILURE_NME, 0), xy(FAILURE_NME, 1), (160, 160, 160), 1, cv2.LINE_AA)
    cv2.rectangle(img, xy(0, 0), xy(limit, 1), (0, 0, 0), 1)
    cv2.putText(img, "NME (outer-eye-corner distance)", (left + pw // 2 - 120, h - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    colours = [(200, 80, 0), (0, 120, 230), (40, 160, 40), (60, 60, 200), (120, 0, 160)]
    xs = np.linspace(0, limit, 301)
    for k, (label, nmes) in enumerate(curves.items()):
        v = np.asarray(nmes)
        ys = (v[:, None] <= xs[None, :]).mean(axis=0)
        pts = np.array([xy(x, y) for x, y in zip(xs, ys)], np.int32)
        colour = colours[k % len(colours)]
        cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
        cv2.putText(img, label, (left + 10, top + 20 + 18 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"cannot write {path}")


def write_set(out: Path, faces) -> int:
    """Write a set in read_set's format: ``faces`` yields (id, file stem, BGR image, (68, 2) points,
    extra row keys); each image goes to images/STEM.png, its row (points, tight box, extras) to
    annotations.jsonl."""
    (out / "images").mkdir(parents=True, exist_ok=True)
    rows = []
    for face_id, stem, image, points, extra in faces:
        pts = np.asarray(points, np.float64)
        cv2.imwrite(str(out / "images" / f"{stem}.png"), image)
        rows.append({"id": face_id, "image": f"images/{stem}.png", "points": pts.round(3).tolist(),
                     "box": [*pts.min(0).round(3).tolist(), *pts.max(0).round(3).tolist()], **extra})
    with open(out / "annotations.jsonl", "w") as f:
        f.writelines(json.dumps(r) + "\n" for r in rows)
    return len(rows)


def half_of(rows: list[dict], half: str) -> list[dict]:
    """The rows of one of HALVES (see there), in their original order."""
    if half not in HALVES:
        raise ValueError(f"half must be one of {HALVES}, not {half!r}")
    ids = [str(r.get("id", r["image"])) for r in rows]
    if len(set(ids)) != len(ids):
        raise ValueError("a set split in halves needs distinct face ids")
    order = sorted(range(len(rows)), key=lambda i: hashlib.sha256(ids[i].encode()).hexdigest())
    keep = set(order[HALVES.index(half)::2])
    return [r for i, r in enumerate(rows) if i in keep]


def read_set(set_dir: Path) -> list[dict]:
    """Rows of SET_DIR/annotations.jsonl (id, image, points, box), with checks."""
    ann = set_dir / "annotations.jsonl"
    if not ann.is_file():
        raise FileNotFoundError(f"{ann} not found (a set is a folder with annotations.jsonl and its images)")
    rows = []
    for n, line in enumerate(ann.read_text().splitlines(), 1):
        if not line.strip():
            continue
        row = json.loads(line)
        pts = np.asarray(row.get("points"), np.float64)
        if pts.shape != (68, 2):
            raise ValueError(f"{ann}:{n}: points must be 68 x [x, y], got shape {pts.shape}")
        row["points"] = pts
        rows.append(row)
    return rows


def _points(result) -> np.ndarray | None:
    """(68, 2) points of a pipeline StillResult, None when no face was found."""
    return None if result.points is None else np.asarray(result.points, np.float64).reshape(68, 2)


def scaled_box(box, factor: float) -> tuple[float, float, float, float]:
    """``box`` (x0, y0, x1, y1) grown by ``factor`` about its centre."""
    x0, y0, x1, y1 = box
    cx, cy, hw, hh = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 2 * factor, (y1 - y0) / 2 * factor
    return cx - hw, cy - hh, cx + hw, cy + hh


def evaluate_set(set_dir: Path, box_mode: str = "detect", model_path: Path | None = None,
                 eyes: Path | bool = True, box_scale: float = 1.0, half: str | None = None) -> tuple[Score, list[dict]]:
    """Run the product's image -> landmarks path over a labelled set and score it.

    box_mode "detect": the product finds the face itself (cascade -> crop -> model).
    box_mode "gt": the crop comes from the annotated face box (isolates the landmark model), grown
    ``box_scale`` times about its centre (e.g. 1.6, the still path's second first crop: how a crop too
    large carries through the refinement shows in ``Score.too_large``).
    ``half``: only that half of the set (``half_of``).
    """
    if box_mode not in ("detect", "gt"):
        raise ValueError(f"box_mode must be 'detect' or 'gt', not {box_mode!r}")
    if box_scale != 1.0 and (box_mode != "gt" or not 0.25 <= box_scale <= 4.0):
        raise ValueError(f"box_scale is for gt boxes, 0.25 to 4; got {box_scale} with box mode {box_mode!r}")
    rows = read_set(set_dir) if half is None else half_of(read_set(set_dir), half)
    from facemocap.server.landmarks import LandmarkModel
    from facemocap.server.pipeline import landmarks_for_image

    model = LandmarkModel.load(model_path, eyes=eyes)
    preds, details = [], []
    for row in rows:
        image = cv2.imread(str(set_dir / row["image"]), cv2.IMREAD_COLOR)
        if image is None:
            raise FileNotFoundError(f"cannot read image {set_dir / row['image']}")
        box = scaled_box(row["box"], box_scale) if box_mode == "gt" else None
        pts = _points(landmarks_for_image(image, box=box, model=model))
        preds.append(pts)
        details.append({"id": row.get("id"), "found": pts is not None})
    s = score(preds, [r["points"] for r in rows])
    for d, v in zip(details, s.per_face):
        d["nme"] = v
    return s, details


def _largest_offsets(offsets, n: int) -> str:
    """The n points with the largest mean offset, as "point i x/y" in % of the eye-corner distance."""
    off = np.asarray(offsets)
    worst = np.argsort(-np.linalg.norm(off, axis=1))[:n]
    return "  ".join(f"point {i} {off[i, 0] * 100:+.1f}/{off[i, 1] * 100:+.1f}" for i in worst)


def format_score(s: Score, title: str) -> str:
    lines = [title,
             f"  faces {s.faces}, not found {s.not_found} (scored {NOT_FOUND_NME})",
             f"  NME mean {s.nme_mean * 100:.2f}%  median {s.nme_median * 100:.2f}%  "
             f"failure (>{FAILURE_NME * 100:.0f}%) {s.failure_rate * 100:.1f}%  AUC@{AUC_LIMIT} {s.auc:.3f}",
             f"  gross misses (>{GROSS_NME * 100:.0f}% or not found) {s.gross}; NME mean without them "
             f"{s.nme_mean_not_gross * 100:.2f}%",
             "  per region (faces found): " + "  ".join(f"{k} {v * 100:.2f}%" for k, v in s.regions.items())]
    if not np.isnan(s.too_large):
        lines.append(f"  read size / labelled (faces found): median {s.size_ratio_median:.3f}, "
                     f"over {TOO_LARGE:g}x {s.too_large * 100:.1f}%")
    if s.offset_free and not np.isnan(s.offset_free["all"]):
        lines += ["  without each point's mean offset (systematic_offsets): "
                  + "  ".join(f"{k} {v * 100:.2f}%" for k, v in s.offset_free.items()),
                  "  largest mean offsets (x along the eyes, y down the face, % of their distance): "
                  + _largest_offsets(s.mean_offsets, 3)]
    if s.eyes_open:
        lines.append(f"  open eyes (labelled opening >= {EYE_OPEN:g}) {s.eyes_open}: read / labelled opening median "
                     f"{s.eye_opening_ratio:.2f}, read under {EYE_NARROW:g}x {s.eyes_read_narrow * 100:.1f}%")
    if s.components:
        lines.append("  along the labels' shape components (shape_components), read / labelled slope, error share: "
                     + "  ".join(f"{k + 1} (points {','.join(map(str, c['points']))}) {c['slope']:.2f} {c['error_share'] * 100:.0f}%"
                                 for k, c in enumerate(s.components)))
    if s.by_turn:
        lines.append("  by head turn (head_turn: nose tip off the eyes' midpoint), NME mean / without the bucket's "
                     "mean offsets: " + "  ".join(
                         f"{k} {v['faces']} faces {v['nme_mean'] * 100:.2f} / {v['offset_free'] * 100:.2f}%"
                         for k, v in s.by_turn.items() if v["faces"]))
        lines += [f"    {k}: largest mean offsets (x towards the nose's side, y down, %): "
                  + _largest_offsets(v["mean_offsets"], 4)
                  for k, v in s.by_turn.items() if v["faces"] > v["not_found"] + 1]
    return "\n".join(lines)


# ----------------------------------------------------------------------------- video vs a peer
VIDEO_MEASURES = ("leftEyeWid", "rightEyeWid", "mouthWid", "mouthLen")


def video_measures(points: list[np.ndarray | None]) -> dict[str, np.ndarray]:
    """The OpenVHead eye/mouth measures per frame (NaN where no face)."""
    from facemocap.server.features import openvhead_measures

    out = {k: np.full(len(points), np.nan) for k in VIDEO_MEASURES}
    for i, p in enumerate(points):
        if p is not None:
            m = openvhead_measures(p)
            for k in VIDEO_MEASURES:
                out[k][i] = m[k]
    return out


def compare_video(video: Path, reference: Path, model_path: Path | None = None, max_frames: int = 10_000,
                  eyes: Path | bool = True) -> dict:
    """Correlate our per-frame eye/mouth measures with a peer's (e.g. dlib's) on the same clip.

    Each frame goes through the product's still-image path (detect -> crop -> model), so tracker
    filtering does not smear the comparison. The peer is a reference, not ground truth.
    """
    from facemocap.server.landmarks import LandmarkModel
    from facemocap.server.pipeline import landmarks_for_image

    ref_rows = [json.loads(line) for line in reference.read_text().splitlines() if line.strip()]
    ref = {int(r["frame"]): (None if r["points"] is None else np.asarray(r["points"], np.float64)) for r in ref_rows}
    model = LandmarkModel.load(model_path, eyes=eyes)
    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise FileNotFoundError(f"cannot open video {video}")
    ours: list[np.ndarray | None] = []
    while len(ours) < max_frames:
        ok, frame = cap.read()
        if not ok:
            break
        ours.append(_points(landmarks_for_image(frame, model=model)))
    cap.release()
    theirs = [ref.get(i) for i in range(len(ours))]
    a, b = video_measures(ours), video_measures(theirs)
    both = ~np.isnan(a[VIDEO_MEASURES[0]]) & ~np.isnan(b[VIDEO_MEASURES[0]])
    result = {"frames": len(ours), "found": int(sum(p is not None for p in ours)),
              "peer_found": int(sum(p is not None for p in theirs)), "compared": int(both.sum()), "measures": {}}
    for k in VIDEO_MEASURES:
        x, y = a[k][both], b[k][both]
        corr = float(np.corrcoef(x, y)[0, 1]) if both.sum() > 2 and x.std() > 0 and y.std() > 0 else float("nan")
        result["measures"][k] = {"correlation": corr, "ours_median": float(np.median(x)) if x.size else float("nan"),
                                 "peer_median": float(np.median(y)) if y.size else float("nan"),
                                 "ours_p5": float(np.percentile(x, 5)) if x.size else float("nan"),
                                 "peer_p5": float(np.percentile(y, 5)) if y.size else float("nan"),
                                 **_separation(x, y)}
    if both.any():   # landmark distance to the peer, per frame, over its outer-eye-corner distance
        d = [float(point_errors(o, t).mean()) for o, t, k in zip(ours, theirs, both) if k]
        result["nme_vs_peer_median"] = float(np.median(d))
    result["series"] = {"ours": {k: [None if np.isnan(v) else round(float(v), 4) for v in a[k]] for k in VIDEO_MEASURES},
                        "peer": {k: [None if np.isnan(v) else round(float(v), 4) for v in b[k]] for k in VIDEO_MEASURES}}
    return result


def _separation(ours: np.ndarray, peer: np.ndarray) -> dict:
    """Does our measure separate the frames the peer calls closed from those it calls open? Closed:
    the peer's value below half its median (a blink or wink); open: above it. ROC AUC of our measure
    (1 = every closed frame below every open one, 0.5 = chance)."""
    if ours.size < 3:
        return {}
    closed = peer < 0.5 * np.median(peer)
    if not closed.any() or closed.all():
        return {"peer_closed_frames": int(closed.sum())}
    lo, hi = ours[closed], ours[~closed]
    auc = float((lo[:, None] < hi[None, :]).mean() + 0.5 * (lo[:, None] == hi[None, :]).mean())
    return {"peer_closed_frames": int(closed.sum()), "closed_vs_open_auc": auc}


# ----------------------------------------------------------------------------- synthetic validation
def evaluate_synthetic(val_dir: Path, model_path: Path | None = None, max_yaw: float = 45.0) -> dict:
    """Score the model on held-out rendered crops (render_dataset.py's val split) through onnxruntime.

    NME divides by the outer-eye-corner distance, which goes to 0 at profile views, so it is given
    for all faces and for |yaw| <= max_yaw (the range where 300-W style labels are meaningful).
    The confidence is summarised on the positives and on the negatives (AUC of telling them apart).
    """
    from facemocap.server.landmarks import LandmarkModel
    from facemocap.tools.render_dataset import INFO_KEYS, KIND_ACQUIRE, KIND_DETECT, KIND_TRACK

    shards = sorted(p for p in Path(val_dir).glob("shard_*.npz") if not p.name.endswith(".tmp.npz"))
    if not shards:
        raise FileNotFoundError(f"no shard_*.npz in {val_dir}")
    data = {k: [] for k in ("images", "points", "conf", "info")}
    for p in shards:
        with np.load(p) as z:
            for k in data:
                data[k].append(z[k])
    images, points, conf, info = (np.concatenate(data[k]) for k in ("images", "points", "conf", "info"))
    model = LandmarkModel.load(model_path)
    if model.info.input_size != images.shape[1] or model.info.channels != "gray":
        raise ValueError(f"{val_dir} holds {images.shape[1]} px gray crops; the model wants "
                         f"{model.info.input_size} px {model.info.channels}")
    x = ((images.astype(np.float32) / 255.0 - model.info.mean) / model.info.std)[:, None]
    import onnxruntime as ort

    session = ort.InferenceSession(model.info.path, providers=["CPUExecutionProvider"])
    pred, score_ = [], []
    for i in range(0, len(x), 64):
        p, c = session.run(["landmarks", "confidence"], {"image": x[i:i + 64]})
        pred.append(p)
        score_.append(np.asarray(c).reshape(-1))
    pred, score_ = np.concatenate(pred), np.concatenate(score_)
    pos = conf > 0.5
    errs = np.array([point_errors(a, b).mean() for a, b in zip(pred[pos], points[pos])])
    yaw = np.abs(info[pos, INFO_KEYS.index("yaw")])
    kind = info[pos, INFO_KEYS.index("kind")]
    frontal = yaw <= max_yaw
    neg = score_[~pos]
    pairs = (score_[pos][:, None] > neg[None, :]).mean() + 0.5 * (score_[pos][:, None] == neg[None, :]).mean()

    def summary(v: np.ndarray) -> dict:
        return {"n": int(v.size), "nme_mean": float(v.mean()), "nme_median": float(np.median(v)),
                "failure_rate": float((v > FAILURE_NME).mean()), "auc": auc(v)}

    regions = {k: float(np.mean([point_errors(a, b)[list(idx)].mean() for a, b in
                                 zip(pred[pos][frontal], points[pos][frontal])])) for k, idx in REGIONS.items()}
    return {"all": summary(errs), f"yaw<={max_yaw:g}": summary(errs[frontal]),
            "tracker_crops": summary(errs[frontal & (kind == KIND_TRACK)]), "detector_crops": summary(errs[frontal & (kind == KIND_DETECT)]),
            **({"acquisition_crops": summary(errs[frontal & (kind == KIND_ACQUIRE)])} if (kind == KIND_ACQUIRE).any() else {}),
            f"regions_yaw<={max_yaw:g}": regions,
            "confidence": {"positives_median": float(np.median(score_[pos])), "negatives_median": float(np.median(neg)) if neg.size else None,
                           "positives_below_0.5": float((score_[pos] < 0.5).mean()),
                           "negatives_above_0.5": float((neg >= 0.5).mean()) if neg.size else None,
                           "auc_pos_vs_neg": float(pairs) if neg.size else None}}
