"""The mean of several fine-tunes' weights, as one checkpoint that exports like any other.

Fine-tunes of one lineage sit in one basin of the loss, so the mean of their parameters (BatchNorm
statistics included) is a network whose readings lie between theirs, at one network's cost: a "model
soup" (Wortsman et al. 2022). Session 25 averaged four face-model fine-tunes this way; session 34 made eye
stage EK23 from EK2 and EK3 (docs/model.md).

    python -m facemocap.tools.average_checkpoints runs/s33/eyes-EK2/ckpt.pt runs/s34/eyes-EK3/ckpt.pt \\
        --out runs/s34/eyes-EK23/ckpt.pt
    python -m facemocap.tools.export_onnx runs/s34/eyes-EK23/ckpt.pt --out candidates/eyes-EK23.onnx
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from facemocap.tools.train_landmarks import save

# What must agree for the mean to be one network: its shape, its input and what it was trained for.
SAME = ("task", "input_size", "crop_scale")
SAME_CONFIG = ("width", "extra", "head")


def average(states: list[dict]) -> dict:
    """One checkpoint: the mean of ``states``' float tensors; integer ones (BatchNorm's batch counts), the
    run's bookkeeping and its recipe from the last state; the training shards of all of them, in order."""
    if len(states) < 2:
        raise ValueError("averaging needs two checkpoints or more")
    last = states[-1]
    for s in states[:-1]:
        for k in SAME:
            if s.get(k) != last.get(k):
                raise ValueError(f"checkpoints differ in {k}: {s.get(k)!r} and {last.get(k)!r}")
        for k in SAME_CONFIG:
            if s["config"].get(k) != last["config"].get(k):
                raise ValueError(f"checkpoints differ in config {k}: {s['config'].get(k)!r} and {last['config'].get(k)!r}")
        if s["model"].keys() != last["model"].keys() or any(
                s["model"][k].shape != v.shape for k, v in last["model"].items()):
            raise ValueError("checkpoints hold different networks (their tensors differ in names or shapes)")
    model = {}
    for k, v in last["model"].items():
        if v.is_floating_point():
            model[k] = (sum(s["model"][k].double() for s in states) / len(states)).to(v.dtype)
        else:
            model[k] = v.clone()
    shards = list(dict.fromkeys(p for s in states for p in s["shards"]))
    return {**last, "model": model, "optimizer": None, "metrics": {}, "shards": shards}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m facemocap.tools.average_checkpoints", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoints", type=Path, nargs="+", help="two or more ckpt.pt of one lineage")
    ap.add_argument("--out", type=Path, required=True, help="where to write the averaged checkpoint")
    args = ap.parse_args(argv)
    for p in args.checkpoints:
        if not p.is_file():
            print(f"error: no checkpoint at {p}", file=sys.stderr)
            return 2
    try:
        state = average([torch.load(p, map_location="cpu", weights_only=False) for p in args.checkpoints])
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    state["averaged_from"] = [str(p) for p in args.checkpoints]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save(args.out, state)
    print(f"wrote {args.out}: the mean of {len(args.checkpoints)} checkpoints")
    return 0


if __name__ == "__main__":
    sys.exit(main())
