"""Export a training checkpoint to the shipped ONNX model, with the runtime's metadata.

Writes the model (input ``image`` (N, 1, S, S); outputs ``landmarks`` (N, 68, 2) crop-normalised and
``confidence`` (N, 1) in 0..1), puts everything the runtime needs in ``metadata_props``
(docs/architecture.md), checks that onnxruntime and PyTorch agree, and writes a small json card
beside the model.

    python -m facemocap.tools.export_onnx runs/lm-v1/ckpt.pt [--out facemocap/models/landmarks.onnx]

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
import onnxruntime as ort
import torch

from facemocap.tools.render_dataset import manifest_digest
from facemocap.tools.train_landmarks import MEAN, STD, TASKS, Exported, LandmarkNet

MODELS = Path(__file__).resolve().parents[1] / "facemocap" / "models"
DEFAULT_OUT = {"face": MODELS / "landmarks.onnx", "eyes": MODELS / "eyes.onnx"}
ORDER = {"face": "ibug68", "eyes": "eye6"}   # eye6: 300-W points 36-41 (a right eye arrives mirrored)
VERSION = "0.5.0"
TOLERANCE = 1e-4  # max |ONNX - PyTorch| on points (crop-normalised) and confidence


def load_checkpoint(path: Path) -> tuple[LandmarkNet, dict]:
    state = torch.load(path, map_location="cpu", weights_only=False)
    n_points = TASKS[state.get("task", "face")]["n_points"]
    net = LandmarkNet(state["input_size"], state["config"]["width"], n_points=n_points)
    net.load_state_dict(state["model"])
    return net.eval(), state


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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--out", type=Path, help="default: facemocap/models/landmarks.onnx (eyes: eyes.onnx)")
    args = ap.parse_args(argv)
    card = export(args.checkpoint, args.out)
    print(json.dumps({k: card[k] for k in ("params", "bytes", "onnx_vs_torch_max_abs")}), file=sys.stderr)
    print(f"wrote {args.out or DEFAULT_OUT[card['task']]}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
