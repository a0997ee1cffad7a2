"""Training: the schedules, resuming equals an uninterrupted run, export and loading of weights."""
import json
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import torch

from vpcnet.data import DataConfig, load_split
from vpcnet.train import TrainConfig, alpha_at, load_checkpoint, lr_at, train

TINY = DataConfig(n_train=4, n_val=2, n_test=2, gt_points=2048, depth_views=2, lidar_views=2)


@pytest.fixture(autouse=True)
def data_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("VPC_DATA_CACHE", str(tmp_path_factory.getbasetemp() / "data_cache"))


def test_schedules_follow_the_paper_scaled():
    cfg = TrainConfig(steps=100_000)
    # PCN / VPC-Net: alpha 0.01 until 10k, 0.1 until 20k, 0.5 until 50k, then 1; lr x0.7 every 50k.
    assert [alpha_at(s, 100_000) for s in (0, 9_999, 10_000, 19_999, 20_000, 49_999, 50_000, 99_999)] == \
        [0.01, 0.01, 0.1, 0.1, 0.5, 0.5, 1.0, 1.0]
    assert lr_at(0, cfg) == 1e-4 and lr_at(49_999, cfg) == 1e-4 and lr_at(50_000, cfg) == pytest.approx(7e-5)
    assert alpha_at(600, 6000) == 0.1 and lr_at(3000, replace(cfg, steps=6000)) == pytest.approx(7e-5)
    assert lr_at(10**9, replace(cfg, steps=10)) == 1e-6  # the floor


def test_data_split_is_deterministic_and_disjoint():
    a = load_split(TINY, "train")
    b = load_split(TINY, "val")
    assert set(a.seeds).isdisjoint(b.seeds) and set(b.seeds) == {10_000_000, 10_000_001}
    assert a.gt.shape == (4, 2048, 3) and len(a) >= 8
    # Canonical frame: every complete cloud spans x in [-0.5, 0.5].
    np.testing.assert_allclose(a.gt[:, :, 0].min(1), -0.5, atol=0.01)
    np.testing.assert_allclose(a.gt[:, :, 0].max(1), 0.5, atol=0.01)
    assert set(np.unique(a.kinds)) <= {0, 1} and (a.sizes() >= TINY.min_points).all()
    from vpcnet.data import make_shape
    s = make_shape(TINY, 2)
    np.testing.assert_array_equal(s.gt, a.gt[2])
    np.testing.assert_array_equal(s.partials[0], a.partial(int(np.flatnonzero(a.shape_index == 2)[0])))


def test_resumed_run_equals_uninterrupted(tmp_path):
    cfg = TrainConfig(model="vpcnet", preset="cpu", steps=4, val_every=2, ckpt_every=2, val_samples=2, data=TINY,
                      threads=1)
    train(cfg, tmp_path / "straight", progress=False)
    # Interrupted at step 2 (checkpointed), then the same call again.
    half = tmp_path / "resumed"
    train(cfg, half, progress=False, stop_at=2)
    assert load_checkpoint(half / "checkpoint.pt")["step"] == 2
    train(cfg, half, progress=False)
    a, b = load_checkpoint(tmp_path / "straight/checkpoint.pt"), load_checkpoint(half / "checkpoint.pt")
    assert a["step"] == b["step"] == 4
    for k in a["model"]:
        torch.testing.assert_close(a["model"][k], b["model"][k], rtol=0, atol=0)
    log = pd.read_csv(half / "train_log.csv")
    assert list(log["step"]) == [1, 2, 3, 4]
    assert (half / "learning_curve.png").is_file()


def test_other_config_refuses_to_resume(tmp_path):
    cfg = TrainConfig(model="pcn", preset="cpu", steps=1, val_every=1, ckpt_every=1, val_samples=2, data=TINY,
                      threads=1)
    train(cfg, tmp_path, progress=False)
    with pytest.raises(ValueError, match="another configuration"):
        train(replace(cfg, model="vpcnet"), tmp_path, progress=False)


def test_export_and_load(tmp_path, capsys):
    from vpcnet.cli import main
    from vpcnet.weights import load_model
    from vpcnet.zoo import config_for
    cfg = TrainConfig(model="pcn", preset="cpu", steps=1, val_every=1, ckpt_every=1, val_samples=2, data=TINY,
                      threads=1)
    train(cfg, tmp_path / "run", progress=False)
    assert main(["export", str(tmp_path / "run/checkpoint.pt"), str(tmp_path / "w.pt")]) == 0
    meta = json.loads((tmp_path / "w.json").read_text())
    assert meta["steps"] == 1 and meta["model"] == "pcn" and len(meta["weights_sha256"]) == 64
    model, info = load_model(tmp_path / "w.pt")
    ref, _ = load_model(tmp_path / "run/checkpoint.pt")
    x = torch.rand(1, 50, 3) - 0.5
    # fp16 storage: outputs agree to half precision.
    torch.testing.assert_close(model(x).output, ref(x).output, atol=5e-3, rtol=0)
    assert model.config == config_for("pcn", "cpu") and info["name"] == "pcn_cpu"
    from kitti_io.errors import DataError
    with pytest.raises(DataError, match="another model configuration"):
        load_model(tmp_path / "w.pt", expect=config_for("vpcnet", "cpu"))
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    with pytest.raises(DataError, match="not a vpcnet weights file"):
        load_model(tmp_path / "junk.pt")


def test_export_with_another_refiner_merge(tmp_path, capsys):
    """A VPC-Net trained with refiner input thin, exported with --merge fps: the weights infer with fps (their
    output is the trained network's with its merge switched to fps, on the same weights), the JSON keeps the
    training's setting beside the shipped one, and --merge on a network without that merge exits 2."""
    import dataclasses

    from vpcnet.cli import main
    from vpcnet.weights import load_model
    cfg = TrainConfig(model="vpcnet", preset="cpu", steps=1, val_every=1, ckpt_every=1, val_samples=2, data=TINY,
                      threads=1, refiner_input="thin")
    train(cfg, tmp_path / "run", progress=False)
    assert main(["export", str(tmp_path / "run/checkpoint.pt"), str(tmp_path / "w.pt"), "--merge", "fps",
                 "--bn-batches", "0"]) == 0
    meta = json.loads((tmp_path / "w.json").read_text())
    assert meta["train_config"]["refiner_input"] == "thin" and meta["model_config"]["merge"] == "fps"
    model, _ = load_model(tmp_path / "w.pt")
    ref, _ = load_model(tmp_path / "run/checkpoint.pt")
    assert ref.config.merge == "thin" and model.config == dataclasses.replace(ref.config, merge="fps")
    # The same (fp16-rounded) weights in the trained network: with fps it gives the export's output exactly,
    # with its own thin merge another one (FPS picks are too sensitive to compare across fp16 rounding).
    ref.load_state_dict(model.state_dict())
    with torch.no_grad():  # an input on the predicted surface, which thin's cover test drops dense points for
        x = ref(torch.rand(1, 300, 3) - 0.5).dense[:, ::4].contiguous()
    thin = ref(x).output
    ref.config = model.config
    torch.testing.assert_close(model(x).output, ref(x).output, atol=0, rtol=0)
    assert not torch.equal(thin, model(x).output)
    # --merge dense: the same weights with the refiner on the dense points alone, so no input point can be
    # in the output; the JSON records the switch.
    assert main(["export", str(tmp_path / "run/checkpoint.pt"), str(tmp_path / "d.pt"), "--merge", "dense",
                 "--bn-batches", "0"]) == 0
    assert json.loads((tmp_path / "d.json").read_text())["model_config"]["refine_with_input"] is False
    dense, _ = load_model(tmp_path / "d.pt")
    assert dense.config == dataclasses.replace(ref.config, merge="thin", refine_with_input=False)
    ref.config = dense.config
    torch.testing.assert_close(dense(x).output, ref(x).output, atol=0, rtol=0)
    assert dense(x).output.shape == ref(x).dense.shape
    pcn = TrainConfig(model="pcn", preset="cpu", steps=1, val_every=1, ckpt_every=1, val_samples=2, data=TINY,
                      threads=1)
    train(pcn, tmp_path / "pcn", progress=False)
    capsys.readouterr()
    assert main(["export", str(tmp_path / "pcn/checkpoint.pt"), str(tmp_path / "p.pt"), "--merge", "fps"]) == 2
    assert "no such merge" in capsys.readouterr().err and not (tmp_path / "p.pt").exists()


def test_export_recalibrates_batchnorm_under_the_trained_merge(tmp_path):
    """--merge changes only the configuration: the batch-norm statistics are re-estimated under the refiner
    input the network trained with, so an fps-trained VPC-Net exported with --merge dense has exactly the
    tensors of its plain export, and only model_config differs."""
    from vpcnet.export import export_weights
    from vpcnet.weights import load_model
    cfg = TrainConfig(model="vpcnet", preset="cpu", steps=1, val_every=1, ckpt_every=1, val_samples=2, data=TINY,
                      threads=1, batch=2, refiner_input="fps")
    train(cfg, tmp_path / "run", progress=False)
    export_weights(tmp_path / "run/checkpoint.pt", tmp_path / "plain.pt", bn_batches=3)
    export_weights(tmp_path / "run/checkpoint.pt", tmp_path / "dense.pt", bn_batches=3, merge="dense")
    plain, _ = load_model(tmp_path / "plain.pt")
    dense, _ = load_model(tmp_path / "dense.pt")
    assert plain.config.refine_with_input and not dense.config.refine_with_input
    a, b = plain.state_dict(), dense.state_dict()
    assert a.keys() == b.keys()
    assert any(k.endswith("running_var") and not torch.all(a[k] == 1) for k in a)  # statistics were re-estimated
    for k in a:
        torch.testing.assert_close(a[k], b[k], atol=0, rtol=0)


def test_batchnorm_recalibration_averages_batch_statistics():
    from vpcnet.train import recalibrate_batchnorm
    from vpcnet.zoo import build_model, config_for
    split = load_split(TINY, "train")
    cfg = TrainConfig(model="vpcnet", preset="cpu", data=TINY)
    torch.manual_seed(0)
    model = build_model(config_for("vpcnet", "cpu"))
    bn = model.refiner_encoder.norms[0]
    seen = []
    hook = bn.register_forward_hook(lambda mod, inp, out: seen.append(inp[0].detach().reshape(-1, inp[0].shape[-1])))
    recalibrate_batchnorm(model, split, cfg, batches=3)
    hook.remove()
    assert not model.training and len(seen) == 3
    # Cumulative average of the three batch means (each batch has the same number of rows).
    torch.testing.assert_close(bn.running_mean, torch.stack([x.mean(0) for x in seen]).mean(0), rtol=1e-5, atol=1e-6)
    assert bn.momentum == 0.1  # restored


def test_cosine_schedule_by_hand():
    from vpcnet.schedules import alpha_at as alpha
    cfg = TrainConfig(steps=1000, schedule="cosine", warmup=100, lr=1e-3, lr_floor=1e-5)
    # Linear warm-up to the peak, then half a cosine: at the middle of the decay the mean of peak and floor.
    assert lr_at(0, cfg) == pytest.approx(1e-5) and lr_at(99, cfg) == pytest.approx(1e-3)
    assert lr_at(100, cfg) == pytest.approx(1e-3) and lr_at(550, cfg) == pytest.approx((1e-3 + 1e-5) / 2)
    assert lr_at(1000, cfg) == pytest.approx(1e-5)
    assert lr_at(500, replace(cfg, schedule="constant")) == 1e-3
    assert [alpha(s, 1000, "fast") for s in (0, 24, 25, 50, 99, 100)] == [0.01, 0.01, 0.1, 0.5, 0.5, 1.0]
    assert alpha(0, 1000, "one") == 1.0
    with pytest.raises(ValueError, match="warmup"):
        TrainConfig(steps=10, warmup=10, schedule="cosine")
    with pytest.raises(ValueError, match="^ema"):
        TrainConfig(ema=1.0)


def test_old_run_configs_read_as_the_paper_recipe():
    old = {k: v for k, v in TrainConfig().to_dict().items() if k not in ("schedule", "warmup", "ema", "alpha")}
    assert TrainConfig.from_dict(old) == TrainConfig(schedule="step", warmup=0, ema=0.0, alpha="paper")


def test_ema_run_resumes_exactly_and_its_average_is_the_loaded_model(tmp_path):
    from vpcnet.weights import load_model
    cfg = TrainConfig(model="pcn", preset="cpu", steps=4, val_every=2, ckpt_every=2, val_samples=2, data=TINY,
                      threads=1, ema=0.5, schedule="cosine", warmup=1, lr=1e-3)
    train(cfg, tmp_path / "straight", progress=False)
    train(cfg, tmp_path / "resumed", progress=False, stop_at=2)
    train(cfg, tmp_path / "resumed", progress=False)
    a, b = load_checkpoint(tmp_path / "straight/checkpoint.pt"), load_checkpoint(tmp_path / "resumed/checkpoint.pt")
    assert a["ema_count"] == b["ema_count"] == 4
    for k in a["ema_model"]:
        torch.testing.assert_close(a["ema_model"][k], b["ema_model"][k], rtol=0, atol=0)
    # The average differs from the last weights, and loading the checkpoint gives the average.
    w = next(k for k in a["model"] if a["model"][k].is_floating_point() and a["model"][k].numel() > 1)
    assert not torch.equal(a["model"][w], a["ema_model"][w])
    model, _ = load_model(tmp_path / "straight/checkpoint.pt")
    torch.testing.assert_close(model.state_dict()[w], a["ema_model"][w], rtol=0, atol=0)


def test_recipes_by_name_scale_their_warm_up_to_the_run():
    from vpcnet.schedules import RECIPES, recipe_fields
    assert recipe_fields("budget", 1000)["warmup"] == 50 and recipe_fields("budget", 10)["warmup"] == 1
    assert recipe_fields("budget", 1)["warmup"] == 0  # a one-step run has no room for a warm-up
    assert recipe_fields("paper", 1000) == RECIPES["paper"]
    cfg = TrainConfig(steps=1000, **recipe_fields("budget", 1000))
    assert lr_at(49, cfg) == pytest.approx(2e-3) and lr_at(999, cfg) < 1e-5


def test_recipe_of_names_the_recipe_a_config_was_trained_with():
    """A config made from a recipe reads back as that recipe; one without the schedule fields (older
    weights) as the paper's; one changed by a single option as custom."""
    from vpcnet.schedules import recipe_fields, recipe_of
    for name in ("paper", "budget"):
        assert recipe_of(TrainConfig(steps=4000, **recipe_fields(name, 4000)).to_dict()) == name
    assert recipe_of({"steps": 3000, "lr": 1e-4, "lr_decay": 0.7, "lr_floor": 1e-6}) == "paper"
    assert recipe_of(TrainConfig(steps=4000, **(recipe_fields("budget", 4000) | {"ema": 0.995})).to_dict()) == "custom"
