"""Train the 68-point landmark regressor on rendered crops (PyTorch, CPU, one readable script).

The config is the block of module-level names below; override any of them on the command line as
``--name=value`` (nanoGPT style). The run checkpoints to ``OUT/ckpt.pt`` every few minutes and
resumes from it, and it re-scans the dataset folder while it trains, so it can start while
``render_dataset.py`` is still writing shards.

    python -m facemocap.tools.train_landmarks --data=data/synth-v1 --out=runs/lm-v1 --budget_minutes=45
    python -m facemocap.tools.export_onnx runs/lm-v1/ckpt.pt
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from facemocap.server.crop import FLIP_68
from facemocap.tools.render_dataset import EYE_INFO_KEYS, INFO_KEYS, KIND_ACQUIRE, KIND_DETECT, KIND_TRACK

# ----------------------------------------------------------------------------- config
data = "data/synth-v1"       # folder written by render_dataset.py (train/ and val/ shards)
out = "runs/lm-v1"           # checkpoint folder
budget_minutes = 45.0        # the learning-rate schedule spans this much training time...
max_steps = 0                # ...or, when set, this many steps, the same run on any machine (0 = spend the budget)
batch_size = 64
lr = 3e-3
min_lr_frac = 0.02
warmup_steps = 300
weight_decay = 1e-4
wing_w, wing_eps = 10.0, 2.0  # wing loss, in crop pixels...
wing_px = 0                   # ...of a crop this many pixels wide (0: the net's input), so that nets of other input sizes
                              # can be trained with the same loss of the same normalised errors
input_size = 0                # the net's input side (0: the data's). Smaller than the data's: each crop is shrunk to it
                              # after augmentation (INTER_AREA), the same crops at a lower resolution (session 40's control)
eye_weight = 2.5              # loss weight of the eye points 36-47 (lid gaps are a few pixels: blinks)
lid_weight = 0.0              # weight of the lid-gap loss (upper minus lower lid points, see lid_gap_loss)
conf_weight = 1.0             # weight of the confidence (face-in-crop) loss
eye_open = 0.0                # eye task: the confidence learns that the eye is open, its target rising from 0 at half
                              # this openness (the renderer's eye_open) to 1 at it (``open_target``); 0: off, the
                              # confidence of an eye crop is trained to 1 and unused. Session 29: a narrowed eye
                              # (a smile, the other eye of a wink) is read as shut by its lid points alone; EO (0.16)
                              # told them apart but read real fast blinks as open, and was not shipped
noise_negatives = 0.0         # share of negative crops replaced by noise images (session 22: fine-tunes left the
                              # confidence on noise wherever it fell, J2 found a "face" in 13 of 20 noise images)
detail = 0.0                  # share of crops whose local contrast is scaled (``local_contrast``): rendered
                              # edges are crisper than real ones (a jaw is a weak edge on a photo, session 4)
restyle = 0.0                 # share of crops given another look (``another_look``): session 25 found real faces read
                              # as unlike the renders as a whole (session 28's DS, 0.5: AFW unchanged, renders worse)
width = 1.0                   # channel multiplier of the network
extra = 0                     # residual blocks added at S/8 and at S/16 (fine-tuning can grow a net to more)
head = "fc"                   # "fc": one layer over the whole S/16 map; "local": per point, a score per S/8 cell
                              # and each cell's own offset to it (LandmarkNet); fine-tuning can swap the head
local_weight = 1.0            # weight of the local head's cell losses (local_head_loss)
threads = 2                   # torch threads (the machine has 2 cores)
eval_every_s = 150.0
ckpt_every_s = 180.0
reload_every_s = 120.0        # look for new shards this often
log_every = 50
seed = 0
init = ""                     # fine-tune: start from this checkpoint's (or shipped .onnx model's) weights,
                              # with a fresh optimizer and schedule
# -----------------------------------------------------------------------------

MEAN, STD = 0.5, 0.25  # input = (pixel / 255 - MEAN) / STD


# ----------------------------------------------------------------------------- model
def conv_bn(cin: int, cout: int, k: int = 3, stride: int = 1, groups: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, k // 2, groups=groups, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


def separable(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    """Depthwise 3x3 then pointwise 1x1 (MobileNet v1 block)."""
    return nn.Sequential(conv_bn(cin, cin, 3, stride, cin), conv_bn(cin, cout, 1))


class Residual(nn.Module):
    """x + (depthwise 3x3, pointwise 1x1, BN) of x, then ReLU. The last BN starts at zero, so a block
    added to a trained net starts as the identity and the grown net computes what the old one did."""

    def __init__(self, c: int):
        super().__init__()
        self.body = nn.Sequential(conv_bn(c, c, 3, 1, c), nn.Conv2d(c, c, 1, bias=False), nn.BatchNorm2d(c))
        nn.init.zeros_(self.body[2].weight)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.body(x))


class LocalHead(nn.Module):
    """Per point, a score for every cell of the S/8 grid and each cell's own estimate of where the point
    is (its centre plus an offset, in cells); the point is the score-weighted mean of the estimates.

    Why: a fully connected layer over the whole map reads real faces' expressions at about half their
    size (Session 25 in docs/model.md), a regression toward the mean shape; here each point is placed by
    the cells that see it. The S/16 features (the whole face in view) are brought up to S/8 and added to
    the S/8 ones (a feature-pyramid step). Soft weighting rather than the best cell keeps the output
    smooth from frame to frame when two neighbouring cells score alike (argmax would jump).
    """

    def __init__(self, c_mid: int, c_end: int, n_cells: int, n_points: int):
        super().__init__()
        self.lateral = conv_bn(c_end, c_mid, 1)
        self.fuse = separable(c_mid, c_mid)
        self.out = nn.Conv2d(c_mid, 3 * n_points, 1)
        self.n_points, self.n_cells = n_points, n_cells
        ij = (torch.arange(n_cells, dtype=torch.float32) + 0.5) / n_cells
        gy, gx = torch.meshgrid(ij, ij, indexing="ij")
        self.register_buffer("centres", torch.stack([gx.flatten(), gy.flatten()], 1))   # (cells², 2), 0..1
        nn.init.normal_(self.out.weight, std=1e-3)
        nn.init.zeros_(self.out.bias)

    def forward(self, s8: torch.Tensor, s16: torch.Tensor):
        """-> points (N, P, 2), cell logits (N, P, cells²), each cell's estimate (N, P, cells², 2)."""
        up = F.interpolate(self.lateral(s16), scale_factor=2.0, mode="nearest")
        y = self.out(self.fuse(s8 + up)).flatten(2)                    # (N, 3P, cells²)
        p = self.n_points
        logits = y[:, :p]
        offsets = torch.stack([y[:, p:2 * p], y[:, 2 * p:]], -1)       # (N, P, cells², 2), in cells
        estimates = self.centres + offsets / self.n_cells
        points = (torch.softmax(logits, -1).unsqueeze(-1) * estimates).sum(2)
        return points, logits, estimates


class LandmarkNet(nn.Module):
    """Gray crop -> 68 points (crop-normalised, 0..1) and a face-in-crop confidence logit.

    Four stride-2 stages bring S to S/16. The points come from one of two heads: ``fc``, a fully
    connected layer over the whole final feature map (keeps where things are, unlike global pooling),
    as an offset from the mean training shape; or ``local`` (LocalHead), cells of the S/8 grid that
    each place the points they see. The confidence comes from pooled features.
    """

    def __init__(self, input_size: int = 80, width: float = 1.0, mean_shape: np.ndarray | None = None,
                 n_points: int = 68, extra: int = 0, head: str = "fc"):
        super().__init__()
        if head not in ("fc", "local"):
            raise ValueError(f"head must be 'fc' or 'local', not {head!r}")
        self.input_size, self.width, self.extra, self.head = input_size, width, extra, head
        c = [max(8, int(round(x * width))) for x in (16, 32, 64, 128, 256)]
        self.features = nn.Sequential(
            conv_bn(1, c[0], 3, 2),
            separable(c[0], c[1], 2), separable(c[1], c[1]),
            separable(c[1], c[2], 2), separable(c[2], c[2]),
            separable(c[2], c[3], 2), separable(c[3], c[3]), separable(c[3], c[3]),
            separable(c[3], c[4]),
        )
        # `extra` residual blocks at S/8 (c[2]) and at S/16 (c[4]): depth that can be added to a trained
        # net (see Residual); apart so that the original layers keep their names.
        self.extra_mid = nn.Sequential(*[Residual(c[2]) for _ in range(extra)])
        self.extra_end = nn.Sequential(*[Residual(c[4]) for _ in range(extra)])
        n = input_size // 16
        self.n_points = n_points
        if head == "fc":
            self.squeeze = conv_bn(c[4], 48, 1)
            self.points = nn.Linear(48 * n * n, 2 * n_points)
        else:
            self.local = LocalHead(c[2], c[4], input_size // 8, n_points)
        self.conf = nn.Sequential(nn.Linear(c[4], 64), nn.ReLU(inplace=True), nn.Linear(64, 1))
        shape = np.full((n_points, 2), 0.5, np.float32) if mean_shape is None else mean_shape
        self.register_buffer("mean_shape", torch.as_tensor(shape, dtype=torch.float32).reshape(2 * n_points))
        if head == "fc":     # (after the confidence's init, as before the local head: a seed gives the same net)
            nn.init.normal_(self.points.weight, std=1e-3)
            nn.init.zeros_(self.points.bias)

    def resized(self, input_size: int) -> "LandmarkNet":
        """This net for another input side: the convolutions as they are, the fc head's weights resampled from
        the old S/16 grid to the new one (bilinear, corners to corners) and scaled by the ratio of the grids'
        cells, so that a final map resampled the same way gives the same points (a fine-tune's start)."""
        if self.head != "fc":
            raise ValueError("only the fc head can be resized (the local head's cells are the S/8 grid)")
        net = LandmarkNet(input_size, self.width, n_points=self.n_points, extra=self.extra, head=self.head)
        state = self.state_dict()
        n, m = self.input_size // 16, input_size // 16
        w = state["points.weight"].reshape(-1, self.squeeze[0].out_channels, n, n)
        w = F.interpolate(w, size=(m, m), mode="bilinear", align_corners=True) * (n * n / (m * m))
        state["points.weight"] = w.reshape(w.shape[0], -1)
        net.load_state_dict(state)
        return net

    def _rebuilt(self, extra: int, head: str) -> tuple["LandmarkNet", list[str]]:
        net = LandmarkNet(self.input_size, self.width, n_points=self.n_points, extra=extra, head=head)
        state = {k: v for k, v in self.state_dict().items() if head == self.head or not k.startswith(("squeeze.", "points.", "local."))}
        missing, unexpected = net.load_state_dict(state, strict=False)
        if unexpected:
            raise ValueError(f"cannot rebuild the net: {unexpected[:3]} have no place")
        return net, missing

    def grown(self, extra: int) -> "LandmarkNet":
        """This net with ``extra`` residual blocks per place (more depth, the same function at first)."""
        net, missing = self._rebuilt(extra, self.head)
        if not all(k.startswith("extra_") for k in missing):
            raise ValueError(f"cannot grow a net with {self.extra} extra blocks to {extra}")
        return net

    def with_head(self, head: str) -> "LandmarkNet":
        """This net's features and confidence under a new, untrained ``head`` (a fine-tune's start)."""
        return self._rebuilt(self.extra, head)[0]

    def forward_maps(self, x: torch.Tensor):
        """-> points (N, P, 2), confidence logit (N, 1), and the local head's cell logits and estimates
        (None, None for the fc head)."""
        s8 = self.extra_mid(self.features[:5](x))     # stem and the blocks down to S/8 (64 channels)
        f = self.extra_end(self.features[5:](s8))
        if self.head == "fc":
            pts, logits, estimates = self.mean_shape + self.points(self.squeeze(f).flatten(1)), None, None
        else:
            pts, logits, estimates = self.local(s8, f)
        return pts.reshape(-1, self.n_points, 2), self.conf(f.mean((2, 3))), logits, estimates

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.forward_maps(x)[:2]


class Exported(nn.Module):
    """What ships: confidence as a probability (the runtime contract), not a logit."""

    def __init__(self, net: LandmarkNet):
        super().__init__()
        self.net = net

    def forward(self, image: torch.Tensor):
        pts, logit = self.net(image)
        return pts, torch.sigmoid(logit)


def wing(d: torch.Tensor, w: float, eps: float) -> torch.Tensor:
    """Wing loss (Feng et al. 2018) of absolute errors ``d``, elementwise: log-like when small, L1 when large."""
    c = w - w * math.log(1 + w / eps)
    return torch.where(d < w, w * torch.log1p(d / eps), d - c)


def learning_rate(cfg: dict, step: int, elapsed_s: float) -> float:
    """Linear warm-up, then a cosine down to min_lr_frac over max_steps if set, else over the time budget."""
    frac = step / cfg["max_steps"] if cfg["max_steps"] else elapsed_s / (cfg["budget_minutes"] * 60)
    warm = min(1.0, (step + 1) / cfg["warmup_steps"])
    return cfg["lr"] * warm * (cfg["min_lr_frac"] + (1 - cfg["min_lr_frac"]) * 0.5 * (1 + math.cos(math.pi * min(frac, 1.0))))


def wing_loss(pred: torch.Tensor, target: torch.Tensor, w: float, eps: float,
              point_weight: torch.Tensor | None = None) -> torch.Tensor:
    """Wing loss per sample (``wing``), optionally weighted per point."""
    loss = wing((pred - target).abs(), w, eps)
    if point_weight is not None:
        return (loss * point_weight[None, :, None]).sum(dim=(1, 2)) / (2 * point_weight.sum())
    return loss.mean(dim=(1, 2))


def local_head_loss(logits: torch.Tensor, estimates: torch.Tensor, target: torch.Tensor, centres: torch.Tensor,
                    size: int, w: float, eps: float, point_weight: torch.Tensor) -> torch.Tensor:
    """Per sample: the local head's cell losses (LocalHead), beside the wing loss on its points.

    Scores: KL divergence from a Gaussian over the cells around the true point (sigma 0.75 cells, so
    that neighbouring cells share the score and the soft mean moves smoothly). Estimates: the wing loss
    of each cell's own estimate, weighted by closeness (sigma 1 cell), so every cell that may carry weight
    places the point, not only the one it falls in.
    """
    n_cells = math.isqrt(centres.shape[0])
    d2 = ((centres[None, None] - target[:, :, None]) * n_cells).pow(2).sum(-1)     # (N, P, cells²), in cells²
    q = torch.softmax(-d2 / (2 * 0.75 ** 2), -1)
    kl = (q * (torch.log(q.clamp_min(1e-12)) - torch.log_softmax(logits, -1))).sum(-1)
    near = torch.softmax(-d2 / 2.0, -1)      # (a softmax: a point far outside the crop still has weights)
    per_cell = wing(((estimates - target[:, :, None]) * size).abs(), w, eps).mean(-1)
    placed = (per_cell * near).sum(-1)
    return ((kl + placed) * point_weight).sum(1) / point_weight.sum()


# What differs between the two tasks (the dataset's "task"): the face model's 68 points, or one eye's
# six (the right eye mirrored into the left's layout, facemocap.server.crop.EYE_MIRROR).
TASKS = {
    "face": {"n_points": 68, "flip": FLIP_68, "norm": (36, 45), "lids": [[37, 41], [38, 40], [43, 47], [44, 46]]},
    "eyes": {"n_points": 6, "flip": np.array([3, 2, 1, 0, 5, 4]), "norm": (0, 3), "lids": [[1, 5], [2, 4]]},
}


def lid_gap_loss(pred: torch.Tensor, target: torch.Tensor, eps: float, lids: torch.Tensor) -> torch.Tensor:
    """Per sample: wing-like (log) error of the four upper-minus-lower lid vectors, in crop pixels.

    The point loss alone lets a small net predict an average eye that is never closed: a blink moves
    four points by 1-3 px, less than the face's placement error. This term sees only the opening.
    """
    gap_p = pred[:, lids[:, 0]] - pred[:, lids[:, 1]]
    gap_t = target[:, lids[:, 0]] - target[:, lids[:, 1]]
    return torch.log1p((gap_p - gap_t).abs() / eps).mean(dim=(1, 2))


def open_target(openness: np.ndarray, full: float) -> np.ndarray:
    """The eye-open target for renders of this openness: 0 up to ``full``/2 (the lids all but meet: the
    iris is hidden), 1 from ``full`` on, linear between. An unknown openness counts as open."""
    return np.clip(np.nan_to_num(openness, nan=full) / full * 2.0 - 1.0, 0.0, 1.0).astype(np.float32)


def nme(pred: np.ndarray, target: np.ndarray, norm: tuple[int, int] = (36, 45)) -> np.ndarray:
    """Per-sample mean point error over the distance of the `norm` points (300-W: the outer eye
    corners; for an eye, its own corners)."""
    iod = np.linalg.norm(target[:, norm[1]] - target[:, norm[0]], axis=1)
    return np.linalg.norm(pred - target, axis=2).mean(axis=1) / np.maximum(iod, 1e-6)


# ----------------------------------------------------------------------------- data
def load_split(folder: Path, known: dict[str, dict]) -> dict[str, dict]:
    """Load every finished shard in `folder` not already in `known` (dict name -> arrays)."""
    for path in sorted(folder.glob("shard_*.npz")):
        if path.name.endswith(".tmp.npz") or str(path) in known:
            continue
        with np.load(path) as z:
            known[str(path)] = {k: z[k] for k in ("images", "points", "conf", "info")}
    return known


def stack(shards: dict[str, dict]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([s[k] for s in shards.values()]) for k in ("images", "points", "conf", "info")}


def hflip(image: np.ndarray, points: np.ndarray, flip: np.ndarray = FLIP_68) -> tuple[np.ndarray, np.ndarray]:
    """Mirror a crop and its crop-normalised points (pixel u -> S - 1 - u, left/right swapped)."""
    s = image.shape[1]
    return image[:, ::-1], points[flip] * [-1, 1] + [(s - 1) / s, 0]


# A detector re-acquire's crop is further off than render_dataset's detector-like jitter: measured on
# renders (the cascade on 250 faces with |yaw| <= 45, facemocap.server.detect.crop_for_box vs the
# landmark crop), its centre is off by 0.11 box sides (median), 0.23 (90th percentile). Training adds
# this per-axis shift (in box sides) to those crops so the model learns to read them.
DETECT_EXTRA_SHIFT = 0.09


def noise_image(s: int, rng: np.random.Generator) -> np.ndarray:
    """A face-free s x s gray image of noise: uniform or Gaussian, at one scale from pixel to coarse blobs."""
    small = max(2, int(s / rng.choice([1, 2, 4, 8, 16])))
    x = rng.uniform(0, 255, (small, small)) if rng.random() < 0.5 else rng.normal(rng.uniform(40, 215), rng.uniform(10, 80), (small, small))
    x = cv2.resize(x.astype(np.float32), (s, s), interpolation=cv2.INTER_NEAREST if rng.random() < 0.5 else cv2.INTER_LINEAR)
    return np.clip(x, 0, 255).astype(np.uint8)


def local_contrast(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Detail about a blurred base scaled by a random gain: below 1 edges and features fade (a photo's
    jaw against its neck), above 1 they sharpen with halos (a camera's sharpening)."""
    base = cv2.GaussianBlur(x, (0, 0), rng.uniform(1.5, 6.0))
    return base + (x - base) * rng.uniform(0.35, 1.5)


def another_look(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The crop with another look: its gray levels through a random rising curve (five knots, stretched
    to a random range) and times a smooth random light field (3 x 3 gains of 0.55-1.45, cubic), so that
    the surfaces' tones, the shading and the contrast of the same face change and its shape does not."""
    knots = np.sort(rng.uniform(0, 1, 5))
    knots = (knots - knots[0]) / max(knots[-1] - knots[0], 1e-6)
    lo, hi = rng.uniform(0, 60), rng.uniform(195, 255)
    curved = np.interp(x, np.linspace(0, 255, 5), lo + (hi - lo) * knots)
    field = cv2.resize(rng.uniform(0.55, 1.45, (3, 3)).astype(np.float32), x.shape[::-1], interpolation=cv2.INTER_CUBIC)
    return (curved * np.clip(field, 0.3, None)).astype(np.float32)


def augment(images: np.ndarray, points: np.ndarray, conf: np.ndarray, rng: np.random.Generator,
            detect: np.ndarray | None = None, crop_scale: float = 1.5, flip: np.ndarray = FLIP_68,
            noise_negatives: float = 0.0, detail: float = 0.0, restyle: float = 0.0):
    """On-the-fly augmentation of a batch of gray crops (the list in the team's notes).

    Geometry: horizontal flip with the 68-point table, a small extra similarity jitter. Photometry
    and sensor: brightness, contrast, gamma, blur, motion blur, noise, JPEG, low resolution, black
    borders, and an occluding patch cut from another crop of the batch. ``noise_negatives``: that share
    of the negatives (conf <= 0.5) becomes a noise image first (``noise_image``). ``detail``: the
    share of crops given ``local_contrast``, ``restyle`` the share given ``another_look``. Each draws nothing
    when 0, so earlier recipes see the same augmentation.
    """
    n, s = images.shape[:2]
    images = images.copy()
    points = points.copy()
    for i in range(n):
        if noise_negatives and conf[i] <= 0.5 and rng.random() < noise_negatives:   # no draw when off
            images[i] = noise_image(s, rng)
        img, pts = images[i], points[i]
        if rng.random() < 0.5:
            img, pts = hflip(img, pts, flip)
        far = detect is not None and detect[i]
        if conf[i] > 0.5 and (far or rng.random() < 0.5):
            angle, scale = rng.normal(0, 6), math.exp(rng.normal(0, 0.05))
            m = cv2.getRotationMatrix2D((s / 2, s / 2), angle, scale)
            m[:, 2] += rng.normal(0, (DETECT_EXTRA_SHIFT / crop_scale if far else 0.02) * s, 2)
            img = cv2.warpAffine(np.ascontiguousarray(img), m, (s, s), borderMode=cv2.BORDER_REPLICATE)
            pts = ((pts * s) @ m[:, :2].T + m[:, 2]) / s
        x = img.astype(np.float32)
        if rng.random() < 0.1:
            k = int(rng.choice([3, 5, 7]))
            x = cv2.GaussianBlur(x, (k, k), 0) if rng.random() < 0.5 else cv2.medianBlur(x, 3 if k > 3 else k)
        if rng.random() < 0.1:
            k = int(rng.integers(3, 8))
            kern = np.zeros((k, k), np.float32)
            kern[k // 2, :] = 1.0 / k
            kern = cv2.warpAffine(kern, cv2.getRotationMatrix2D(((k - 1) / 2, (k - 1) / 2), rng.uniform(0, 180), 1), (k, k))
            x = cv2.filter2D(x, -1, kern / max(kern.sum(), 1e-6))
        if rng.random() < 0.15:
            f = rng.uniform(0.3, 0.7)
            small = cv2.resize(x, (max(8, int(s * f)),) * 2, interpolation=cv2.INTER_AREA)
            x = cv2.resize(small, (s, s), interpolation=cv2.INTER_LINEAR)
        if detail and rng.random() < detail:
            x = local_contrast(x, rng)
        if restyle and rng.random() < restyle:
            x = another_look(x, rng)
        # brightness, contrast around the mean, gamma
        mu = x.mean()
        x = (x - mu) * rng.uniform(0.5, 1.5) + mu * rng.uniform(0.5, 1.5)
        x = 255.0 * (np.clip(x, 0, 255) / 255.0) ** rng.uniform(0.6, 1.6)
        if rng.random() < 0.25:
            x = x + rng.normal(0, rng.uniform(2, 12), x.shape)
        if rng.random() < 0.25:
            ok, buf = cv2.imencode(".jpg", np.clip(x, 0, 255).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(40, 91))])
            x = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE).astype(np.float32)
        if rng.random() < 0.15:   # an occluder: a patch of another crop (hands, hair, objects)
            j = int(rng.integers(n))
            h, w = (int(rng.uniform(0.15, 0.45) * s) for _ in range(2))
            y0, x0 = (int(rng.integers(0, s - v)) for v in (h, w))
            sy, sx = (int(rng.integers(0, s - v)) for v in (h, w))
            x[y0:y0 + h, x0:x0 + w] = images[j, sy:sy + h, sx:sx + w]
        if rng.random() < 0.08:   # black borders, up to a quarter of a side
            side, b = int(rng.integers(4)), int(rng.uniform(0.05, 0.25) * s)
            if side == 0: x[:b] = 0
            elif side == 1: x[-b:] = 0
            elif side == 2: x[:, :b] = 0
            else: x[:, -b:] = 0
        images[i] = np.clip(x, 0, 255).astype(np.uint8)
        points[i] = pts
    return images, points


def to_tensor(images: np.ndarray) -> torch.Tensor:
    x = torch.from_numpy(np.ascontiguousarray(images)).float().unsqueeze(1)
    # channels-last: oneDNN's (depthwise) convolutions run about 2x faster on CPU in this layout
    return ((x / 255.0 - MEAN) / STD).contiguous(memory_format=torch.channels_last)


@torch.no_grad()
def evaluate(net: LandmarkNet, val: dict[str, np.ndarray], task: str = "face", eye_open: float = 0.0) -> dict[str, float]:
    net.eval()
    preds, confs = [], []
    for i in range(0, len(val["images"]), 256):
        p, c = net(to_tensor(val["images"][i:i + 256]))
        preds.append(p.numpy())
        confs.append(torch.sigmoid(c).numpy()[:, 0])
    net.train()
    pred, conf = np.concatenate(preds), np.concatenate(confs)
    pos = val["conf"] > 0.5
    errors = nme(pred[pos], val["points"][pos], TASKS[task]["norm"])
    if task == "eyes":   # does the predicted opening follow the true one (the point of this model)?
        a, b = TASKS["eyes"]["lids"][0]
        gap = lambda q: np.linalg.norm(q[:, a] - q[:, b], axis=1) / np.linalg.norm(q[:, 3] - q[:, 0], axis=1)
        m = {"nme": float(errors.mean()), "nme_median": float(np.median(errors)),
             "opening_corr": float(np.corrcoef(gap(pred[pos]), gap(val["points"][pos]))[0, 1])}   # hidden eyes have no gap
        if eye_open:     # how often the confidence says open / shut where the target is clearly one or the other
            t = open_target(val["info"][pos, EYE_INFO_KEYS.index("openness")], eye_open)
            sure = (t == 0) | (t == 1)
            m["open_acc"] = float(((conf[pos] > 0.5) == (t > 0.5))[sure].mean())
        return m
    kind = val["info"][pos, INFO_KEYS.index("kind")]
    return {"nme": float(errors.mean()), "nme_median": float(np.median(errors)),
            "nme_track": float(errors[kind == KIND_TRACK].mean()) if (kind == KIND_TRACK).any() else float("nan"),
            "nme_detect": float(errors[kind == KIND_DETECT].mean()) if (kind == KIND_DETECT).any() else float("nan"),
            "conf_pos": float(conf[pos].mean()), "conf_neg": float(conf[~pos].mean()) if (~pos).any() else float("nan"),
            "conf_acc": float(((conf > 0.5) == pos).mean())}


# ----------------------------------------------------------------------------- main
def configure(argv: list[str]) -> dict:
    """Apply --name=value overrides to the config block above."""
    cfg = {k: v for k, v in globals().items()
           if not k.startswith("_") and isinstance(v, (int, float, str)) and k not in ("MEAN", "STD")}
    for arg in argv:
        if not arg.startswith("--") or "=" not in arg:
            raise SystemExit(f"expected --name=value, got {arg!r}")
        key, value = arg[2:].split("=", 1)
        if key not in cfg:
            raise SystemExit(f"unknown config key {key!r}; keys: {', '.join(sorted(cfg))}")
        cfg[key] = type(cfg[key])(value)
    return cfg


def net_from_state(state: dict) -> LandmarkNet:
    """The network a checkpoint (``save``) holds: its shape from the run's config, then its weights."""
    net = LandmarkNet(state["input_size"], state["config"]["width"], n_points=TASKS[state.get("task", "face")]["n_points"],
                      extra=state["config"].get("extra", 0), head=state["config"].get("head", "fc"))
    net.load_state_dict(state["model"])
    return net


def save(path: Path, state: dict) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    cfg = configure(sys.argv[1:] if argv is None else argv)
    torch.manual_seed(cfg["seed"])
    torch.set_num_threads(cfg["threads"])
    cv2.setNumThreads(1)
    data_dir, out_dir = Path(cfg["data"]), Path(cfg["out"])
    out_dir.mkdir(parents=True, exist_ok=True)
    meta = json.loads((data_dir / "dataset.json").read_text())
    data_size = int(meta["input_size"])
    size = cfg["input_size"] or data_size
    if size > data_size:
        raise SystemExit(f"input_size {size} is larger than the data's crops ({data_size} px)")
    shrink = (lambda images: images) if size == data_size else \
        (lambda images: np.stack([cv2.resize(x, (size, size), interpolation=cv2.INTER_AREA) for x in images]))
    wing_scale = cfg["wing_px"] or size
    task = meta.get("task", "face")
    spec = TASKS[task]

    train_shards = load_split(data_dir / "train", {})
    val = stack(load_split(data_dir / "val", {}))
    val["images"] = shrink(val["images"])
    if not train_shards:
        raise SystemExit(f"no training shards in {data_dir / 'train'}")
    train = stack(train_shards)
    ckpt_path = out_dir / "ckpt.pt"

    def augmented(idx: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Training samples ``idx`` as the network sees them (``augment``; detector and acquisition crops flagged)."""
        detect = np.isin(train["info"][idx, INFO_KEYS.index("kind")], (KIND_DETECT, KIND_ACQUIRE)) if task == "face" else None
        images, points = augment(train["images"][idx], train["points"][idx], train["conf"][idx], rng, detect,
                                 meta["crop_scale"], spec["flip"], cfg["noise_negatives"], cfg["detail"], cfg["restyle"])
        return shrink(images), points

    rng0 = np.random.default_rng([cfg["seed"], 1 << 20])   # set-up draws, apart from the training stream
    if ckpt_path.exists():
        state = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        net = net_from_state(state)
        step, elapsed, seen = state["step"], state["elapsed"], state["seen"]
        print(f"resumed {ckpt_path} at step {step}, {elapsed / 60:.1f} min, {seen} samples", flush=True)
    elif cfg["init"].endswith(".onnx"):
        from facemocap.tools.export_onnx import net_from_onnx    # (export imports this module)
        images, _ = augmented(rng0.integers(0, len(train["images"]), 256), rng0)
        net = net_from_onnx(Path(cfg["init"]), to_tensor(images))
        state, step, elapsed, seen = None, 0, 0.0, 0
        print(f"fine-tuning from {cfg['init']} (BatchNorm re-fitted on 256 training crops)", flush=True)
    elif cfg["init"]:
        start = torch.load(cfg["init"], map_location="cpu", weights_only=False)
        net = net_from_state(start)
        state, step, elapsed, seen = None, 0, 0.0, 0
        print(f"fine-tuning from {cfg['init']} (step {start['step']}, {start['elapsed'] / 60:.1f} min)", flush=True)
    else:
        positives = train["conf"] > 0.5
        net = LandmarkNet(size, cfg["width"], train["points"][positives].mean(axis=0), spec["n_points"], cfg["extra"],
                          cfg["head"])
        state, step, elapsed, seen = None, 0, 0.0, 0
    if state is None and net.input_size != size:
        print(f"resizing the net's input: {net.input_size} -> {size} px", flush=True)
        net = net.resized(size)
    if state is None and cfg["extra"] > net.extra:             # (a resumed run keeps its shape)
        print(f"growing the net: {net.extra} -> {cfg['extra']} residual blocks at S/8 and S/16", flush=True)
        net = net.grown(cfg["extra"])
    if state is None and cfg["head"] != net.head:
        print(f"new head: {net.head} -> {cfg['head']} (features and confidence kept, the head untrained)", flush=True)
        net = net.with_head(cfg["head"])
    cfg["width"], cfg["extra"], cfg["head"] = net.width, net.extra, net.head   # the shape a resume or export rebuilds
    net = net.to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg["lr"], weight_decay=cfg["weight_decay"])
    if state is not None:
        opt.load_state_dict(state["optimizer"])
    rng = np.random.default_rng([cfg["seed"], step])
    params = sum(p.numel() for p in net.parameters())
    print(f"model: {params / 1e6:.2f}M params, input {size}x{size} gray; train {len(train['images'])}, "
          f"val {len(val['images'])} samples", flush=True)

    budget_s = cfg["budget_minutes"] * 60
    t_start, t_eval, t_ckpt, t_reload = time.perf_counter(), time.perf_counter(), time.perf_counter(), time.perf_counter()
    elapsed0, window, window_t, window_n = elapsed, [], time.perf_counter(), 0

    def checkpoint(metrics: dict | None = None) -> None:
        save(ckpt_path, {"model": net.state_dict(), "optimizer": opt.state_dict(), "step": step,
                         "elapsed": elapsed, "seen": seen, "config": cfg, "input_size": size,
                         "crop_scale": meta["crop_scale"], "dataset": meta, "task": task,
                         "shards": sorted(train_shards), "train_samples": len(train["images"]),
                         "metrics": metrics})

    point_weight = torch.ones(spec["n_points"])
    if task == "face":
        point_weight[36:48] = cfg["eye_weight"]
    lids = torch.tensor(spec["lids"])
    stop = []   # SIGTERM/SIGINT: checkpoint and leave, to resume later
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.append(True))
    net.train()
    while True:
        elapsed = elapsed0 + time.perf_counter() - t_start
        if stop:
            checkpoint()
            print(f"stopped: saved {ckpt_path} at step {step}, {elapsed / 60:.1f} min", flush=True)
            return 0
        if (cfg["max_steps"] and step >= cfg["max_steps"]) or (not cfg["max_steps"] and elapsed >= budget_s):
            break
        cur_lr = learning_rate(cfg, step, elapsed)
        for g in opt.param_groups:
            g["lr"] = cur_lr

        idx = rng.integers(0, len(train["images"]), cfg["batch_size"])
        conf_t = train["conf"][idx]
        images, points = augmented(idx, rng)
        pred, logit, cell_logits, estimates = net.forward_maps(to_tensor(images))
        target = torch.from_numpy(points)
        positive = torch.from_numpy(conf_t > 0.5)
        lm = wing_loss(pred * wing_scale, target * wing_scale, cfg["wing_w"], cfg["wing_eps"], point_weight)
        if cell_logits is not None:
            lm = lm + cfg["local_weight"] * local_head_loss(cell_logits, estimates, target, net.local.centres, wing_scale,
                                                            cfg["wing_w"], cfg["wing_eps"], point_weight)
        if cfg["lid_weight"]:
            lm = lm + cfg["lid_weight"] * lid_gap_loss(pred * wing_scale, target * wing_scale, cfg["wing_eps"], lids)
        lm = (lm * positive).sum() / positive.sum().clamp(min=1)
        # the confidence's target: the shard's conf_t (a face fills the crop; 1 for an eye crop; it also picks the
        # positives above), or with eye_open whether the eye is open
        conf_target = (open_target(train["info"][idx, EYE_INFO_KEYS.index("openness")], cfg["eye_open"])
                       if task == "eyes" and cfg["eye_open"] else conf_t)
        cl = F.binary_cross_entropy_with_logits(logit[:, 0], torch.from_numpy(conf_target))
        loss = lm + cfg["conf_weight"] * cl
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        seen += len(idx)
        window.append((lm.item(), cl.item()))
        window_n += len(idx)

        if step % cfg["log_every"] == 0:
            lm_avg, cl_avg = np.mean(window, axis=0)
            rate = window_n / (time.perf_counter() - window_t)
            print(f"step {step:6d}  {elapsed / 60:5.1f} min  epoch {seen / len(train['images']):5.2f}  "
                  f"wing {lm_avg:.3f}  conf-bce {cl_avg:.3f}  lr {cur_lr:.2e}  {rate:.0f} img/s", flush=True)
            window, window_t, window_n = [], time.perf_counter(), 0
        now = time.perf_counter()
        if now - t_eval >= cfg["eval_every_s"]:
            m = evaluate(net, val, task, cfg["eye_open"])
            print("val " + "  ".join(f"{k} {v:.4f}" for k, v in m.items()), flush=True)
            t_eval = now
        if now - t_ckpt >= cfg["ckpt_every_s"]:
            checkpoint()
            t_ckpt = now
        if now - t_reload >= cfg["reload_every_s"]:
            before = len(train_shards)
            load_split(data_dir / "train", train_shards)
            if len(train_shards) > before:
                train = stack(train_shards)
                print(f"data: {len(train['images'])} training samples ({len(train_shards) - before} new shards)", flush=True)
            t_reload = now

    metrics = evaluate(net, val, task, cfg["eye_open"])
    print("final val " + "  ".join(f"{k} {v:.4f}" for k, v in metrics.items()), flush=True)
    checkpoint(metrics)
    print(f"saved {ckpt_path} (step {step}, {elapsed / 60:.1f} min, {seen / len(train['images']):.2f} epochs)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
