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
