"""A PLACEHOLDER landmark model: the ONNX contract with no learning in it.

It answers a fixed mean face for every crop and a confidence that only reflects how bright the crop
is, and says so in its metadata (``facemocap.placeholder=true``). It exists so tests can exercise the
runtime (metadata, crops, tracking, degraded mode) without the trained model; nothing may treat its
points as accurate.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def mean_face_crop() -> np.ndarray:
    """A schematic frontal 68-point face in crop-normalised coordinates (0..1), the tight box of
    its points 1/1.5 of the crop (crop_scale 1.5)."""
    p = np.zeros((68, 2))
    t = np.linspace(-1.2, 1.2, 17)
    p[0:17] = np.c_[75 * np.sin(t), 110 * np.cos(t) - 40]
    p[17:22] = np.c_[np.linspace(-65, -15, 5), np.full(5, -36.0)]
    p[22:27] = np.c_[np.linspace(15, 65, 5), np.full(5, -36.0)]
    p[27:31] = np.c_[np.zeros(4), np.linspace(-5, 35, 4)]
    p[31:36] = np.c_[np.linspace(-15, 15, 5), [42, 44, 45, 44, 42]]
    for start, cx in ((36, -35), (42, 35)):
        p[start:start + 6] = np.c_[cx + np.array([-15, -5, 5, 15, 5, -5]), [0, -6, -6, 0, 6, 6]]
    p[48], p[54] = [-25, 70], [25, 70]
    p[49:54] = np.c_[np.linspace(-16, 16, 5), [66, 64, 63, 64, 66]]
    p[55:60] = np.c_[np.linspace(16, -16, 5), [76, 79, 80, 79, 76]]
    p[60], p[64] = [-21, 70], [21, 70]
    p[61:64] = np.c_[np.linspace(-10, 10, 3), np.full(3, 70.0)]
    p[65:68] = np.c_[np.linspace(10, -10, 3), np.full(3, 70.0)]
    x0, y0 = p.min(axis=0)
    x1, y1 = p.max(axis=0)
    side = 1.5 * max(x1 - x0, y1 - y0)
    return ((p - [(x0 + x1) / 2, (y0 + y1) / 2]) / side + 0.5).astype(np.float32)


def write_placeholder_model(path: str | Path, input_size: int = 64, channels: str = "gray",
                            mean: float = 0.5, std: float = 0.25, crop_scale: float = 1.5) -> Path:
    """Write the placeholder ONNX (needs the ``onnx`` package, a training/test dependency)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    c = 1 if channels == "gray" else 3
    shape = numpy_helper.from_array(mean_face_crop()[None], "mean_face")
    zero = numpy_helper.from_array(np.zeros((1, 1, 1), np.float32), "zero")
    gain = numpy_helper.from_array(np.array([[4.0]], np.float32), "gain")
    nodes = [
        helper.make_node("ReduceMean", ["image"], ["brightness"], axes=[1, 2, 3], keepdims=0),
        helper.make_node("Unsqueeze", ["brightness", "axes1"], ["b1"]),                  # (N, 1)
        helper.make_node("Mul", ["b1", "gain"], ["logit"]),
        helper.make_node("Sigmoid", ["logit"], ["confidence"]),
        helper.make_node("Unsqueeze", ["b1", "axes2"], ["b2"]),                          # (N, 1, 1)
        helper.make_node("Mul", ["b2", "zero"], ["zeros"]),
        helper.make_node("Add", ["zeros", "mean_face"], ["landmarks"]),                  # (N, 68, 2)
    ]
    axes1 = numpy_helper.from_array(np.array([1], np.int64), "axes1")
    axes2 = numpy_helper.from_array(np.array([2], np.int64), "axes2")
    graph = helper.make_graph(
        nodes, "placeholder_landmarks",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, ["N", c, input_size, input_size])],
        [helper.make_tensor_value_info("landmarks", TensorProto.FLOAT, ["N", 68, 2]),
         helper.make_tensor_value_info("confidence", TensorProto.FLOAT, ["N", 1])],
        initializer=[shape, zero, gain, axes1, axes2])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    meta = {"input_size": str(input_size), "channels": channels, "mean": str(mean), "std": str(std),
            "crop_scale": str(crop_scale), "landmark_order": "ibug68", "version": "0.0.0-placeholder",
            "training_data": "none: a fixed mean face, not trained", "placeholder": "true"}
    for k, v in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = f"facemocap.{k}", v
    onnx.checker.check_model(model)
    path = Path(path)
    path.write_bytes(model.SerializeToString())
    return path
