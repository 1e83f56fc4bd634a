"""tools/average_checkpoints.py: the mean of fine-tunes' weights as one checkpoint."""

import pytest

torch = pytest.importorskip("torch", reason="training needs the train extra (pip install -e '.[train]')")

from facemocap.tools.average_checkpoints import average, main  # noqa: E402


def state(w: float, shards: list[str], task: str = "eyes", width: float = 1.0) -> dict:
    return {"task": task, "input_size": 32, "crop_scale": 2.0, "config": {"width": width}, "step": 7,
            "model": {"conv.weight": torch.full((2, 3), w), "bn.num_batches_tracked": torch.tensor(int(w * 10))},
            "optimizer": {"state": {}}, "metrics": {"val_nme": 0.1}, "shards": shards}


def test_the_mean_of_the_float_tensors_and_the_last_checkpoint_for_the_rest():
    out = average([state(1.0, ["a", "b"]), state(2.0, ["b", "c"]), state(6.0, ["c"])])
    assert torch.equal(out["model"]["conv.weight"], torch.full((2, 3), 3.0))
    assert int(out["model"]["bn.num_batches_tracked"]) == 60           # an integer tensor is not averaged
    assert out["shards"] == ["a", "b", "c"] and out["step"] == 7
    assert out["optimizer"] is None and out["metrics"] == {}          # neither describes the mean


def test_only_one_network_can_be_averaged(tmp_path, capsys):
    with pytest.raises(ValueError, match="two checkpoints"):
        average([state(1.0, [])])
    with pytest.raises(ValueError, match="task"):
        average([state(1.0, [], task="face"), state(1.0, [])])
    with pytest.raises(ValueError, match="width"):
        average([state(1.0, [], width=0.5), state(1.0, [])])
    other = state(1.0, [])
    other["model"]["conv.weight"] = torch.zeros(3, 3)
    with pytest.raises(ValueError, match="different networks"):
        average([other, state(1.0, [])])
    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    torch.save(state(1.0, []), a)
    assert main([str(a), str(b), "--out", str(tmp_path / "c.pt")]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    torch.save(state(3.0, []), b)
    assert main([str(a), str(b), "--out", str(tmp_path / "c.pt")]) == 0
    c = torch.load(tmp_path / "c.pt", weights_only=False)
    assert torch.equal(c["model"]["conv.weight"], torch.full((2, 3), 2.0)) and c["averaged_from"] == [str(a), str(b)]


def onnx_model(w: float, digest: str = "sha256:aa; 2 shards", order: str = "ibug68", shape=(2, 3)):
    """A one-node exported-model stand-in: y = x + W, with an integer initializer beside it and the runtime's metadata."""
    import numpy as np
    import onnx
    from onnx import TensorProto, helper, numpy_helper
    nodes = [helper.make_node("Add", ["x", "W"], ["y"])]
    inits = [numpy_helper.from_array(np.full(shape, w, np.float32), "W"),
             numpy_helper.from_array(np.array([int(w)], np.int64), "steps")]
    graph = helper.make_graph(nodes, "g", [helper.make_tensor_value_info("x", TensorProto.FLOAT, shape)],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, shape)], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    for k, v in {"facemocap.input_size": "80", "facemocap.landmark_order": order, "facemocap.version": "0.1.0",
                 "facemocap.training_data": digest}.items():
        model.metadata_props.add(key=k, value=v)
    return model


def test_exported_models_average_their_float_weights_and_name_both_digests(tmp_path, capsys):
    import numpy as np
    import onnx
    from onnx import numpy_helper
    from facemocap.tools.average_checkpoints import average_models
    out = average_models([onnx_model(1.0, "sha256:aa; 80 shards"), onnx_model(4.0, "sha256:bb; 80 shards")])
    weights = {i.name: numpy_helper.to_array(i) for i in out.graph.initializer}
    assert np.array_equal(weights["W"], np.full((2, 3), 2.5, np.float32))
    assert weights["steps"].tolist() == [4]                           # an integer is the last model's, not a mean
    meta = {p.key: p.value for p in out.metadata_props}
    assert meta["facemocap.training_data"] == "mean of sha256:aa + sha256:bb (average_checkpoints)"
    assert meta["facemocap.version"] == "0.1.0"
    with pytest.raises(ValueError, match="two models"):
        average_models([onnx_model(1.0)])
    with pytest.raises(ValueError, match="landmark_order"):
        average_models([onnx_model(1.0, order="eye6"), onnx_model(1.0)])
    with pytest.raises(ValueError, match="different networks"):
        average_models([onnx_model(1.0, shape=(3, 3)), onnx_model(1.0)])
    a, b, ckpt = tmp_path / "a.onnx", tmp_path / "b.onnx", tmp_path / "c.pt"
    onnx.save(onnx_model(1.0), str(a))
    onnx.save(onnx_model(3.0), str(b))
    torch.save(state(1.0, []), ckpt)
    assert main([str(a), str(ckpt), "--out", str(tmp_path / "m.onnx")]) == 2     # not one kind of input
    assert main([str(a), str(b), "--out", str(tmp_path / "m.pt")]) == 2           # an .onnx mean is an .onnx
    assert "average only with each other" in capsys.readouterr().err
    assert main([str(a), str(b), "--out", str(tmp_path / "m.onnx")]) == 0
    m = onnx.load(str(tmp_path / "m.onnx"))
    assert np.array_equal(numpy_helper.to_array(m.graph.initializer[0]), np.full((2, 3), 2.0, np.float32))
    card = __import__("json").loads((tmp_path / "m.json").read_text())
    assert card["averaged_from"] == [str(a), str(b)] and len(card["averaged_sha256"]) == 2
