"""DistributedDataParallel training on 2 CPU processes (gloo): it runs to the end, rank 0 alone writes."""
import os
import socket

import torch
import torch.multiprocessing as mp

from vpcnet.data import DataConfig, load_split
from vpcnet.train import TrainConfig, load_checkpoint, train

TINY = DataConfig(n_train=4, n_val=2, n_test=2, gt_points=2048, depth_views=2, lidar_views=2)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _worker(rank: int, world: int, port: int, out: str, cache: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), VPC_DATA_CACHE=cache)
    torch.distributed.init_process_group("gloo", rank=rank, world_size=world)
    cfg = TrainConfig(model="pcn", preset="cpu", steps=3, val_every=3, ckpt_every=3, val_samples=2, data=TINY,
                      threads=1)
    train(cfg, out, progress=False)
    torch.distributed.destroy_process_group()


def test_ddp_two_processes_gloo(tmp_path, monkeypatch):
    cache = str(tmp_path / "cache")
    monkeypatch.setenv("VPC_DATA_CACHE", cache)
    load_split(TINY, "train")
    load_split(TINY, "val")
    out = tmp_path / "run"
    mp.spawn(_worker, args=(2, _free_port(), str(out), cache), nprocs=2, join=True)
    state = load_checkpoint(out / "checkpoint.pt")
    assert state["step"] == 3
    import pandas as pd
    assert list(pd.read_csv(out / "train_log.csv")["step"]) == [1, 2, 3]


def test_ddp_steps_equal_one_process_averaging_both_ranks_gradients(tmp_path, monkeypatch):
    """Two gloo ranks = one process that averages, at every step, the gradients of the batches the two
    ranks draw (PCN: no batch norm, so nothing but the gradient is shared)."""
    import numpy as np

    from vpcnet.train import alpha_at, lr_at, sample_batch
    from vpcnet.zoo import build_model

    cache = str(tmp_path / "cache")
    monkeypatch.setenv("VPC_DATA_CACHE", cache)
    split = load_split(TINY, "train")
    load_split(TINY, "val")
    out = tmp_path / "run"
    mp.spawn(_worker, args=(2, _free_port(), str(out), cache), nprocs=2, join=True)
    trained = load_checkpoint(out / "checkpoint.pt")["model"]

    cfg = TrainConfig(model="pcn", preset="cpu", steps=3, val_every=3, ckpt_every=3, val_samples=2, data=TINY,
                      threads=1)
    mcfg = cfg.model_config()
    torch.manual_seed(cfg.seed)
    model = build_model(mcfg)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    for step in range(cfg.steps):
        opt.zero_grad()
        for rank in range(2):
            rng = np.random.default_rng([cfg.seed, step, rank])
            idx = rng.integers(0, len(split), cfg.batch)
            pts, mask, gt, gtc = sample_batch(split, idx, mcfg.num_output, mcfg.num_coarse, rng, cfg.max_input)
            loss = model.loss(model(pts, mask), gt, gtc, weight=alpha_at(step, cfg.steps))["total"]
            (loss / 2).backward()
        for g in opt.param_groups:
            g["lr"] = lr_at(step, cfg)
        opt.step()
    for k, v in model.state_dict().items():
        torch.testing.assert_close(trained[k], v, rtol=1e-5, atol=1e-6, msg=k)
