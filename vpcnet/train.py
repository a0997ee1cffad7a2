"""Training the completion networks of :mod:`vpcnet.zoo` (``vpcnet train``): VPC-Net, its ablations, and
the baselines TopNet and 3D-EPN, on the same data, batches and optimiser; each network brings its own
loss (``model.loss``): VPC-Net's family the paper's loss below, TopNet the Chamfer distance of its leaves,
3D-EPN an L1 loss on its log distance field.

The paper's recipe, with its step boundaries scaled to the run's length S (the paper ran 100k steps):
Adam at 1e-4, multiplied by 0.7 every S/2 steps (50k of 100k), floor 1e-6; batch 8; VPC-Net's loss
EMD(coarse, gt_coarse) + alpha CD(dense, gt) + alpha CD(refined, gt) with alpha 0.01, 0.1, 0.5, 1.0
from steps 0, S/10, S/5, S/2 (PCN's schedule at 10k, 20k and 50k of 100k steps, which the paper's
"from 0.01 to 1 in the first 50k steps" follows).

Reproducible and resumable: the batch of step k is drawn from a generator seeded by (seed, k, rank), so
a run resumed from its checkpoint draws exactly the batches an uninterrupted run would; checkpoints
(model, optimiser, step, configuration) are written atomically every ``ckpt_every`` steps and at the
end, and loaded with ``torch.load(weights_only=True)``.

Several processes: launched by ``torchrun --nproc_per_node N``, the same command trains with
DistributedDataParallel (gloo on CPUs, nccl on GPUs); every rank draws its own batch of ``batch``
samples (the global batch is N x batch), rank 0 logs and checkpoints.

Outputs in the run folder: ``checkpoint.pt``, ``train_log.csv`` (step, lr, alpha, losses, seconds),
``val_log.csv`` (step, val EMD of the coarse output x10^2, val CD-L1 of the dense output x10^3),
``learning_curve.png`` and ``run.json`` (configuration, command, versions).
"""
from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from kitti_io.progress import progress as progress_bar

from .data import DataConfig, SplitData, load_split
from .losses import chamfer_l1, emd_assignment
from .model import pad_batch
from .zoo import build_model, config_for

ALPHA_STEPS = ((0.0, 0.01), (0.1, 0.1), (0.2, 0.5), (0.5, 1.0))  # (fraction of the run, alpha)


@dataclass
class TrainConfig:
    """One training run."""

    model: str = "vpcnet"
    preset: str = "cpu"
    steps: int = 6000
    batch: int = 8
    lr: float = 1e-4
    lr_decay: float = 0.7
    lr_floor: float = 1e-6
    seed: int = 0
    val_every: int = 250
    val_samples: int = 128
    ckpt_every: int = 250
    threads: int = 0
    max_input: int = 1024
    emd: str = "assignment"
    data: DataConfig = field(default_factory=DataConfig)

    def model_config(self):
        return config_for(self.model, self.preset)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        d = dict(d)
        data = d.pop("data", {})
        data = {k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items()}
        return cls(**d, data=DataConfig(**data))


def alpha_at(step: int, total: int) -> float:
    """The Chamfer weight of the paper's schedule at ``step`` of ``total``."""
    a = ALPHA_STEPS[0][1]
    for frac, value in ALPHA_STEPS:
        if step >= frac * total:
            a = value
    return a


def lr_at(step: int, cfg: TrainConfig) -> float:
    """Learning rate: ``lr * decay^(step // (S/2))``, never below the floor."""
    period = max(1, cfg.steps // 2)
    return max(cfg.lr_floor, cfg.lr * cfg.lr_decay ** (step // period))


def sample_batch(split: SplitData, idx: np.ndarray, n_out: int, n_coarse: int, rng: np.random.Generator,
                 max_input: int | None = None):
    """Padded partials (randomly subsampled to at most ``max_input`` points) and ground truth
    subsampled to the output and coarse sizes. Real KITTI crops have a median of a few hundred points, so
    capping the largest simulated partials costs little and keeps the encoder's padded batch small.

    Returns:
        points (B, Nmax, 3), mask (B, Nmax), gt (B, n_out, 3), gt_coarse (B, n_coarse, 3); float32 tensors.
    """
    parts = [split.partial(i) for i in idx]
    if max_input:
        parts = [p if len(p) <= max_input else p[np.sort(rng.choice(len(p), max_input, replace=False))] for p in parts]
    points, mask = pad_batch(parts)
    G = split.gt.shape[1]
    gts = split.gt[split.shape_index[idx]]
    gt = np.stack([g[rng.choice(G, n_out, replace=n_out > G)] for g in gts])
    gtc = np.stack([g[rng.choice(G, n_coarse, replace=n_coarse > G)] for g in gts])
    return points, mask, torch.from_numpy(gt.astype(np.float32)), torch.from_numpy(gtc.astype(np.float32))


def _dist_info() -> tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def _atomic_save(obj, path: Path) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: str | Path) -> dict:
    """A training checkpoint (model, optimiser, step, config), loaded safely."""
    return torch.load(path, map_location="cpu", weights_only=True)


@torch.no_grad()
def validate(model, val: SplitData, cfg, n: int, max_input: int | None = None) -> dict[str, float]:
    """Mean EMD (x10^2) of the coarse output (NaN for networks without one) and CD-L1 (x10^3) of the
    dense output on a fixed val subset."""
    model.eval()
    idx = np.linspace(0, len(val) - 1, min(n, len(val))).astype(int)
    rng = np.random.default_rng(12345)
    emds, cds = [], []
    for lo in range(0, len(idx), 16):
        part = idx[lo:lo + 16]
        pts, mask, gt, gtc = sample_batch(val, part, cfg.num_output, cfg.num_coarse, rng, max_input)
        out = model(pts, mask)
        emds.append(emd_assignment(out.coarse, gtc.to(out.coarse)).cpu().numpy() if out.coarse is not None
                    else np.full(len(part), np.nan))
        cds.append(chamfer_l1(out.dense, gt.to(out.dense)).cpu().numpy())
    model.train()
    return {"val_emd_coarse": float(np.concatenate(emds).mean() * 1e2),
            "val_cd_dense": float(np.concatenate(cds).mean() * 1e3)}


def resolve_device(device: str | torch.device | None = None) -> torch.device:
    """The device to train on: ``device`` as given ('cpu', 'cuda', 'cuda:1'), or for None / 'auto' the GPU
    of this process's ``LOCAL_RANK`` (set by torchrun) when CUDA is available, else the CPU."""
    if device not in (None, "auto"):
        return torch.device(device)
    if torch.cuda.is_available():
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")) % torch.cuda.device_count())
    return torch.device("cpu")


def train(cfg: TrainConfig, out: str | Path, progress: bool | None = None, command: str | None = None,
          stop_at: int | None = None, max_seconds: float | None = None,
          device: str | torch.device | None = None) -> Path:
    """Train (or resume) a run in ``out``; returns the checkpoint path.

    Args:
        stop_at: stop after this step (checkpointed), as an interruption would; a later call continues.
        max_seconds: stop (checkpointed) once this invocation has run this long.
        device: see `resolve_device`; not part of the run's configuration, so a run can be resumed on
            another device.
    """
    from kitti_io.provenance import provenance

    out = Path(out)
    rank, world = _dist_info()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    ckpt_path = out / "checkpoint.pt"
    mcfg = cfg.model_config()
    torch.manual_seed(cfg.seed)
    device = resolve_device(device)
    model = build_model(mcfg).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    start, elapsed = 0, 0.0
    if ckpt_path.is_file():
        state = load_checkpoint(ckpt_path)
        saved = TrainConfig.from_dict(json.loads(state["train_config"]))
        if saved.to_dict() != cfg.to_dict():
            raise ValueError(f"{ckpt_path}: holds a run with another configuration; use another --out")
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        start = int(state["step"])
        elapsed = float(state.get("seconds", 0.0))
    net = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    train_split = load_split(cfg.data, "train", progress=progress if rank == 0 else False)
    val_split = load_split(cfg.data, "val", progress=progress if rank == 0 else False)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        (out / "run.json").write_text(json.dumps({**provenance(cfg.to_dict()), **({"command": command} if command else {}),
                                                  "model_config": mcfg.to_dict(), "world_size": world}, indent=1))
    log_fields = ["step", "lr", "alpha", "total", "emd_coarse", "cd_dense", "cd_refined", "field_l1", "seconds"]
    _truncate_log(out / "train_log.csv", start) if rank == 0 else None
    _truncate_log(out / "val_log.csv", start) if rank == 0 else None
    # 3D-EPN's target is a distance field, computed from more ground-truth points than it outputs.
    n_target = getattr(mcfg, "num_target", mcfg.num_output)
    model.train()
    t0 = time.perf_counter()
    bar = progress_bar(range(start, cfg.steps), initial=start, total=cfg.steps, desc=f"train {cfg.model}/{cfg.preset}",
                       unit="step", progress=False if rank != 0 else progress)
    for step in bar:
        rng = np.random.default_rng([cfg.seed, step, rank])
        idx = rng.integers(0, len(train_split), cfg.batch)
        pts, mask, gt, gtc = (t.to(device) for t in
                              sample_batch(train_split, idx, n_target, mcfg.num_coarse, rng, cfg.max_input))
        lr, alpha = lr_at(step, cfg), alpha_at(step, cfg.steps)
        for g in opt.param_groups:
            g["lr"] = lr
        losses = model.loss(net(pts, mask), gt, gtc, weight=alpha, emd=cfg.emd)
        opt.zero_grad(set_to_none=True)
        losses["total"].backward()
        opt.step()
        done = step + 1
        stopping = done == stop_at or (max_seconds is not None and time.perf_counter() - t0 > max_seconds)
        if world > 1:  # rank 0's clock decides, so that every rank stops at the same step
            flag = torch.tensor([int(stopping)])
            torch.distributed.broadcast(flag, 0)
            stopping = bool(flag.item())
        if rank == 0:
            row = {"step": done, "lr": lr, "alpha": alpha, "seconds": round(elapsed + time.perf_counter() - t0, 3),
                   **{k: float(v.detach()) for k, v in losses.items()}}
            _append_csv(out / "train_log.csv", log_fields, row)
            bar.set_postfix({k: f"{row[k]:.4f}" for k in ("total", "emd_coarse", "cd_dense", "field_l1") if k in row})
            if done % cfg.val_every == 0 or done == cfg.steps:
                _append_csv(out / "val_log.csv", ["step", "val_emd_coarse", "val_cd_dense"],
                            {"step": done, **validate(model, val_split, mcfg, cfg.val_samples, cfg.max_input)})
            if done % cfg.ckpt_every == 0 or done == cfg.steps or stopping:
                _atomic_save({"model": model.state_dict(), "optimizer": opt.state_dict(), "step": done,
                              "seconds": elapsed + time.perf_counter() - t0, "train_config": json.dumps(cfg.to_dict()), "model_config": json.dumps(mcfg.to_dict())},
                             ckpt_path)
                plot_learning_curve(out)
        if stopping:
            break
    if rank == 0 and start >= cfg.steps:
        plot_learning_curve(out)
    return ckpt_path


def _append_csv(path: Path, fields: list[str], row: dict) -> None:
    new = not path.is_file()
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        if new:
            w.writeheader()
        w.writerow(row)


def _truncate_log(path: Path, step: int) -> None:
    """Drop log rows past the checkpoint's step (written after the last checkpoint of a killed run)."""
    if not path.is_file():
        return
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return
    keep = [r for r in rows if int(r["step"]) <= step]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(keep)


def plot_learning_curve(run: str | Path) -> Path | None:
    """The paper's training-process figure: train and validation EMD (coarse) and CD (dense) by step."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    run = Path(run)
    if not (run / "train_log.csv").is_file():
        return None
    tr = pd.read_csv(run / "train_log.csv")
    va = pd.read_csv(run / "val_log.csv") if (run / "val_log.csv").is_file() else None
    w = max(1, len(tr) // 100)
    fig, ax = plt.subplots(2, 2, figsize=(10, 7))
    ax[0, 0].plot(tr["step"], tr["total"].rolling(w).mean()); ax[0, 0].set_title("train loss (total)")
    for col, label, scale in [("emd_coarse", "EMD coarse x10^2", 1e2), ("cd_dense", "CD dense x10^3", 1e3),
                              ("cd_refined", "CD refined x10^3", 1e3), ("field_l1", "field L1 x10^2", 1e2)]:
        if col in tr and tr[col].notna().any():
            ax[0, 1].plot(tr["step"], (tr[col] * scale).rolling(w).mean(), label=label)
    ax[0, 1].set_title("train loss terms (the model's own Chamfer: L1 or L2)"); ax[0, 1].legend(fontsize=8)
    if va is not None and len(va):
        if va["val_emd_coarse"].notna().any():
            ax[1, 0].plot(va["step"], va["val_emd_coarse"], "o-")
        else:
            ax[1, 0].text(0.5, 0.5, "no coarse output", ha="center", va="center", transform=ax[1, 0].transAxes)
        ax[1, 0].set_title("val EMD coarse (x10^2)")
        ax[1, 1].plot(va["step"], va["val_cd_dense"], "o-"); ax[1, 1].set_title("val CD-L1 dense (x10^3)")
    for a in ax.ravel():
        a.set_xlabel("step"); a.grid(alpha=0.3)
    fig.tight_layout()
    path = run / "learning_curve.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


@torch.no_grad()
def recalibrate_batchnorm(model, split: SplitData, cfg: TrainConfig, batches: int = 200, seed: int = 777) -> None:
    """Replace BN running statistics by their average over ``batches`` training batches ("precise BN").

    The running statistics of a short CPU run lag behind its last weight updates (momentum 0.1), and in
    the refiner, whose BN layers see a per-shape global feature tiled onto every point, that lag made the
    eval-mode output much worse than the train-mode one. Re-estimating the statistics with the final
    weights, in training mode and without gradients, removes the lag. The model is left in eval mode.
    """
    mcfg = model.config
    norms = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    if not norms:
        model.eval()
        return
    saved = [m.momentum for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None  # cumulative moving average: every batch weighs the same
    model.train()
    rng = np.random.default_rng(seed)
    for _ in range(batches):
        idx = rng.integers(0, len(split), cfg.batch)
        pts, mask, _, _ = sample_batch(split, idx, mcfg.num_output, mcfg.num_coarse, rng, cfg.max_input)
        model(pts, mask)
    for m, mom in zip(norms, saved):
        m.momentum = mom
    model.eval()
