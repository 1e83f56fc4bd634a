"""Export a training checkpoint to the shipped ONNX model, with the runtime's metadata.

Writes the model (input ``image`` (N, 1, S, S); outputs ``landmarks`` (N, 68, 2) crop-normalised and
``confidence`` (N, 1) in 0..1), puts everything the runtime needs in ``metadata_props``
(docs/architecture.md), checks that onnxruntime and PyTorch agree, and writes a small json card
beside the model.

    python -m facemocap.tools.export_onnx runs/lm-v1/ckpt.pt [--out facemocap/models/landmarks.onnx]
    python -m facemocap.tools.export_onnx --ship candidates/NAME.onnx    # a kept candidate, stamped and packaged

An eye-task checkpoint (``render_dataset --task eyes``) exports the same way to ``eyes.onnx``:
``landmarks`` (N, 6, 2) in the left eye's layout, ``facemocap.landmark_order`` = ``eye6``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import onnx
import onnx.numpy_helper
import onnxruntime as ort
import torch

from facemocap import __version__
from facemocap.tools.render_dataset import manifest_digest
from facemocap.tools.train_landmarks import MEAN, STD, Exported, LandmarkNet, net_from_state

MODELS = Path(__file__).resolve().parents[1] / "facemocap" / "models"
DEFAULT_OUT = {"face": MODELS / "landmarks.onnx", "eyes": MODELS / "eyes.onnx"}
ORDER = {"face": "ibug68", "eyes": "eye6"}   # eye6: 300-W points 36-41 (a right eye arrives mirrored)
VERSION = __version__   # a shipped model carries the version of the package it ships in
TOLERANCE = 1e-4  # max |ONNX - PyTorch| on points (crop-normalised) and confidence


def confidence_meaning(task: str, config: dict, dataset: dict | None = None) -> str:
    """What the exported confidence output says (facemocap.server.landmarks.CONFIDENCE_MEANINGS): for the
    eye task, trained with ``eye_open`` whether the eye is open; on a set whose hidden eyes are negatives
    (render_dataset --hidden-eyes negative) whether an eye is in view; else nothing."""
    if task == "face":
        return "face"
    seen = (dataset or {}).get("hidden_eyes") == "negative"
    if seen and config.get("eye_open", 0.0):
        raise ValueError("an eye stage's confidence says one thing: eye_open training on a set with hidden-eye negatives")
    return "eye_open" if config.get("eye_open", 0.0) else "eye_seen" if seen else "none"


def load_checkpoint(path: Path) -> tuple[LandmarkNet, dict]:
    state = torch.load(path, map_location="cpu", weights_only=False)
    return net_from_state(state).eval(), state


def agreement(net: LandmarkNet, onnx_path: Path, images: np.ndarray) -> float:
    """Largest difference between onnxruntime and PyTorch outputs on the same inputs."""
    x = ((images.astype(np.float32) / 255.0 - MEAN) / STD)[:, None]
    with torch.no_grad():
        pts, conf = Exported(net).eval()(torch.from_numpy(x))
    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    o_pts, o_conf = sess.run(["landmarks", "confidence"], {"image": x})
    return float(max(np.abs(o_pts - pts.numpy()).max(), np.abs(o_conf - conf.numpy()).max()))


def export(ckpt: Path, out: Path | None = None, check_images: np.ndarray | None = None) -> dict:
    net, state = load_checkpoint(ckpt)
    task = state.get("task", "face")
    out = DEFAULT_OUT[task] if out is None else out
    size = int(state["input_size"])
    out.parent.mkdir(parents=True, exist_ok=True)
    dummy = torch.zeros(1, 1, size, size)
    torch.onnx.export(Exported(net).eval(), (dummy,), str(out), input_names=["image"],
                      output_names=["landmarks", "confidence"], opset_version=17, dynamo=False,
                      dynamic_axes={"image": {0: "N"}, "landmarks": {0: "N"}, "confidence": {0: "N"}})

    shards = [Path(p) for p in state["shards"] if Path(p).exists()]
    digest = manifest_digest(shards) if len(shards) == len(state["shards"]) else "shards missing at export"
    ds = state["dataset"]
    metrics = state.get("metrics") or {}
    train_count = int(state["train_samples"])
    recipe = (f"sha256:{digest}; {len(state['shards'])} shards of rendered faces (facemocap.synth "
              f"{ds.get('renderer', '?')}, seed {ds.get('seed')}), tools/render_dataset.py + tools/train_landmarks.py")
    meta = {
        "facemocap.input_size": str(size),
        "facemocap.channels": "gray",
        "facemocap.mean": str(MEAN),
        "facemocap.std": str(STD),
        "facemocap.crop_scale": str(state["crop_scale"]),
        "facemocap.landmark_order": ORDER[task],
        "facemocap.confidence": confidence_meaning(task, state["config"], state.get("dataset")),
        "facemocap.version": VERSION,
        "facemocap.training_data": recipe,
    }
    model = onnx.load(str(out))
    del model.metadata_props[:]
    for k, v in meta.items():
        model.metadata_props.add(key=k, value=v)
    model.doc_string = (f"facemocap {'68-point landmark' if task == 'face' else 'eye (6-point)'} regressor, "
                        "trained only on rendered faces")
    onnx.checker.check_model(model)
    onnx.save(model, str(out))

    if check_images is None:
        check_images = np.random.default_rng(0).integers(0, 256, (8, size, size), dtype=np.uint8)
    diff = agreement(net, out, check_images)
    if diff > TOLERANCE:
        raise SystemExit(f"ONNX and PyTorch disagree by {diff:.2e} (> {TOLERANCE:.0e}); not shipping {out}")

    card = {"version": VERSION, "task": task, "input_size": size, "channels": "gray", "crop_scale": state["crop_scale"],
            "params": sum(p.numel() for p in net.parameters()), "bytes": out.stat().st_size,
            "training": {"steps": state["step"], "minutes": round(state["elapsed"] / 60, 1),
                         "samples_seen": state["seen"], "train_samples": train_count,
                         "epochs": round(state["seen"] / max(train_count, 1), 2),
                         "config": state["config"]},
            "validation_synthetic": metrics, "training_data": recipe, "onnx_vs_torch_max_abs": diff}
    out.with_suffix(".json").write_text(json.dumps(card, indent=1) + "\n")
    return card


def ship(candidate: Path, out: Path | None = None) -> Path:
    """Copy an exported candidate (``candidates/``) into the package, stamped with the package's version: the one
    metadata value that changes (a candidate carries the version it was exported under); weights, graph and every
    other value are the file that was measured. Its json card goes beside it with the version changed too.
    Checkpoints stay out of git, so a candidate kept for later is often only its .onnx."""
    model = onnx.load(str(candidate))
    meta = {p.key: p.value for p in model.metadata_props}
    task = "eyes" if meta.get("facemocap.landmark_order") == ORDER["eyes"] else "face"
    out = out or DEFAULT_OUT[task]
    for p in model.metadata_props:
        if p.key == "facemocap.version":
            p.value = VERSION
    onnx.checker.check_model(model)
    onnx.save(model, str(out))
    card_path = candidate.with_suffix(".json")
    if card_path.exists():
        card = json.loads(card_path.read_text())
        card.update(version=VERSION, shipped_from=candidate.name)
        out.with_suffix(".json").write_text(json.dumps(card, indent=1) + "\n")
    return out


# Convolutions of a LandmarkNet without extra blocks: stem and 8 separable blocks (2 each), then the head's:
# fc, the squeeze; local, the lateral, the fuse block (2) and the output (the one without a BatchNorm).
BASE_CONVS = {"fc": 18, "local": 21}


def net_from_onnx(path: Path, calibration: torch.Tensor) -> LandmarkNet:
    """The inverse of ``export``: a trainable LandmarkNet that computes what a shipped model does.

    Checkpoints stay out of git, so the shipped ONNX is the one copy of the weights a later session
    has. Export folds each BatchNorm into the convolution before it (conv weight and a bias); here
    each convolution gets the folded weight back and each BatchNorm is set, from its input on the
    ``calibration`` batch (N, 1, S, S; training crops), to normalise and then undo that exactly and
    add the folded bias. Training from there moves on from the shipped function, batch statistics
    included, instead of from an arbitrary re-parametrisation of it.
    """
    model = onnx.load(str(path))
    weights = {t.name: onnx.numpy_helper.to_array(t) for t in model.graph.initializer}
    for node in model.graph.node:        # the exporter shares equal tensors through Identity nodes
        if node.op_type == "Identity" and node.input[0] in weights:
            weights[node.output[0]] = weights[node.input[0]]
    meta = {p.key: p.value for p in model.metadata_props}
    convs = [n for n in model.graph.node if n.op_type == "Conv"]
    head = "fc" if "net.points.weight" in weights else "local"
    # (the local head does not use the mean shape, so the exporter drops it from the graph)
    n_points = weights["net.mean_shape"].size // 2 if head == "fc" else weights["net.local.out.weight"].shape[0] // 3
    first = weights[convs[0].input[1]].shape[0]
    extra, rest = divmod(len(convs) - BASE_CONVS[head], 4)      # a Residual block has 2 convs, at 2 places
    if rest or extra < 0:
        raise ValueError(f"{path}: {len(convs)} convolutions is not a LandmarkNet")
    net = LandmarkNet(int(meta["facemocap.input_size"]), first / 16, n_points=n_points, extra=extra, head=head)
    bn_after = {m: b for m, b in zip(net.modules(), list(net.modules())[1:])
                if isinstance(m, torch.nn.Conv2d) and isinstance(b, torch.nn.BatchNorm2d)}
    order = []                                                 # the convolutions in the order they run
    hooks = [conv.register_forward_hook(lambda m, *_: order.append(m)) for conv in bn_after]
    with torch.no_grad():
        net.eval()(torch.zeros(1, 1, net.input_size, net.input_size))
    for h in hooks:
        h.remove()
    pairs = [(conv, bn_after[conv]) for conv in order]
    state = net.state_dict()
    unfolded = {"fc": ("net.mean_shape", "net.points.weight", "net.points.bias"),
                "local": ("net.local.out.weight", "net.local.out.bias")}
    for name in (*unfolded[head], "net.conf.0.weight", "net.conf.0.bias", "net.conf.2.weight", "net.conf.2.bias"):
        state[name[len("net."):]] = torch.from_numpy(weights[name].copy())
    net.load_state_dict(state)

    def calibrate(bn, inputs):     # runs as the calibration batch reaches this BatchNorm
        z = inputs[0]
        mean, var = z.mean((0, 2, 3)), z.var((0, 2, 3), unbiased=False)
        bn.running_mean.copy_(mean)
        bn.running_var.copy_(var)
        bn.weight.data.copy_(torch.sqrt(var + bn.eps))
        bn.bias.data.copy_(mean + bn.folded_bias)

    if calibration.shape[-1] != net.input_size:    # (crops for a net of another input size: session 40)
        calibration = torch.nn.functional.interpolate(calibration, size=(net.input_size,) * 2, mode="area")
    hooks = []
    with torch.no_grad():
        for (conv, bn), node in zip(pairs, convs):
            conv.weight.copy_(torch.from_numpy(weights[node.input[1]].copy()))
            bn.folded_bias = torch.from_numpy(weights[node.input[2]].copy())
            hooks.append(bn.register_forward_pre_hook(calibrate))
        net.eval()(calibration)
    for h, (_, bn) in zip(hooks, pairs):
        h.remove()
        del bn.folded_bias
    return net


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", type=Path, nargs="?")
    ap.add_argument("--out", type=Path, help="default: facemocap/models/landmarks.onnx (eyes: eyes.onnx)")
    ap.add_argument("--ship", type=Path, metavar="ONNX", help="package this exported candidate instead (ship())")
    args = ap.parse_args(argv)
    if (args.checkpoint is None) == (args.ship is None):
        ap.error("give a checkpoint to export, or --ship ONNX")
    if args.ship:
        print(f"wrote {ship(args.ship, args.out)} (version {VERSION})", file=sys.stderr)
        return 0
    card = export(args.checkpoint, args.out)
    print(json.dumps({k: card[k] for k in ("params", "bytes", "onnx_vs_torch_max_abs")}), file=sys.stderr)
    print(f"wrote {args.out or DEFAULT_OUT[card['task']]}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
