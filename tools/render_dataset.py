"""Render the synthetic training set: model-ready crops of rendered faces, with labels.

Each render of a random face from ``facemocap.synth`` is cut out twice with the shared crop
transform (``facemocap.server.crop``), jittered the way the runtime's crops are off (once like the
tracker, once like a detector re-acquire), converted to gray and resampled to the model's input
size. Stored per sample:

- ``images``  (N, S, S) uint8 gray crops
- ``points``  (N, 68, 2) float32 landmarks in crop-normalised coordinates (0..1 across the crop)
- ``conf``    (N,) float32 confidence target: 1 = face well inside the crop, 0 = negative
- ``info``    (N, len(INFO_KEYS)) float32 pose/expression/crop facts for analysis and balancing

Negatives (``conf`` 0) are crops the tracker must reject: far-off crops, half faces, background
only, and crops at the wrong scale. Everything is deterministic per (seed, split, index), so a
shard can be re-rendered alone, and finished shards are skipped: the job resumes where it died.

    python -m facemocap.tools.render_dataset --out data/synth-v1 --count 60000 --workers 2
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import time
from multiprocessing import get_context
from pathlib import Path

import cv2
import numpy as np

# ----------------------------------------------------------------------------- config
INPUT_SIZE = 80          # S: model input side in pixels
CROP_SCALE = 1.5         # crop side = CROP_SCALE x max(w, h) of the tight 68-point box
SHARD = 500              # renders per shard file (each render gives CROPS_PER_RENDER samples)
CROPS_PER_RENDER = 2     # two crop placements per render: rendering costs ~100x more than cropping
NEGATIVE_FRACTION = 0.15 # share of renders whose crops are negatives
CANVAS = 128             # render size (the cost grows with the face size, less with the canvas)
FACE_PX = (40, 62)       # tight-box width of the rendered face; the 80 px crop then resamples ~1:1
# The pixel sizes here are for INPUT_SIZE crops; another --size scales the canvas and every face size with it
# (``zoomed``), so that its crops resample ~1:1 too (session 40: does a larger input read real faces better?).
NEG_FACE_PX = (26, 44)   # negatives: a smaller face, placed off-centre to leave background around it
LOOKALIKE_FRACTION = 0.5 # share of negative renders whose first crop is on a face-sized non-face (v0.9.0's
                         # recipe; v0.10.0 is trained with --lookalikes 0: they cost real faces confidence)
LOOKALIKE_PX = (36, 62)  # its size, as a face's tight box (synth.occluders.draw_lookalike)
HAND_FRACTION = 0.3      # share of negative renders (without a lookalike) whose first crop is on a hand
                         # alone: v0.11.0 was 0.988 sure of a hand holding a phone (AFW, session 12)
PHOTO_FRACTION = 0.5     # share of renders (with --photos) on a view of a real face-free photo instead of a
                         # procedural background: v0.12.0 was sure of foliage and fabric on AFW (session 13)
# Acquisition crops (--acquire SHARE of the positive renders; 0 until a model is trained with them): the
# still path reads faces in crops 1.6x and 2.5x too large (pipeline.ACQUIRE_SCALES) and in the search's
# squares, while positives were only ever 0.8-1.25x. On AFW such a crop reads the face too large and the
# re-crops keep it (10 % of faces from 1.6x; renders 0.3 %; docs/model.md, session 17). Such a render's
# face is drawn ACQUIRE_SHRINK as large so that its first crop, ACQUIRE_SCALE x the nominal one, fits the
# canvas; its second crop is a detector crop of that smaller face. Negatives stay at 2.6-4x.
ACQUIRE_SCALE = (1.25, 2.0)
ACQUIRE_SHRINK = 0.6
SPLITS = {"train": 0, "val": 1}
INFO_KEYS = ("yaw", "pitch", "roll", "eye_open_left", "eye_open_right", "jaw_open", "smile",
             "kind", "shift", "scale", "angle_err")
KIND_TRACK, KIND_DETECT, KIND_NEGATIVE, KIND_ACQUIRE = 0, 1, 2, 3
# The eye task (--task eyes): both eyes of a larger face, each cut with the runtime's eye crop
# (facemocap.server.crop.crop_for_eye), jittered like the face model's eye points are off.
EYE_SIZE = 32            # eye crop side in pixels
EYE_SCALE = 2.0          # eye crop side = EYE_SCALE x the eye's corner distance
EYE_CANVAS = 144
EYE_CANVAS_FACE = 80     # the face width EYE_CANVAS is for: --eye-face-px scales the canvas and the centre's jitter by it
EYE_FACE_PX = (60, 100)  # the eye is then 10-17 px wide: about 1:1 in the 32 px crop
# --eye-face-px (session 33, EK): a wider range, log-uniform, the canvas growing with the face. The real clips' eyes are
# 36-58 px wide, so their crops shrink the image 2-4x and show sharp lids, which 1:1 renders never draw.
EYE_MAX_YAW = 50.0       # beyond this the far eye is mostly hidden
# --hidden-eyes negative (session 35): an eye the camera does not see (fewer than EYE_SEEN_MIN of its six points are the
# surface in view: the far eye behind the nose, an eye under hair) is a crop of skin or background, so its sample is a
# negative (conf 0: no point loss, the confidence learns "no eye here") instead of six labels on bare skin. Past 40 degrees
# of yaw that is about half the eyes rendered, at 30-40 degrees 18 %, below 20 degrees 2 % (seed 35, 300 renders).
EYE_SEEN_MIN = 3
EYE_INFO_KEYS = ("yaw", "pitch", "openness", "mirrored", "shift", "scale", "angle_err")
# -----------------------------------------------------------------------------


def crop_sample(gray: np.ndarray, pts: np.ndarray, center, side: float, angle: float, size: int):
    """Crop and crop-normalised points for one crop placement."""
    from facemocap.server.crop import crop, crop_matrix, to_crop

    m = crop_matrix(center, side, angle, size)
    return crop(gray, m, size), (to_crop(pts, m) / size).astype(np.float32)


def face_box(pts: np.ndarray) -> tuple[np.ndarray, float]:
    """(centre, longer side) of the tight box of the 68 points: what crop shifts and scales are against."""
    from facemocap.server.crop import crop_for_points

    center, side, _ = crop_for_points(pts, 1.0, level=False)   # the runtime's crop at scale 1
    return np.array(center), side


def zoomed(px, size: int):
    """A pixel size, or a tuple of them, given for INPUT_SIZE crops, for crops of ``size``."""
    return tuple(round(v * size / INPUT_SIZE) for v in px) if isinstance(px, tuple) else px * size / INPUT_SIZE


def canvas_for(size: int) -> int:
    """The face task's render side for crops of ``size`` (CANVAS at INPUT_SIZE)."""
    return zoomed((CANVAS,), size)[0]


def placement(kind: int, pts: np.ndarray, canvas: int, rng: np.random.Generator, crop_scale: float):
    """(center, side, angle, shift, scale, angle_err) of one crop of the given kind.

    Positives are off the way the runtime's crops are: the tracker's crop comes from the previous
    frame's landmarks (small shift/scale error, levelled by the eye line); a re-acquire's crop comes
    from the detector's box (larger error, no roll). Negatives are placements the tracker must
    reject: far off (half a face or background only), far too large or far too small.
    """
    from facemocap.server.crop import eye_line_angle

    box_c, box_side = face_box(pts)
    nominal = crop_scale * box_side
    direction = rng.uniform(0, 2 * np.pi)
    unit = np.array([np.cos(direction), np.sin(direction)])
    if kind == KIND_TRACK:
        shift, scale, angle_err = abs(rng.normal(0, 0.04)), np.exp(rng.normal(0, 0.06)), rng.normal(0, 6)
        return box_c + shift * box_side * unit, nominal * scale, eye_line_angle(pts) + angle_err, shift, scale, angle_err
    if kind in (KIND_DETECT, KIND_ACQUIRE):
        lo, hi = (-0.22, 0.22) if kind == KIND_DETECT else np.log(ACQUIRE_SCALE)
        shift, scale, angle_err = abs(rng.normal(0, 0.09)), np.exp(rng.uniform(lo, hi)), rng.normal(0, 12)
        return box_c + shift * box_side * unit, nominal * scale, angle_err, shift, scale, angle_err
    what, angle_err = rng.integers(3), rng.normal(0, 20)
    if what == 0:     # far off: a crop of a plausible face size whose centre is away from this face
        side = crop_scale * rng.uniform(40, 64) * canvas / CANVAS
        for _ in range(20):   # prefer centres inside the canvas, at least 0.55 crop sides away
            c = rng.uniform(0.2, 0.8, 2) * canvas
            if np.linalg.norm(c - box_c) >= 0.55 * side:
                break
        shift = float(np.linalg.norm(c - box_c) / box_side)
        return c, side, angle_err, shift, side / nominal, angle_err
    if what == 1:     # far too large: a small face among background
        shift, scale = rng.uniform(0.0, 0.4), rng.uniform(2.6, 4.0)
    else:             # far too small: a close-up of part of the face
        shift, scale = rng.uniform(0.1, 0.5), rng.uniform(0.3, 0.45)
    return box_c + shift * box_side * unit, nominal * scale, angle_err, shift, scale, angle_err


_PHOTOS: dict[str, tuple] = {}   # a worker loads the photos once


def photos_in(folder: str):
    from facemocap.synth.backgrounds import load_photos

    if folder not in _PHOTOS:
        _PHOTOS[folder] = load_photos(folder)
    return _PHOTOS[folder]


def make_samples(seed: int, split: str, index: int, size: int = INPUT_SIZE, crop_scale: float = CROP_SCALE,
                 lookalike_fraction: float = LOOKALIKE_FRACTION, hand_fraction: float = HAND_FRACTION,
                 photos: str | None = None, photo_fraction: float = PHOTO_FRACTION, acquire_fraction: float = 0.0):
    """CROPS_PER_RENDER samples from one render, fully determined by (seed, split, index), the shares
    of negatives cut on a lookalike or a hand (the same faces whatever those shares are), the
    photos folder with its share (the same faces too; their crops move, since the backdrop's draws
    no longer come from the render's stream) and the share of positive renders cut for acquisition
    (ACQUIRE_SCALE; the same faces, smaller)."""
    from facemocap.synth import render, sample_face
    from facemocap.synth.backgrounds import photo_backdrop
    from facemocap.synth.occluders import draw_hand, draw_lookalike
    from facemocap.synth.scene import light_of

    rng = np.random.default_rng([seed, SPLITS[split], index])
    canvas = canvas_for(size)
    negative = rng.random() < NEGATIVE_FRACTION
    params = sample_face(rng)
    if negative:
        face_px = int(rng.integers(*zoomed(NEG_FACE_PX, size)))
        center = tuple(canvas / 2 + rng.choice([-1, 1], 2) * rng.uniform(0.2, 0.32, 2) * canvas)
        kinds = [KIND_NEGATIVE] * CROPS_PER_RENDER
    else:
        face_px = int(rng.integers(*zoomed(FACE_PX, size)))
        center = tuple(canvas / 2 + rng.normal(0, zoomed(4, size), 2))
        kinds = [KIND_TRACK, KIND_DETECT][:CROPS_PER_RENDER]
        # Its own stream, like the backdrop's: which renders are acquisitions leaves the face's draws alone.
        if acquire_fraction and np.random.default_rng([seed, SPLITS[split], index, 2]).random() < acquire_fraction:
            face_px = round(face_px * ACQUIRE_SHRINK)
            kinds = [KIND_ACQUIRE, KIND_DETECT][:CROPS_PER_RENDER]
    # Its own stream: which render gets a photo, and the view, leave the face's draws alone.
    backdrop = photo_backdrop(canvas, canvas, np.random.default_rng([seed, SPLITS[split], index, 1]),
                              photos_in(photos), photo_fraction) if photos else None
    img, pts, info = render(params, width=canvas, height=canvas, face_px=face_px, center=center, rng=rng,
                            background=backdrop)
    pts = np.asarray(pts, np.float32)
    decoy = None
    what = None if not negative else "lookalike" if rng.random() < lookalike_fraction else \
        "hand" if rng.random() < hand_fraction else None
    if what:
        # On the side of the canvas away from the face, which sits near a corner.
        px = float(rng.uniform(*zoomed(LOOKALIKE_PX, size)))
        at = canvas / 2 - (np.asarray(center) - canvas / 2) * rng.uniform(0.6, 1.0, 2)
        if what == "lookalike":
            img = draw_lookalike(img, at, px, params.look.skin, rng)
        else:
            # A hand alone: drawn as if at a face of that size there (the face's own layout moved),
            # in the face's skin and light; the crop centred on the hand, not its arm.
            box_c, box_side = face_box(pts)
            there = (pts - box_c) * (px / box_side) + at
            img, cover = draw_hand(img.astype(np.float32) / 255.0, there, params.look.skin, rng, light_of(params.lighting))
            img = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
            yy, xx = np.mgrid[0:canvas, 0:canvas]
            ys, xs = np.nonzero((cover > 0.5) & (np.hypot(xx - at[0], yy - at[1]) < px))
            if len(xs):
                at = np.clip([xs.mean(), ys.mean()], px / 2, canvas - px / 2)
        decoy = (at, px)
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    out = []
    for n, kind in enumerate(kinds):
        c, side, angle, shift, scale, angle_err = placement(kind, pts, canvas, rng, crop_scale)
        if decoy is not None and n == 0:   # the crop a detector or the search would make on it
            at, px = decoy
            c, side = at + rng.normal(0, 0.05 * px, 2), crop_scale * px * np.exp(rng.normal(0, 0.1))
            box_c, box_side = face_box(pts)             # shift and scale against the face, as placement's
            shift, scale = float(np.linalg.norm(c - box_c) / box_side), side / (crop_scale * box_side)
        image, points = crop_sample(gray, pts, c, side, angle, size)
        values = {**info, "kind": kind, "shift": shift, "scale": scale, "angle_err": angle_err}
        row = np.array([float(values.get(k, np.nan)) for k in INFO_KEYS], np.float32)
        out.append((image, points, np.float32(kind != KIND_NEGATIVE), row))
    return out


def eye_render_size(rng: np.random.Generator, face_px: tuple[int, int]) -> tuple[int, int]:
    """(face width, canvas side) in pixels of one eye-task render with ``--eye-face-px``: the face log-uniform in
    ``face_px``, the canvas growing with it (EYE_CANVAS at EYE_CANVAS_FACE) so that the eyes stay inside it."""
    width = int(round(math.exp(rng.uniform(*np.log(face_px)))))
    return width, int(round(EYE_CANVAS * width / EYE_CANVAS_FACE))


def make_eye_samples(seed: int, split: str, index: int, size: int = EYE_SIZE, eye_scale: float = EYE_SCALE,
                     face_px: tuple[int, int] | None = None, hidden_negative: bool = False):
    """Two samples (left eye, mirrored right eye) from one render, determined by (seed, split, index).
    ``face_px``: None, EYE_FACE_PX on a fixed canvas (v0.20.0's data); else ``eye_render_size``'s range.
    ``hidden_negative``: an eye the camera does not see (EYE_SEEN_MIN) gets conf 0, not 1 (the same image and labels)."""
    from dataclasses import replace

    from facemocap.server.crop import EYE_MIRROR, EYE_POINTS, crop, crop_for_eye, eye_crop_matrix, to_crop
    from facemocap.synth import render, sample_face

    rng = np.random.default_rng([seed, SPLITS[split], index])
    params = sample_face(rng)
    params = replace(params, yaw=float(np.clip(params.yaw, -EYE_MAX_YAW, EYE_MAX_YAW)))
    if face_px is None:
        center = tuple(EYE_CANVAS / 2 + rng.normal(0, 4, 2))
        width, canvas = int(rng.integers(*EYE_FACE_PX)), EYE_CANVAS
    else:
        width, canvas = eye_render_size(rng, face_px)
        center = tuple(canvas / 2 + rng.normal(0, 4 * width / EYE_CANVAS_FACE, 2))
    img, pts, info = render(params, width=canvas, height=canvas, face_px=width, center=center, rng=rng)
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    out = []
    for side, mirrored in (("left", False), ("right", True)):
        eye = np.asarray(pts, np.float64)[EYE_POINTS[side]]
        (cx, cy), crop_side, angle = crop_for_eye(eye, eye_scale)
        width = crop_side / eye_scale
        # the face model's eye points are off by a few percent of the eye-corner distance
        shift = rng.normal(0, 0.12, 2) * width
        scale, angle_err = float(np.exp(rng.normal(0, 0.1))), float(rng.normal(0, 6))
        m = eye_crop_matrix((cx + shift[0], cy + shift[1]), crop_side * scale, angle + angle_err, size, mirrored)
        points = to_crop(eye, m)
        if mirrored:
            points = points[EYE_MIRROR]
        openness = info.get("eye_open_right" if mirrored else "eye_open_left", np.nan)
        values = {"yaw": info.get("yaw", np.nan), "pitch": info.get("pitch", np.nan), "openness": openness,
                  "mirrored": float(mirrored), "shift": float(np.hypot(*shift) / width), "scale": scale,
                  "angle_err": angle_err}
        row = np.array([float(values[k]) for k in EYE_INFO_KEYS], np.float32)
        seen = int(info["landmarks_seen"][EYE_POINTS[side]].sum())
        conf = 0.0 if hidden_negative and seen < EYE_SEEN_MIN else 1.0
        out.append((crop(gray, m, size), (points / size).astype(np.float32), np.float32(conf), row))
    return out


TASKS = {"face": make_samples, "eyes": make_eye_samples}


def shard_path(out: Path, split: str, shard: int) -> Path:
    return out / split / f"shard_{shard:05d}.npz"


def render_shard(job: tuple) -> tuple[str, int, float]:
    """Render one shard to disk (atomically, so a killed job leaves no half file)."""
    out, split, shard, seed, size, crop_scale, count, task, options = job
    cv2.setNumThreads(1)
    t0 = time.perf_counter()
    start = shard * SHARD
    n = min(SHARD, count - start)
    samples = [s for j in range(n) for s in TASKS[task](seed, split, start + j, size, crop_scale, **options)]
    images, points, conf, info = (np.stack(v) for v in zip(*samples))
    path = shard_path(Path(out), split, shard)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, images=images, points=points, conf=conf, info=info)
    os.replace(tmp, path)
    return str(path), n, time.perf_counter() - t0


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def manifest_digest(shards: list[Path]) -> str:
    """Provenance of a training set: sha256 over its shards' names and contents."""
    h = hashlib.sha256()
    for p in sorted(shards):
        h.update(f"{p.parent.name}/{p.name}:{file_sha256(p)}\n".encode())
    return h.hexdigest()


def renderer_version() -> str:
    try:
        import subprocess
        repo = Path(__file__).resolve().parents[1]
        git = ["git", "-C", str(repo)]
        out = subprocess.run(git + ["log", "-1", "--format=%h", "--", "synth"], capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(git + ["status", "--porcelain", "--", "synth"], capture_output=True, text=True, timeout=10)
        # uncommitted renderer changes are not the commit's renderer: say so
        return (out.stdout.strip() or "unknown") + ("+dirty" if dirty.stdout.strip() else "")
    except Exception:  # git missing: provenance is best effort
        return "unknown"


def progress(done: int, total: int, t0: float, rendered: int) -> None:
    rate = rendered / max(time.perf_counter() - t0, 1e-9)
    left = (total - done) / max(rate, 1e-9)
    bar = "#" * int(30 * done / max(total, 1))
    sys.stderr.write(f"\r[{bar:<30}] {done}/{total} renders  {rate:6.1f}/s  eta {left / 60:5.1f} min")
    sys.stderr.flush()


def render_split(out: Path, split: str, count: int, seed: int, workers: int, size: int, crop_scale: float,
                 task: str = "face", **options) -> None:
    """Render the split's missing shards; ``options`` go to the task's sample function."""
    (out / split).mkdir(parents=True, exist_ok=True)
    shards = range((count + SHARD - 1) // SHARD)
    todo = [s for s in shards if not shard_path(out, split, s).exists()]
    done = count - sum(min(SHARD, count - s * SHARD) for s in todo)
    print(f"{split}: {count} renders ({count * CROPS_PER_RENDER} samples) in {len(shards)} shards, "
          f"{len(todo)} to render", file=sys.stderr)
    t0, rendered = time.perf_counter(), 0
    jobs = [(str(out), split, s, seed, size, crop_scale, count, task, options) for s in todo]
    # Fresh worker processes ("spawn", the default on Windows and macOS): a forked child of a parent
    # whose OpenCV threads had run (loading --photos) hangs in its first OpenCV call.
    pool = get_context("spawn").Pool(workers) if workers > 1 else None
    try:
        for _path, n, _secs in (pool.imap_unordered(render_shard, jobs) if pool else map(render_shard, jobs)):
            done += n
            rendered += n
            progress(done, count, t0, rendered)
    except BaseException:
        if pool:
            pool.terminate()   # a failed or interrupted job: finished shards stay, the rest is redone
        raise
    if pool:
        pool.close()
        pool.join()
    sys.stderr.write("\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("data/synth-v1"))
    ap.add_argument("--count", type=int, default=60_000, help="training renders (x CROPS_PER_RENDER samples)")
    ap.add_argument("--val-count", type=int, default=1_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=max(1, (os.cpu_count() or 2)))
    ap.add_argument("--task", choices=sorted(TASKS), default="face",
                    help="face: face crops for the landmark model; eyes: eye crops for the eye model")
    ap.add_argument("--size", type=int, help=f"crop side (default {INPUT_SIZE}, eyes {EYE_SIZE})")
    ap.add_argument("--crop-scale", type=float, help=f"crop / box side (default {CROP_SCALE}, eyes {EYE_SCALE})")
    ap.add_argument("--lookalikes", type=float, default=LOOKALIKE_FRACTION,
                    help=f"face task: share of negative renders cut on a lookalike (default {LOOKALIKE_FRACTION})")
    ap.add_argument("--hands", type=float, default=HAND_FRACTION,
                    help=f"face task: share of the other negative renders cut on a hand alone (default {HAND_FRACTION})")
    ap.add_argument("--photos", type=Path,
                    help="face task: a folder of face-free photos (python -m facemocap.tools.textures) for backgrounds")
    ap.add_argument("--photo-share", type=float, default=PHOTO_FRACTION,
                    help=f"face task, with --photos: share of renders on a photo (default {PHOTO_FRACTION})")
    ap.add_argument("--eye-face-px", type=int, nargs=2, metavar=("LO", "HI"),
                    help=f"eyes task: face widths drawn log-uniform in LO-HI px on a canvas that grows with them "
                         f"(default: {EYE_FACE_PX[0]}-{EYE_FACE_PX[1]} px, uniform, on a {EYE_CANVAS} px canvas)")
    ap.add_argument("--hidden-eyes", choices=("label", "negative"), default="label",
                    help="eyes task: an eye the camera does not see (behind the nose, under hair) keeps its six labels "
                         "(label, the default and every eye stage's data before session 35) or is a negative sample")
    ap.add_argument("--acquire", type=float, default=0.0,
                    help=f"face task: share of positive renders whose first crop is {ACQUIRE_SCALE[0]}-{ACQUIRE_SCALE[1]}x too large (default 0)")
    args = ap.parse_args(argv)
    eyes = args.task == "eyes"
    args.size = args.size or (EYE_SIZE if eyes else INPUT_SIZE)
    args.crop_scale = args.crop_scale or (EYE_SCALE if eyes else CROP_SCALE)

    photos = None if eyes or args.photos is None else str(args.photos)
    if photos:
        from facemocap.synth.backgrounds import photo_files
        try:
            photos_in(photos)                                       # fail here, not in every worker
        except (OSError, ValueError) as e:
            raise SystemExit(f"--photos: {e}")
        listing = "".join(f"{p.name}:{file_sha256(p)}\n" for p in photo_files(photos))
        photos_digest = hashlib.sha256(listing.encode()).hexdigest()
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {"input_size": args.size, "crop_scale": args.crop_scale, "seed": args.seed, "shard": SHARD,
            "count": args.count, "val_count": args.val_count, "task": args.task,
            "info_keys": list(EYE_INFO_KEYS if eyes else INFO_KEYS),
            "negative_fraction": 0.0 if eyes else NEGATIVE_FRACTION, "crops_per_render": CROPS_PER_RENDER,
            "lookalike_fraction": 0.0 if eyes else args.lookalikes, "hand_fraction": 0.0 if eyes else args.hands,
            "photo_fraction": args.photo_share if photos else 0.0, "photos": photos_digest if photos else None,
            "acquire_fraction": 0.0 if eyes else args.acquire,
            "canvas": (EYE_CANVAS if not args.eye_face_px else "grows") if eyes else canvas_for(args.size),
            "face_px": list(args.eye_face_px or EYE_FACE_PX) if eyes else list(zoomed(FACE_PX, args.size)),
            "hidden_eyes": args.hidden_eyes if eyes else None,
            "renderer": renderer_version(), "channels": "gray"}
    meta_path = args.out / "dataset.json"
    if meta_path.exists():
        old = json.loads(meta_path.read_text())
        # sets rendered before these options had none of them
        before = {"lookalike_fraction": 0.0, "hand_fraction": 0.0, "photo_fraction": 0.0, "photos": None,
                  "acquire_fraction": 0.0, "hidden_eyes": "label" if eyes else None}
        for key in ("input_size", "crop_scale", "seed", "shard", *before):
            if old.get(key, before.get(key)) != meta[key]:
                raise SystemExit(f"{meta_path}: {key} is {old.get(key)!r}, not {meta[key]!r}; use another --out")
        if "face_px" in old and old["face_px"] != meta["face_px"]:
            raise SystemExit(f"{meta_path}: face_px is {old['face_px']!r}, not {meta['face_px']!r}; use another --out")
    meta_path.write_text(json.dumps(meta, indent=1))
    t0 = time.perf_counter()
    for split, count in (("val", args.val_count), ("train", args.count)):
        if eyes:
            options = {"face_px": tuple(args.eye_face_px)} if args.eye_face_px else {}
            if args.hidden_eyes == "negative":
                options["hidden_negative"] = True
        else:
            options = {"lookalike_fraction": args.lookalikes, "hand_fraction": args.hands, "photos": photos,
                       "photo_fraction": args.photo_share, "acquire_fraction": args.acquire}
        render_split(args.out, split, count, args.seed, args.workers, args.size, args.crop_scale, args.task, **options)
    print(f"done in {(time.perf_counter() - t0) / 60:.1f} min -> {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
