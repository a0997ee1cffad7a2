"""The learned box corrector (vpcnet.box_net) and ``--model NAME+canon``: targets and decoding, the inverse of
box_change, resuming, export, and a corrector whose answer is known exactly (zero weights, the change in the
last layer's bias) moving a wrong box back onto the label."""
import json

import numpy as np
import pytest
import torch

from harness.completion.completer import is_known_model, make_completer
from kitti_io.boxes import Box
from kitti_io.canonical import (
    apply_box_change,
    box_change,
    box_with_change,
    from_canonical,
    to_canonical,
    undo_box_change,
)
from vpcnet.box_net import (
    BoxNet,
    BoxNetConfig,
    BoxTrainConfig,
    box_loss,
    box_targets,
    decode,
    export_box_net,
    load_box_net,
    predict_box_changes,
    train_box_net,
)
from vpcnet.data import DataConfig
from vpcnet.train import load_checkpoint

TINY = DataConfig(n_train=4, n_val=2, n_test=2, gt_points=2048, depth_views=2, lidar_views=2)
SMALL = BoxNetConfig(mlp1=(8, 16), mlp2=(16, 32), fc=(16,))
LABEL = Box(x=12.0, y=-3.0, z=-1.7, l=4.2, w=1.8, h=1.5, yaw=0.4)


@pytest.fixture(autouse=True)
def data_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("VPC_DATA_CACHE", str(tmp_path_factory.getbasetemp() / "data_cache"))


def test_box_with_change_inverts_box_change():
    # Hand-worked: yaw 0, length 4: a shift of 0.1 box lengths along x is 0.4 m along x; a turn round wraps to -pi.
    b = Box(x=10.0, y=2.0, z=-1.6, l=4.0, w=2.0, h=1.5, yaw=0.0)
    r = box_with_change(b, np.pi, 1.1, np.array([0.1, 0.0, 0.0]))
    np.testing.assert_allclose([r.x, r.y, r.z, r.l, r.w, r.h, r.yaw],
                               [10.4, 2.0, -0.85 - 0.825, 4.4, 2.2, 1.65, -np.pi], atol=1e-12)
    rng = np.random.default_rng(3)
    for _ in range(50):
        box = Box(*rng.uniform(-20, 20, 2), rng.uniform(-2, 0), *rng.uniform(1, 5, 3), rng.uniform(-np.pi, np.pi))
        change = (rng.uniform(-np.pi, np.pi), rng.uniform(0.8, 1.2), rng.normal(0, 0.1, 3))
        back = box_change(box_with_change(box, *change), box)
        assert back[0] == pytest.approx(change[0], abs=1e-9) and back[1] == pytest.approx(change[1], rel=1e-12)
        np.testing.assert_allclose(back[2], change[2], atol=1e-12)
        q = rng.normal(0, 0.3, (20, 3))
        np.testing.assert_allclose(undo_box_change(apply_box_change(q, *change), *change), q, atol=1e-12)


def test_targets_decode_and_loss():
    dyaw = np.array([0.1, np.pi - 0.05, -np.pi + 0.2, -0.3])
    scale, shift = np.array([1.0, 0.9, 1.2, 1.05]), np.arange(12.0).reshape(4, 3) / 100
    t = box_targets(dyaw, scale, shift)
    np.testing.assert_array_equal(t[:, 0].numpy(), [0, 1, 1, 0])
    np.testing.assert_allclose(t[:, 1].numpy(), [0.1, -0.05, 0.2, -0.3], atol=1e-6)  # the turn mod 180 deg
    out = t.clone()
    out[:, 0] = torch.where(t[:, 0] > 0.5, 20.0, -20.0)  # a certain logit
    d, s, sh, p = decode(out)
    np.testing.assert_allclose(np.mod(d - dyaw + np.pi, 2 * np.pi) - np.pi, 0, atol=1e-6)
    np.testing.assert_allclose(s, scale, rtol=1e-6)
    np.testing.assert_allclose(sh, shift, atol=1e-7)
    loss = box_loss(out, t)
    assert float(loss["turn"]) == pytest.approx(0, abs=1e-6) and float(loss["shift"]) == pytest.approx(0, abs=1e-7)
    # The turn's loss is 180-deg periodic: a turn off by pi costs nothing (the flip logit decides the turn round).
    off = out.clone()
    off[:, 1] += np.pi
    assert float(box_loss(off, t)["turn"]) == pytest.approx(0, abs=1e-6)
    off[:, 2] += 0.1
    assert float(box_loss(off, t)["shift"]) == pytest.approx(0.1, abs=1e-6)


def test_canon_moves_a_wrong_box_back_onto_the_label(tmp_path, constant_corrector):
    """The points of a car in its labelled box, seen in a wrong box; a corrector that knows the wrong box's change
    gives back the label, and the base network completes in it (its completion mapped to the wrong box's frame)."""
    from harness.completion.methods import CanonMethod

    k = 4.6 / LABEL.l  # the change scales the box as a whole (the draw's length ratio), so the wrong box is LABEL x k
    wrong = Box(x=12.3, y=-2.8, z=-1.75, l=4.6, w=LABEL.w * k, h=LABEL.h * k, yaw=0.4 + np.pi - 0.12)
    change = box_change(LABEL, wrong)
    constant_corrector(tmp_path / "stub.pt", change)
    rng = np.random.default_rng(0)
    crop = from_canonical(rng.uniform([-0.5, 0.0, -0.2], [0.5, 0.35, 0.2], (400, 3)), LABEL)
    base = make_completer("template")
    method = CanonMethod(base, tmp_path / "stub.pt")
    (box,) = method.boxes([(crop, wrong)])
    np.testing.assert_allclose(box.as_array(), LABEL.as_array(), atol=2e-6)  # fp32 outputs
    out = method.complete_crops([(crop, wrong)])[0]
    np.testing.assert_allclose(from_canonical(out, wrong), base.complete([(crop, box)])[0], atol=1e-9)
    # The crop in the wrong box is the crop in the label's box moved by the change (what the corrector undoes).
    np.testing.assert_allclose(to_canonical(crop, wrong), apply_box_change(to_canonical(crop, LABEL), *change),
                               atol=1e-9)
    # Fewer points than the fit's minimum: the box is kept.
    assert method.boxes([(crop[:5], wrong)])[0] == wrong
    assert is_known_model("pcn+canon") and is_known_model("pcn@w.pt+canon") and not is_known_model("nope+canon")


def test_answer_does_not_depend_on_the_batch():
    torch.manual_seed(0)
    net = BoxNet(SMALL)
    with torch.no_grad():
        net.out.weight.normal_()
    net.eval()
    rng = np.random.default_rng(1)
    clouds = [rng.normal(0, 0.2, (n, 3)) for n in (900, 40, 600)]
    together = predict_box_changes(net, clouds, max_input=512)
    for i, c in enumerate(clouds):
        alone = predict_box_changes(net, [c], max_input=512)
        for a, b in zip(together, alone):
            np.testing.assert_allclose(a[i], b[0], atol=1e-6)
    empty = predict_box_changes(net, [np.zeros((0, 3))])
    assert empty[0][0] == 0 and empty[1][0] == 1 and not empty[2].any()


def test_resumed_run_equals_uninterrupted_and_exports(tmp_path):
    cfg = BoxTrainConfig(steps=4, batch=4, val_every=2, ckpt_every=2, val_samples=4, data=TINY, net=SMALL, threads=1)
    train_box_net(cfg, tmp_path / "straight", progress=False)
    train_box_net(cfg, tmp_path / "resumed", progress=False, stop_at=2)
    assert load_checkpoint(tmp_path / "resumed/checkpoint.pt")["step"] == 2
    train_box_net(cfg, tmp_path / "resumed", progress=False)
    a, b = load_checkpoint(tmp_path / "straight/checkpoint.pt"), load_checkpoint(tmp_path / "resumed/checkpoint.pt")
    for k in a["model"]:
        torch.testing.assert_close(a["model"][k], b["model"][k], rtol=0, atol=0)
    with pytest.raises(ValueError, match="another configuration"):
        train_box_net(BoxTrainConfig(steps=5, batch=4, data=TINY, net=SMALL), tmp_path / "straight", progress=False)
    path = export_box_net(tmp_path / "straight/checkpoint.pt", tmp_path / "w.pt")
    net, info = load_box_net(path)
    assert info["name"] == "boxnet_cpu" and json.loads(path.with_suffix(".json").read_text())["steps"] == 4
    assert info["mirror"] is False
    flagged = export_box_net(tmp_path / "straight/checkpoint.pt", tmp_path / "wm.pt", mirror=True)
    assert load_box_net(flagged)[1]["mirror"] is True and json.loads(flagged.with_suffix(".json").read_text())["mirror"]
    full = BoxNet(SMALL)
    full.load_state_dict(a["model"])
    full.eval()
    x = torch.from_numpy(np.random.default_rng(2).normal(0, 0.2, (2, 50, 3)).astype(np.float32))
    m = torch.ones(2, 50, dtype=torch.bool)
    torch.testing.assert_close(net(x, m), full(x, m), atol=5e-3, rtol=5e-3)  # fp16 storage


def test_cli_refuses_bad_input(tmp_path, capsys):
    from vpcnet.cli import main

    assert main(["train-box", "--steps", "0", "--out", str(tmp_path / "r")]) == 2
    assert "--steps must be >= 1" in capsys.readouterr().err
    (tmp_path / "junk.pt").write_bytes(b"not torch")
    assert main(["export-box", str(tmp_path / "junk.pt"), str(tmp_path / "w.pt")]) == 2
    assert "not a box corrector checkpoint" in capsys.readouterr().err


def test_mirror_average_undoes_the_mirror_of_a_change():
    """The mirror of a car in change (dyaw, s, t) sits in (-dyaw, s, (tx, ty, -tz)): merging an answer with its
    mirror's exact counterpart gives the answer back; merging it with itself keeps only its symmetric part."""
    from vpcnet.box_net import mirror_average

    out = torch.tensor([[1.5, 0.3, 0.10, 0.02, 0.05, 0.07], [-2.0, 1.55, -0.2, 0.0, 0.1, -0.1]], dtype=torch.float64)
    mirrored = out * torch.tensor([1.0, -1.0, 1.0, 1.0, -1.0, 1.0], dtype=torch.float64)
    torch.testing.assert_close(mirror_average(out, mirrored), out)
    same = mirror_average(out, out)
    torch.testing.assert_close(same[:, 4], torch.zeros(2, dtype=torch.float64))  # no cross shift is left
    # turns 0.3 and -0.3 average to 0; 1.55 and -1.55 (both near 90 deg) to +-90 deg, not to 0
    assert float(same[0, 1]) == pytest.approx(0.0, abs=1e-12)
    assert abs(float(same[1, 1])) == pytest.approx(np.pi / 2, abs=1e-9)


def test_a_corrector_of_ones_own_by_name_and_the_mirror_flag_its_file_carries(tmp_path, constant_corrector):
    """``NAME+canon@WEIGHTS`` uses that file; a file saying ``mirror`` merges each answer with the mirrored crop's,
    which for a corrector that says the same for every input keeps only the change's symmetric part: no turn
    (below 90 deg) and no cross shift."""
    import hashlib

    from harness.completion.methods import CanonMethod
    from kitti_io.errors import DataError

    change = (0.2, 1.1, np.array([0.05, 0.02, 0.04]))
    constant_corrector(tmp_path / "plain.pt", change)
    state = torch.load(tmp_path / "plain.pt", weights_only=True)
    torch.save({**state, "mirror": True}, tmp_path / "mirror.pt")
    rng = np.random.default_rng(3)
    crop = from_canonical(rng.uniform([-0.5, 0.0, -0.2], [0.5, 0.35, 0.2], (300, 3)), LABEL)
    base = make_completer("template")
    plain = make_completer(f"template+canon@{tmp_path / 'plain.pt'}")
    mirrored = make_completer(f"template+canon@{tmp_path / 'mirror.pt'}")
    (b_plain,) = plain.method.boxes([(crop, LABEL)])
    (b_mirror,) = mirrored.method.boxes([(crop, LABEL)])
    np.testing.assert_allclose(b_plain.as_array(), box_with_change(LABEL, *change).as_array(), atol=2e-5)
    np.testing.assert_allclose(b_mirror.as_array(),
                               box_with_change(LABEL, 0.0, 1.1, np.array([0.05, 0.02, 0.0])).as_array(), atol=2e-5)
    # the fingerprint of a file without the flag is the one it had before the flag existed
    key = {"base": base.fingerprint, "canon": load_box_net(tmp_path / "plain.pt")[1]["sha256"], "min_points": 10}
    assert plain.fingerprint == hashlib.sha256(json.dumps(key).encode()).hexdigest()
    assert mirrored.fingerprint != plain.fingerprint
    assert CanonMethod(base, tmp_path / "plain.pt").fingerprint == plain.fingerprint
    assert plain.label == f"template+canon@{tmp_path / 'plain.pt'}"
    assert is_known_model("pcn+canon@w.pt") and is_known_model("pcn@a.pt+canon@w.pt+align")
    assert not is_known_model("nope+canon@w.pt")
    with pytest.raises(DataError, match="box corrector weights file not found"):
        make_completer(f"template+canon@{tmp_path / 'none.pt'}")
    torch.save({**state, "mirror": "yes"}, tmp_path / "bad.pt")
    with pytest.raises(DataError, match="not a box corrector weights file"):
        load_box_net(tmp_path / "bad.pt")
