"""The model pipeline end to end in seconds: render -> train a few steps -> resume -> export -> load.

Small on purpose (a few dozen renders, a few steps): it proves the pieces fit together and keep
fitting, not that the model is good (docs/model.md has those numbers).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest

torch = pytest.importorskip("torch", reason="training needs the train extra (pip install -e '.[train]')")

from facemocap.server.landmarks import LandmarkModel  # noqa: E402
from facemocap.tools import export_onnx, render_dataset, train_landmarks  # noqa: E402
from facemocap.tools.train_landmarks import (FLIP_68, augment, hflip, learning_rate, local_head_loss,  # noqa: E402
                                             wing_loss)


def test_flip_table_mirrors_left_and_right():
    assert FLIP_68[36] == 45 and FLIP_68[48] == 54 and FLIP_68[0] == 16 and FLIP_68[30] == 30
    assert FLIP_68[60] == 64 and FLIP_68[66] == 66 and FLIP_68[17] == 26


def test_hflip_moves_points_with_the_pixels():
    s = 80
    image = np.zeros((s, s), np.uint8)
    image[30, 10] = 255                       # the pixel under point 36 (left eye outer corner)
    points = np.zeros((68, 2), np.float32)
    points[36] = (10 / s, 30 / s)
    flipped, fp = hflip(image, points)
    y, x = np.unravel_index(np.argmax(flipped), flipped.shape)
    assert (x, y) == (s - 1 - 10, 30)
    assert np.allclose(fp[45] * s, (x, y))    # it is now the right eye's outer corner


def test_augment_keeps_labels_on_the_image():
    """A bright dot drawn at the landmarks must stay under the augmented landmarks (flip, warp)."""
    rng = np.random.default_rng(0)
    n, s = 32, 80
    where = rng.uniform(0.25, 0.75, (n, 1, 2)).astype(np.float32)
    points = np.repeat(where, 68, axis=1)     # all 68 at the dot, so the flip's reordering is moot
    images = np.full((n, s, s), 60, np.uint8)
    for i in range(n):
        x, y = (where[i, 0] * s).astype(int)
        images[i, y - 1:y + 2, x - 1:x + 2] = 255
    out, out_pts = augment(images, points, np.ones(n, np.float32), rng)
    assert out.shape == images.shape and out.dtype == np.uint8
    moved = np.abs(out_pts[:, 0] - where[:, 0]).max(axis=1) > 0.02
    assert moved.any()                        # flips and warps happened
    hits = 0
    for i in range(n):
        y0, x0 = np.unravel_index(np.argmax(out[i]), out[i].shape)
        hits += bool(np.abs(np.array([x0, y0]) - out_pts[i, 0] * s).max() < 3.0)
    assert hits >= n - 4                      # an occluding patch may hide the odd dot


def test_noise_negatives_replace_only_negative_crops(monkeypatch):
    from facemocap.tools import train_landmarks
    made = []
    real = train_landmarks.noise_image
    monkeypatch.setattr(train_landmarks, "noise_image", lambda s, rng: made.append(s) or real(s, rng))
    rng = np.random.default_rng(0)
    images = np.full((8, 80, 80), 128, np.uint8)
    points = np.full((8, 68, 2), 0.5, np.float32)
    conf = np.array([1, 0] * 4, np.float32)
    train_landmarks.augment(images, points, conf, rng, noise_negatives=1.0)
    assert made == [80] * 4                                   # one noise image per negative, none for a face
    train_landmarks.augment(images, points, conf, rng)        # off by default (earlier recipes unchanged)
    assert made == [80] * 4
    # the noise is not a flat image and not a face-sized blob of one value
    assert np.mean([real(80, np.random.default_rng(k)).std() for k in range(20)]) > 20


def _edge() -> np.ndarray:
    edge = np.full((80, 80), 60, np.float32)
    edge[:, 40:] = 190                                   # a silhouette: one hard edge
    return edge


def _calls_in_augment(monkeypatch, name: str, **share) -> tuple[int, int]:
    """How often ``augment`` calls train_landmarks.<name> on four crops: by default, then with ``share``."""
    from facemocap.tools import train_landmarks
    images = np.repeat(_edge().astype(np.uint8)[None], 4, axis=0)
    points, conf = np.full((4, 68, 2), 0.5, np.float32), np.ones(4, np.float32)
    calls, real = [], getattr(train_landmarks, name)
    monkeypatch.setattr(train_landmarks, name, lambda x, rng: calls.append(1) or real(x, rng))
    train_landmarks.augment(images, points, conf, np.random.default_rng(0))
    off = len(calls)
    train_landmarks.augment(images, points, conf, np.random.default_rng(0), **share)
    return off, len(calls) - off


def test_local_contrast_fades_and_sharpens_edges_and_is_off_by_default(monkeypatch):
    from facemocap.tools import train_landmarks
    edge = _edge()
    step = lambda x: float(np.abs(np.diff(x[40, 30:50])).max())
    gains = []
    for k in range(40):
        out = train_landmarks.local_contrast(edge, np.random.default_rng(k))
        assert abs(out[:, :30].mean() - 60) < 3 and abs(out[:, 52:].mean() - 190) < 3   # levels away from it kept
        gains.append(step(out) / step(edge))
    assert min(gains) < 0.6 and max(gains) > 1.0           # some edges fade, some sharpen (halos)
    assert _calls_in_augment(monkeypatch, "local_contrast", detail=1.0) == (0, 4)   # off by default: earlier recipes draw the same


def test_another_look_changes_the_look_but_not_where_the_edges_are_and_is_off_by_default(monkeypatch):
    from facemocap.tools import train_landmarks
    edge = _edge()
    looks, kept = [], 0
    for k in range(40):
        out = train_landmarks.another_look(edge, np.random.default_rng(k))
        assert out.shape == edge.shape and out.min() >= 0
        looks.append((out[:, :30].mean(), out[:, 52:].mean()))
        kept += int(np.argmax(np.abs(np.diff(out[40]))) == 39)       # the edge is still the row's strongest step
    assert kept >= 36                                                 # a rising curve keeps it (the light field is smooth)
    dark, bright = np.array(looks).T
    assert dark.std() > 10 and bright.std() > 10 and (bright > dark).all()   # other tones, the same order
    assert _calls_in_augment(monkeypatch, "another_look", restyle=1.0) == (0, 4)


def test_the_schedule_spans_max_steps_when_set_and_the_time_budget_otherwise():
    cfg = {"lr": 1e-3, "min_lr_frac": 0.02, "warmup_steps": 100, "budget_minutes": 20.0, "max_steps": 0}
    assert learning_rate(cfg, 9, 0.0) == pytest.approx(1e-4)                 # warming up
    assert learning_rate(cfg, 5000, 600.0) == pytest.approx(0.51e-3)         # half the budget: half way down
    assert learning_rate(cfg, 5000, 1200.0) == pytest.approx(0.02e-3)        # the budget spent
    steps = {**cfg, "max_steps": 10000}                                       # the clock no longer matters
    assert learning_rate(steps, 5000, 1.0) == learning_rate(steps, 5000, 1e6) == pytest.approx(0.51e-3)
    assert learning_rate(steps, 10000, 1.0) == pytest.approx(0.02e-3)


def test_wing_loss_is_zero_at_the_target_and_grows():
    t = torch.zeros(1, 68, 2)
    assert wing_loss(t, t, 10, 2).item() == 0
    small, large = (wing_loss(t + d, t, 10, 2).item() for d in (0.5, 20.0))
    assert 0 < small < large


def test_the_local_head_loss_is_zero_at_the_truth_and_grows_away_from_it():
    centres = train_landmarks.LocalHead(8, 16, 10, 2).centres          # (100, 2), cell centres in 0..1
    target = torch.tensor([[[0.33, 0.61], [1.08, -0.05]]])            # the second point outside the crop
    d2 = ((centres[None, None] - target[:, :, None]) * 10).pow(2).sum(-1)
    best_logits = -d2 / (2 * 0.75 ** 2)                                # the Gaussian the scores are taught
    exact = target[:, :, None].expand(1, 2, 100, 2)
    weights = torch.ones(2)
    loss = lambda logits, est: local_head_loss(logits, est, target, centres, 80, 10.0, 2.0, weights).item()
    assert loss(best_logits, exact) == pytest.approx(0.0, abs=1e-5)
    assert loss(torch.zeros_like(best_logits), exact) > 0.5           # scores spread over every cell
    off = loss(best_logits, exact + 1 / 80)                            # every estimate a pixel off
    assert 0 < off < loss(best_logits, exact + 5 / 80)
    far = torch.tensor([[[4.0, -3.0]]])          # a negative crop's points, far outside: finite (was 0/0 once)
    assert np.isfinite(local_head_loss(torch.zeros(1, 1, 100), far[:, :, None].expand(1, 1, 100, 2), far, centres,
                                       80, 10.0, 2.0, torch.ones(1)).item())


def test_a_local_head_fine_tuned_from_the_shipped_model_exports_and_converts_back(tmp_path):
    """--head=local: the shipped model's features and confidence under the local head, trained a few
    steps, exported (the decoding inside the graph, so the runtime is unchanged), read back for a
    later fine-tune, and run by the product."""
    from facemocap.server.landmarks import default_model_path
    import onnxruntime as ort
    data, run = tmp_path / "data", tmp_path / "run"
    render_dataset.main(["--out", str(data), "--count", "4", "--val-count", "2", "--workers", "1"])
    train_landmarks.main([f"--data={data}", f"--out={run}", f"--init={default_model_path()}", "--head=local",
                          "--batch_size=8", "--eval_every_s=1e9", "--max_steps=3"])
    state = torch.load(run / "ckpt.pt", weights_only=False)
    assert state["config"]["head"] == "local" and any(k.startswith("local.") for k in state["model"])
    assert not any(k.startswith("points.") for k in state["model"])
    card = export_onnx.export(run / "ckpt.pt", run / "lm.onnx")
    assert card["onnx_vs_torch_max_abs"] < export_onnx.TOLERANCE and card["params"] < 429_577
    rng = np.random.default_rng(3)
    back = export_onnx.net_from_onnx(run / "lm.onnx", torch.from_numpy(rng.normal(0, 1, (16, 1, 80, 80)).astype(np.float32)))
    x = rng.normal(0, 1, (4, 1, 80, 80)).astype(np.float32)
    want_pts, want_conf = ort.InferenceSession(str(run / "lm.onnx")).run(None, {"image": x})
    with torch.no_grad():
        pts, conf = train_landmarks.Exported(back.eval())(torch.from_numpy(x))
    assert back.head == "local" and back.extra == 2
    assert np.abs(pts.numpy() - want_pts).max() < 1e-4 and np.abs(conf.numpy() - want_conf).max() < 1e-4
    result = LandmarkModel.load(run / "lm.onnx").predict(
        np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8), (80, 60), 90.0, 0.0)
    assert result.points.shape == (68, 2) and np.isfinite(result.points).all()


def test_render_train_resume_export_load(tmp_path):
    data, run = tmp_path / "data", tmp_path / "run"
    cli = ["--out", str(data), "--count", "6", "--val-count", "4", "--workers", "1"]
    render_dataset.main(cli)
    n = 6 * render_dataset.CROPS_PER_RENDER
    with np.load(data / "train" / "shard_00000.npz") as z:
        assert z["images"].shape == (n, 80, 80) and z["points"].shape == (n, 68, 2)
        assert set(np.unique(z["conf"])) <= {0.0, 1.0}
        first = z["images"].copy()
    # deterministic per index: a re-render of the same shard is identical
    (data / "train" / "shard_00000.npz").unlink()
    render_dataset.main(cli)
    with np.load(data / "train" / "shard_00000.npz") as z:
        assert np.array_equal(z["images"], first)

    args = [f"--data={data}", f"--out={run}", "--batch_size=8", "--log_every=1", "--eval_every_s=1e9"]
    train_landmarks.main(args + ["--max_steps=2"])
    train_landmarks.main(args + ["--max_steps=4"])         # resumes from the checkpoint
    state = torch.load(run / "ckpt.pt", weights_only=False)
    assert state["step"] == 4 and state["seen"] == 32 and state["train_samples"] == n

    card = export_onnx.export(run / "ckpt.pt", run / "lm.onnx")
    assert card["onnx_vs_torch_max_abs"] < export_onnx.TOLERANCE
    meta = {p.key: p.value for p in onnx.load(str(run / "lm.onnx")).metadata_props}
    assert meta["facemocap.input_size"] == "80" and meta["facemocap.channels"] == "gray"
    assert meta["facemocap.training_data"].startswith("sha256:")
    assert json.loads((run / "lm.json").read_text())["training"]["steps"] == 4

    # a later session fine-tunes from the shipped model alone (checkpoints stay out of git)
    train_landmarks.main([f"--data={data}", f"--out={tmp_path / 'again'}", f"--init={run / 'lm.onnx'}",
                          "--batch_size=8", "--eval_every_s=1e9", "--max_steps=1"])
    assert torch.load(tmp_path / "again" / "ckpt.pt", weights_only=False)["step"] == 1

    model = LandmarkModel.load(run / "lm.onnx")             # the runtime reads our metadata
    image = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    result = model.predict(image, (80, 60), 90.0, 0.0)
    assert result.points.shape == (68, 2) and np.isfinite(result.points).all()
    assert 0.0 <= result.face_confidence <= 1.0


def test_a_larger_input_renders_larger_faces_and_fine_tunes_from_the_shipped_model(tmp_path):
    """Session 40's resolution test: 112 px renders (the canvas and faces scaled, the crops still ~1:1), a net
    resized from the shipped 80 px model that reads them far better than the mean shape does, and its control
    at 80 px trained on the same crops shrunk; both export with their own input size."""
    from facemocap.server.landmarks import default_model_path
    from facemocap.tools.train_landmarks import LandmarkNet, nme, to_tensor
    small = render_dataset.make_samples(3, "train", 1, size=80)
    large = render_dataset.make_samples(3, "train", 1, size=112)
    assert small[0][0].shape == (80, 80) and large[0][0].shape == (112, 112)
    # the same face and crop placements: the labels agree in crop-normalised units
    assert np.abs(small[0][1] - large[0][1]).max() < 1e-4
    assert render_dataset.zoomed(render_dataset.FACE_PX, 112) == (56, 87)

    data = tmp_path / "data"
    render_dataset.main(["--out", str(data), "--count", "4", "--val-count", "24", "--workers", "1", "--size", "112"])
    meta = json.loads((data / "dataset.json").read_text())
    assert meta["input_size"] == 112 and meta["canvas"] == 179 and meta["face_px"] == [56, 87]
    with np.load(data / "val" / "shard_00000.npz") as z:
        pos = z["conf"] > 0.5
        images, points = z["images"][pos], z["points"][pos]
    shipped = export_onnx.net_from_onnx(default_model_path(), to_tensor(images))
    resized = shipped.resized(112).eval()
    assert resized.input_size == 112 and resized.points.in_features == 48 * 7 * 7
    with torch.no_grad():
        read = resized(to_tensor(images))[0].numpy()
    mean_shape = np.broadcast_to(resized.mean_shape.numpy().reshape(68, 2), points.shape)
    assert nme(read, points).mean() < 0.7 * nme(mean_shape, points).mean()
    with pytest.raises(ValueError):
        LandmarkNet(80, head="local").resized(112)

    common = [f"--data={data}", f"--init={default_model_path()}", "--batch_size=8", "--eval_every_s=1e9",
              "--max_steps=1", "--wing_px=80"]
    for size in (112, 80):
        run = tmp_path / f"run{size}"
        train_landmarks.main(common + [f"--out={run}", f"--input_size={size}"])
        card = export_onnx.export(run / "ckpt.pt", run / "lm.onnx")
        assert card["onnx_vs_torch_max_abs"] < export_onnx.TOLERANCE
        model = LandmarkModel.load(run / "lm.onnx")
        assert model.info.input_size == size
        result = model.predict(np.full((160, 160, 3), 128, np.uint8), (80, 80), 100.0)
        assert result.points.shape == (68, 2) and np.isfinite(result.points).all()
    with pytest.raises(SystemExit):
        train_landmarks.main(common + [f"--out={tmp_path / 'no'}", "--input_size=128"])


def test_eye_renders_can_range_from_one_to_one_to_a_webcams_shrink():
    """``--eye-face-px 60 300`` (EK): faces from 60 px (the eye ~10 px wide, cut about 1:1 into the 32 px crop) to 300 px
    (the eye ~50 px, shrunk 3x like the real clips' 36-58 px eyes), log-uniform, on a canvas that keeps the eyes inside."""
    rng = np.random.default_rng(0)
    sizes = np.array([render_dataset.eye_render_size(rng, (60, 300)) for _ in range(4000)])
    face, canvas = sizes[:, 0], sizes[:, 1]
    assert face.min() >= 60 and face.max() <= 300 and face.min() < 63 and face.max() > 285
    assert np.median(face) == pytest.approx(np.sqrt(60 * 300), rel=0.05)      # log-uniform: as many shrunk as not
    assert (canvas >= 1.75 * face).all()


def test_an_eye_set_keeps_its_face_sizes_on_resume(tmp_path):
    args = ["--task", "eyes", "--out", str(tmp_path), "--count", "1", "--val-count", "1", "--workers", "1"]
    render_dataset.main(args + ["--eye-face-px", "200", "240"])
    assert json.loads((tmp_path / "dataset.json").read_text())["face_px"] == [200, 240]
    with pytest.raises(SystemExit, match="face_px"):
        render_dataset.main(args)


def test_eye_task_render_train_export_and_the_runtime_eye_stage(tmp_path):
    """The eye model's pipeline: eye crops with labels on the eye, a few steps, export, and a face
    model + eye model that re-reads only the twelve eye points."""
    data, run = tmp_path / "eyes", tmp_path / "run"
    render_dataset.main(["--task", "eyes", "--out", str(data), "--count", "4", "--val-count", "2", "--workers", "1"])
    with np.load(data / "train" / "shard_00000.npz") as z:
        images, points = z["images"], z["points"]
    s = render_dataset.EYE_SIZE
    assert images.shape == (8, s, s) and points.shape == (8, 6, 2)
    # corners first and last of the upper lid, left of the inner corner in every crop (right eyes mirrored)
    assert (points[:, 0, 0] < points[:, 3, 0]).all()
    assert (np.abs(points - 0.5) < 0.5).all()
    args = [f"--data={data}", f"--out={run}", "--batch_size=8", "--eval_every_s=1e9", "--lid_weight=5", "--max_steps=2",
            "--eye_open=0.16"]
    train_landmarks.main(args)
    card = export_onnx.export(run / "ckpt.pt", run / "eyes.onnx")
    assert card["task"] == "eyes" and card["onnx_vs_torch_max_abs"] < export_onnx.TOLERANCE
    assert 0.0 <= card["validation_synthetic"]["open_acc"] <= 1.0

    from facemocap.server.landmarks import default_model_path
    plain = LandmarkModel.load(default_model_path(), eyes=False)
    with_eyes = LandmarkModel.load(default_model_path(), eyes=run / "eyes.onnx")
    assert with_eyes.eyes is not None and with_eyes.eyes.info.landmark_order == "eye6"
    assert with_eyes.eyes.info.confidence == "eye_open"
    from facemocap.synth import neutral_face, render
    image, _, _ = render(neutral_face(), width=200, height=200, face_px=110)
    a = plain.predict(image, (100, 100), 180.0).points
    b = with_eyes.predict(image, (100, 100), 180.0).points
    eye = np.zeros(68, bool)
    eye[36:48] = True
    assert np.array_equal(a[~eye], b[~eye]) and not np.array_equal(a[eye], b[eye])
    assert np.abs(b[eye] - a[eye]).max() < 60          # still around the eyes, not somewhere else
    eye_open = with_eyes.predict(image, (100, 100), 180.0).eye_open
    assert plain.predict(image, (100, 100), 180.0).eye_open is None and eye_open.shape == (2,)
    assert (np.isnan(eye_open) | ((eye_open >= 0) & (eye_open <= 1))).all()


def test_the_eye_open_target_is_shut_below_half_the_openness_and_open_from_it():
    t = train_landmarks.open_target(np.array([0.0, 0.08, 0.12, 0.16, 0.9, np.nan]), 0.16)
    np.testing.assert_allclose(t, [0.0, 0.0, 0.5, 1.0, 1.0, 1.0])
    assert export_onnx.confidence_meaning("eyes", {"eye_open": 0.16}) == "eye_open"
    assert export_onnx.confidence_meaning("eyes", {"eye_open": 0.0}) == "none"
    assert export_onnx.confidence_meaning("face", {"eye_open": 0.16}) == "face"


def test_the_shipped_model_converts_back_to_a_trainable_net_that_computes_the_same():
    from facemocap.server.landmarks import default_model_path
    import onnxruntime as ort
    rng = np.random.default_rng(1)
    calibration = torch.from_numpy(rng.normal(0, 1, (32, 1, 80, 80)).astype(np.float32))
    net = export_onnx.net_from_onnx(default_model_path(), calibration)
    x = rng.normal(0, 1, (4, 1, 80, 80)).astype(np.float32)
    want_pts, want_conf = ort.InferenceSession(str(default_model_path())).run(None, {"image": x})
    with torch.no_grad():
        pts, conf = train_landmarks.Exported(net.eval())(torch.from_numpy(x))
        assert np.abs(pts.numpy() - want_pts).max() < 1e-4 and np.abs(conf.numpy() - want_conf).max() < 1e-4
        # in training mode BatchNorm uses the batch's statistics: on the calibration batch that is the same
        eval_pts, _ = net.eval()(calibration)
        train_pts, _ = net.train()(calibration)
    assert np.abs(train_pts.numpy() - eval_pts.numpy()).max() < 1e-4
    assert sum(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules()) > 10   # trainable as it was


def test_a_grown_net_starts_as_the_same_function_and_round_trips_through_onnx(tmp_path):
    rng = np.random.default_rng(2)
    net = train_landmarks.LandmarkNet(80)
    for m in net.modules():                     # non-trivial BatchNorm statistics
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.2, 0.2), m.running_var.uniform_(0.5, 2.0)
    big = net.eval().grown(2).eval()
    x = torch.from_numpy(rng.normal(0, 1, (4, 1, 80, 80)).astype(np.float32))
    with torch.no_grad():
        assert torch.allclose(net(x)[0], big(x)[0], atol=1e-6)
        for m in big.modules():                 # now let the new blocks do something
            if isinstance(m, torch.nn.BatchNorm2d) and not m.weight.abs().sum():
                m.weight.fill_(0.3)
        want = big(x)
    assert big.extra == 2 and not torch.allclose(want[0], net(x)[0], atol=1e-4)
    path = tmp_path / "big.onnx"
    torch.onnx.export(train_landmarks.Exported(big), (x[:1],), str(path), input_names=["image"],
                      output_names=["landmarks", "confidence"], opset_version=17, dynamo=False,
                      dynamic_axes={"image": {0: "N"}})
    model = onnx.load(str(path))
    model.metadata_props.add(key="facemocap.input_size", value="80")
    onnx.save(model, str(path))
    back = export_onnx.net_from_onnx(path, torch.from_numpy(rng.normal(0, 1, (16, 1, 80, 80)).astype(np.float32)))
    with torch.no_grad():
        assert back.extra == 2 and torch.allclose(back.eval()(x)[0], want[0], atol=1e-4)


@pytest.mark.parametrize("option", ["lookalike_fraction", "hand_fraction"])
def test_the_lookalike_and_hand_shares_change_only_the_negatives(option):
    """``render_dataset --lookalikes`` and ``--hands``: the same seed gives the same faces whatever
    the share, so a set without them is a control for one with them; only negative renders' crops
    differ."""
    kinds = {}
    for index in range(40):
        none, every = (render_dataset.make_samples(3, "train", index, **{"lookalike_fraction": 0.0, "hand_fraction": 0.0, option: f})
                       for f in (0.0, 1.0))
        negative = none[0][2] == 0.0
        kinds.setdefault(negative, (none, every))
        if len(kinds) == 2:
            break
    (pos_none, pos_every), (neg_none, neg_every) = kinds[False], kinds[True]
    for a, b in zip(pos_none, pos_every):
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) and np.array_equal(a[3], b[3], equal_nan=True)
    assert not np.array_equal(neg_none[0][0], neg_every[0][0])     # the first crop is on the lookalike or hand
    assert all(s[2] == 0.0 for s in neg_none + neg_every)


def _photos(folder):
    """Two small face-free 'photos' for the renderer's photo backgrounds: a colour gradient and a gray texture."""
    import cv2
    folder.mkdir()
    yy, xx = np.mgrid[0:160, 0:200]
    cv2.imwrite(str(folder / "a.png"), np.stack([xx, yy, 255 - xx], -1).astype(np.uint8))
    cv2.imwrite(str(folder / "b.jpg"), np.random.default_rng(0).integers(0, 255, (150, 150), dtype=np.uint8))
    return folder


def test_photo_backgrounds_keep_the_faces_and_are_recorded(tmp_path):
    """``render_dataset --photos``: a share of renders on a photo view, drawn from its own stream, so
    the faces (pose, expression, labels' crop facts aside) are those of the set without photos; a
    share of 0 is that set bit for bit; the dataset records the photos' digest and share, and a
    resumed set refuses another share."""
    photos = str(_photos(tmp_path / "photos"))
    changed = 0
    for index in range(12):
        plain = render_dataset.make_samples(3, "train", index)
        shot = render_dataset.make_samples(3, "train", index, photos=photos, photo_fraction=1.0)
        zero = render_dataset.make_samples(3, "train", index, photos=photos, photo_fraction=0.0)
        assert all(np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) for a, b in zip(plain, zero))
        face = [render_dataset.INFO_KEYS.index(k) for k in ("yaw", "pitch", "roll", "jaw_open", "smile")]
        assert all(np.array_equal(a[3][face], b[3][face]) and a[2] == b[2] for a, b in zip(plain, shot))
        changed += not np.array_equal(plain[0][0], shot[0][0])
    assert changed == 12

    data = tmp_path / "data"
    cli = ["--out", str(data), "--count", "2", "--val-count", "2", "--workers", "1", "--photos", photos]
    render_dataset.main(cli)
    meta = json.loads((data / "dataset.json").read_text())
    assert meta["photo_fraction"] == render_dataset.PHOTO_FRACTION and len(meta["photos"]) == 64
    with pytest.raises(SystemExit, match="photo_fraction"):
        render_dataset.main(cli + ["--photo-share", "0.9"])
    with pytest.raises(SystemExit, match="no photos"):
        render_dataset.main(["--out", str(tmp_path / "other"), "--photos", str(tmp_path)])


def test_acquisition_crops_are_too_large_positives_of_the_same_faces():
    """``render_dataset --acquire``: a share of positive renders, drawn from its own stream, whose first
    crop is ACQUIRE_SCALE x the nominal one (a positive, the whole face inside it, the face drawn
    smaller so the crop fits the canvas); the other crop stays a detector crop; negatives, and every
    render at share 0, are as before."""
    rd = render_dataset
    kind, scale, yaw = (rd.INFO_KEYS.index(k) for k in ("kind", "scale", "yaw"))
    seen = 0
    for index in range(30):
        plain = rd.make_samples(3, "train", index)
        assert all(np.array_equal(a[0], b[0]) for a, b in zip(plain, rd.make_samples(3, "train", index, acquire_fraction=0.0)))
        every = rd.make_samples(3, "train", index, acquire_fraction=1.0)
        if plain[0][2] == 0.0:                                     # a negative render: untouched
            assert all(np.array_equal(a[0], b[0]) for a, b in zip(plain, every))
            continue
        seen += 1
        (img, pts, conf, info), detect = every[0], every[1]
        assert info[kind] == rd.KIND_ACQUIRE and detect[3][kind] == rd.KIND_DETECT and conf == 1.0
        assert rd.ACQUIRE_SCALE[0] <= info[scale] <= rd.ACQUIRE_SCALE[1]
        assert info[yaw] == plain[0][3][yaw]                       # the same face
        extent = (pts.max(0) - pts.min(0)).max()                   # crop-normalised: the face is that much smaller
        assert np.all(pts > 0) and np.all(pts < 1) and 0.85 < extent * rd.CROP_SCALE * info[scale] < 1.2
    assert seen >= 10


def test_hidden_eyes_become_negatives_with_the_same_images_and_labels(monkeypatch):
    """--hidden-eyes negative changes only conf, and only for eyes the render reports unseen."""
    from facemocap.server.crop import EYE_POINTS
    import facemocap.synth as synth
    seen_counts, render = [], synth.render

    def spy(*a, **k):
        out = render(*a, **k)
        seen_counts.append([int(out[2]["landmarks_seen"][EYE_POINTS[s]].sum()) for s in ("left", "right")])
        return out
    monkeypatch.setattr(synth, "render", spy)
    labelled = [render_dataset.make_eye_samples(36, "val", i) for i in range(24)]
    marked = [render_dataset.make_eye_samples(36, "val", i, hidden_negative=True) for i in range(24)]
    counts = seen_counts[24:]
    assert counts == seen_counts[:24]
    confs = []
    for a, b, n in zip(labelled, marked, counts):
        for (ia, pa, ca, ra), (ib, pb, cb, rb), k in zip(a, b, n):
            assert np.array_equal(ia, ib) and np.array_equal(pa, pb) and np.array_equal(ra, rb) and ca == 1.0
            assert cb == (0.0 if k < render_dataset.EYE_SEEN_MIN else 1.0)
            confs.append(cb)
    assert 0.0 in confs and 1.0 in confs                 # the 24 renders hold hidden eyes and seen ones
    assert export_onnx.confidence_meaning("eyes", {"eye_open": 0.0}, {"hidden_eyes": "negative"}) == "eye_seen"
    assert export_onnx.confidence_meaning("eyes", {"eye_open": 0.0}, {"hidden_eyes": "label"}) == "none"
    with pytest.raises(ValueError, match="one thing"):
        export_onnx.confidence_meaning("eyes", {"eye_open": 0.16}, {"hidden_eyes": "negative"})


def test_a_resumed_eye_set_refuses_another_hidden_eye_choice(tmp_path):
    args = ["--task", "eyes", "--out", str(tmp_path), "--count", "1", "--val-count", "1", "--workers", "1"]
    render_dataset.main(args)
    with pytest.raises(SystemExit, match="hidden_eyes"):
        render_dataset.main(args + ["--hidden-eyes", "negative"])


def test_an_eye_stage_that_sees_no_eye_leaves_the_face_models_points():
    """confidence "eye_seen": under EYE_SEEN_THRESHOLD the eye stage's six points for that eye are not used."""
    from dataclasses import replace as replaced
    from facemocap.server import landmarks as lm
    from facemocap.synth import neutral_face, render

    class SeenSays:                      # the packaged eye stage's points, with a given confidence per eye
        def __init__(self, session, conf):
            self.session, self.conf = session, np.asarray(conf, np.float32).reshape(2, 1)

        def get_inputs(self):
            return self.session.get_inputs()

        def get_outputs(self):
            return self.session.get_outputs()

        def run(self, names, feeds):
            points, _ = self.session.run(names, feeds)
            return points, self.conf

    packaged = lm.EyeModel.load()
    face = LandmarkModel.load(lm.default_model_path(), eyes=False)
    image, _, _ = render(neutral_face(), width=200, height=200, face_px=110)
    points = face.predict(image, (100, 100), 180.0).points
    info = replaced(packaged.info, confidence="eye_seen")
    both, _ = lm.EyeModel(SeenSays(packaged._session, [0.9, 0.8]), info).refine(image, points)
    one, _ = lm.EyeModel(SeenSays(packaged._session, [0.9, 0.1]), info).refine(image, points)
    left, right = lm.EYE_POINTS["left"], lm.EYE_POINTS["right"]
    assert not np.array_equal(both[left], points[left]) and not np.array_equal(both[right], points[right])
    assert np.array_equal(one[left], both[left]) and np.array_equal(one[right], points[right])


def test_a_kept_candidate_ships_stamped_with_the_package_version_and_otherwise_unchanged(tmp_path):
    import onnxruntime as ort
    from facemocap import __version__
    candidate = Path(__file__).resolve().parents[1] / "candidates" / "eyes-EK4.onnx"
    out = export_onnx.ship(candidate, tmp_path / "eyes.onnx")
    before = {p.key: p.value for p in onnx.load(str(candidate)).metadata_props}
    after = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    assert after == {**before, "facemocap.version": __version__}
    x = np.random.default_rng(0).normal(size=(2, 1, 32, 32)).astype(np.float32)
    run = lambda path: ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(None, {"image": x})
    assert all(np.array_equal(a, b) for a, b in zip(run(candidate), run(out)))
    card = json.loads(out.with_suffix(".json").read_text())
    assert card["version"] == __version__ and card["shipped_from"] == "eyes-EK4.onnx"
    assert card["training"] == json.loads(candidate.with_suffix(".json").read_text())["training"]
