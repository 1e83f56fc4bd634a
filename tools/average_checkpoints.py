"""The mean of several fine-tunes' weights, as one checkpoint that exports like any other.

Fine-tunes of one lineage sit in one basin of the loss, so the mean of their parameters (BatchNorm
statistics included) is a network whose readings lie between theirs, at one network's cost: a "model
soup" (Wortsman et al. 2022). Session 25 averaged four face-model fine-tunes this way; session 34 made eye
stage EK23 from EK2 and EK3 (docs/model.md).

    python -m facemocap.tools.average_checkpoints runs/s33/eyes-EK2/ckpt.pt runs/s34/eyes-EK3/ckpt.pt \\
        --out runs/s34/eyes-EK23/ckpt.pt
    python -m facemocap.tools.export_onnx runs/s34/eyes-EK23/ckpt.pt --out candidates/eyes-EK23.onnx

Exported models average the same way (``average_models``), for a lineage whose checkpoints are gone (they stay out
of git; the shipped .onnx is then the one copy): their weights are the ones export folded each BatchNorm into, a
network of the same function class, so their mean is the soup of the folded networks. Session 37 made FK23 so (it
failed its rule and was not kept):

    python -m facemocap.tools.average_checkpoints facemocap/models/landmarks.onnx runs/s37/FK3.onnx \\
        --out runs/s37/FK23.onnx
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import onnx
import onnx.numpy_helper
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


# Metadata an exported model's mean must share with every input: what the runtime reads to feed it and read it.
SAME_METADATA = ("facemocap.input_size", "facemocap.channels", "facemocap.mean", "facemocap.std",
                 "facemocap.crop_scale", "facemocap.landmark_order", "facemocap.confidence")


def _graph_signature(model: onnx.ModelProto) -> tuple:
    g = model.graph
    return ([(n.op_type, tuple(n.input), tuple(n.output)) for n in g.node],
            [(i.name, tuple(i.dims), i.data_type) for i in g.initializer])


def average_models(models: list[onnx.ModelProto]) -> onnx.ModelProto:
    """One model: the mean of ``models``' floating-point weights, their graph (which must be one graph), and the last
    one's metadata except ``facemocap.training_data``, which names the inputs' digests in order."""
    if len(models) < 2:
        raise ValueError("averaging needs two models or more")
    last = models[-1]
    metas = [{p.key: p.value for p in m.metadata_props} for m in models]
    for m, meta in zip(models[:-1], metas):
        for k in SAME_METADATA:
            if meta.get(k) != metas[-1].get(k):
                raise ValueError(f"models differ in {k}: {meta.get(k)!r} and {metas[-1].get(k)!r}")
        if _graph_signature(m) != _graph_signature(last):
            raise ValueError("models hold different networks (their graphs or weights' shapes differ)")
    out = onnx.ModelProto()
    out.CopyFrom(last)
    for k, init in enumerate(out.graph.initializer):
        arrays = [onnx.numpy_helper.to_array(m.graph.initializer[k]) for m in models]
        if arrays[0].dtype.kind == "f":
            mean = np.mean([a.astype(np.float64) for a in arrays], axis=0).astype(arrays[0].dtype)
            init.CopyFrom(onnx.numpy_helper.from_array(mean, init.name))
    digests = [meta.get("facemocap.training_data", "unknown") for meta in metas]
    for p in out.metadata_props:
        if p.key == "facemocap.training_data":
            p.value = "mean of " + " + ".join(d.split(";")[0] for d in digests) + " (average_checkpoints)"
    onnx.checker.check_model(out)
    return out


def _average_onnx(paths: list[Path], out: Path) -> None:
    files = [p.read_bytes() for p in paths]
    model = average_models([onnx.load_model_from_string(b) for b in files])
    out.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(out))
    cards = [json.loads(p.with_suffix(".json").read_text()) if p.with_suffix(".json").exists() else {} for p in paths]
    card = {**cards[-1], "bytes": out.stat().st_size, "averaged_from": [str(p) for p in paths],
            "averaged_sha256": [hashlib.sha256(b).hexdigest() for b in files],
            "training": [c.get("training") for c in cards], "validation_synthetic": None}
    out.with_suffix(".json").write_text(json.dumps(card, indent=1) + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m facemocap.tools.average_checkpoints", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoints", type=Path, nargs="+", help="two or more ckpt.pt of one lineage, or exported .onnx")
    ap.add_argument("--out", type=Path, required=True, help="where to write the averaged checkpoint (or .onnx)")
    args = ap.parse_args(argv)
    for p in args.checkpoints:
        if not p.is_file():
            print(f"error: no checkpoint at {p}", file=sys.stderr)
            return 2
    onnx_inputs = [p.suffix == ".onnx" for p in args.checkpoints]
    if any(onnx_inputs):
        if not all(onnx_inputs) or args.out.suffix != ".onnx":
            print("error: exported models (.onnx) average only with each other, into an .onnx", file=sys.stderr)
            return 2
        try:
            _average_onnx(args.checkpoints, args.out)
        except ValueError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        print(f"wrote {args.out}: the mean of {len(args.checkpoints)} exported models")
        return 0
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
