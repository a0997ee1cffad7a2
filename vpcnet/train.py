"""Training the completion networks of :mod:`vpcnet.zoo` (``vpcnet train``): VPC-Net, its ablations, and
the baselines TopNet and 3D-EPN, on the same data, batches and optimiser; each network brings its own
loss (``model.loss``): VPC-Net's family the paper's loss below, TopNet the Chamfer distance of its leaves,
3D-EPN an L1 loss on its log distance field.

The paper's recipe (``--recipe paper``), with its step boundaries scaled to the run's length S (the paper
ran 100k steps): Adam at 1e-4, multiplied by 0.7 every S/2 steps (50k of 100k), floor 1e-6; batch 8;
VPC-Net's loss EMD(coarse, gt_coarse) + alpha CD(dense, gt) + alpha CD(refined, gt) with alpha 0.01,
0.1, 0.5, 1.0 from steps 0, S/10, S/5, S/2 (PCN's schedule at 10k, 20k and 50k of 100k steps, which the
paper's "from 0.01 to 1 in the first 50k steps" follows). Other schedules and the named recipes are in
:mod:`vpcnet.schedules`. With ``ema`` > 0 the run also keeps an exponential moving average of the weights
(``torch.optim.swa_utils.AveragedModel``, buffers included); validation and export then use the average.

Reproducible and resumable: the batch of step k is drawn from a generator seeded by (seed, k, rank), so
a run resumed from its checkpoint draws exactly the batches an uninterrupted run would; checkpoints
(model, optimiser, step, configuration) are written atomically every ``ckpt_every`` steps and at the
end, and loaded with ``torch.load(weights_only=True)``. Each save first moves the checkpoint before it to
``checkpoint.prev.pt``; a resume whose ``checkpoint.pt`` does not load (cut off, damaged, NaN, tensors
that do not fit its configuration) says so in one note line and continues from ``checkpoint.prev.pt``.
One run per folder at a time (:func:`kitti_io.runlock.run_lock`).

Several processes: launched by ``torchrun --nproc_per_node N``, the same command trains with
DistributedDataParallel (gloo on CPUs, nccl on GPUs; :func:`init_distributed` joins the group); every
rank draws its own batch of ``batch`` samples (the global batch is N x batch), rank 0 logs and
checkpoints.

Outputs in the run folder: ``checkpoint.pt`` and ``checkpoint.prev.pt``, ``train_log.csv`` (step, lr,
alpha, losses, seconds), ``val_log.csv`` (step, val EMD of the coarse output x10^2, val CD-L1 of the
dense output x10^3), ``learning_curve.png`` and ``run.json`` (configuration, command, versions). The
logs are appended a row per step; on a resume, rows past the checkpoint and a cut-off row are dropped.
"""
from __future__ import annotations

import csv
import io
import json
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from kitti_io.atomic import atomic_open, atomic_write_bytes, atomic_write_json
from kitti_io.errors import DataError
from kitti_io.progress import progress as progress_bar
from kitti_io.runlock import run_lock

from .box_error import BOX_ERRORS, DRAW_OF, TABLE_OF, TABLES_DIR, BoxErrorDraw, apply_box_errors, draw_box_errors
from .data import DataConfig, SplitData, load_split
from .losses import chamfer_l1, emd_assignment
from .model import MODEL_FLAGS, pad_batch
from .schedules import RECIPES, alpha_at, check_schedule, lr_at  # noqa: F401 (alpha_at, lr_at: re-exported)
from .weights import check_finite, load_state
from .zoo import build_model, config_for

PREV_CHECKPOINT = "checkpoint.prev.pt"

# What VPC-Net's refiner samples from (ModelConfig fields): FPS over input + dense points (the paper's
# ShapeNet model), the same after the input replaces the dense points it covers, or the dense points alone
# (the paper's KITTI setting).
REFINER_INPUTS = {"fps": {"refine_with_input": True, "merge": "fps"},
                  "thin": {"refine_with_input": True, "merge": "thin"},
                  "swap": {"refine_with_input": True, "merge": "swap"},
                  "dense": {"refine_with_input": False, "merge": "fps"}}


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
    schedule: str = "step"
    warmup: int = 0
    ema: float = 0.0
    alpha: str = "paper"
    refiner_input: str = "fps"
    box_error: str = "none"
    data: DataConfig = field(default_factory=DataConfig)

    def __post_init__(self):
        check_schedule(self)
        if self.refiner_input not in REFINER_INPUTS:
            raise ValueError(f"refiner_input must be one of {', '.join(REFINER_INPUTS)}, got {self.refiner_input!r}")
        if self.box_error not in BOX_ERRORS:
            raise ValueError(f"box_error must be one of {', '.join(BOX_ERRORS)}, got {self.box_error!r}")

    def box_error_draw(self) -> BoxErrorDraw | None:
        """The draw of box error applied to the training samples (vpcnet/box_error.py); None: perfect boxes."""
        if self.box_error == "none":
            return None
        return BoxErrorDraw(str(TABLES_DIR / TABLE_OF[self.box_error]), **DRAW_OF[self.box_error])

    def model_config(self):
        if self.model in MODEL_FLAGS and MODEL_FLAGS[self.model].get("refiner"):
            return config_for(self.model, self.preset, **REFINER_INPUTS[self.refiner_input])
        return config_for(self.model, self.preset)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        d = {**RECIPES["paper"], **d}  # runs made before recipes existed used the paper's
        data = d.pop("data", {})
        data = {k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items()}
        return cls(**d, data=DataConfig(**data))


def sample_batch(split: SplitData, idx: np.ndarray, n_out: int, n_coarse: int, rng: np.random.Generator,
                 max_input: int | None = None, box_error: BoxErrorDraw | None = None):
    """Padded partials (randomly subsampled to at most ``max_input`` points) and ground truth
    subsampled to the output and coarse sizes. Real KITTI crops have a median of a few hundred points, so
    capping the largest simulated partials costs little and keeps the encoder's padded batch small.
    With ``box_error``, each sample's partial and truth are moved by one draw of box error
    (:mod:`vpcnet.box_error`), drawn from ``rng`` after everything else.

    Returns:
        points (B, Nmax, 3), mask (B, Nmax), gt (B, n_out, 3), gt_coarse (B, n_coarse, 3); float32 tensors.
    """
    parts = [split.partial(i) for i in idx]
    if max_input:
        parts = [p if len(p) <= max_input else p[np.sort(rng.choice(len(p), max_input, replace=False))] for p in parts]
    G = split.gt.shape[1]
    gts = split.gt[split.shape_index[idx]]
    gt = np.stack([g[rng.choice(G, n_out, replace=n_out > G)] for g in gts])
    gtc = np.stack([g[rng.choice(G, n_coarse, replace=n_coarse > G)] for g in gts])
    if box_error is not None:
        err = draw_box_errors(rng, len(parts), box_error)
        parts = apply_box_errors(parts, *err)
        gt, gtc = np.stack(apply_box_errors(list(gt), *err)), np.stack(apply_box_errors(list(gtc), *err))
    points, mask = pad_batch(parts)
    return points, mask, torch.from_numpy(gt.astype(np.float32)), torch.from_numpy(gtc.astype(np.float32))


def _dist_info() -> tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def init_distributed() -> None:
    """Join torchrun's process group when ``WORLD_SIZE`` > 1 (nccl with one GPU per process, picked by
    ``LOCAL_RANK``; gloo without CUDA); a single process does nothing. Call once, before :func:`train`."""
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        if torch.cuda.is_available():
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")) % torch.cuda.device_count())
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        torch.distributed.init_process_group(backend=backend)


def save_checkpoint(state: dict, path: Path, keep_previous: bool = True) -> None:
    """``torch.save(state)`` to ``path`` atomically; with ``keep_previous`` the checkpoint there before is
    moved to ``checkpoint.prev.pt`` first (once the new one is written in full), the fallback of a resume."""
    with atomic_open(path, "wb") as f:
        torch.save(state, f)
        f.flush()
        os.fsync(f.fileno())  # a full disk fails here, before the previous checkpoint is moved
        if keep_previous and path.is_file():
            os.replace(path, path.with_name(PREV_CHECKPOINT))


def load_checkpoint(path: str | Path) -> dict:
    """A training checkpoint (model, optimiser, step, config), loaded safely."""
    return torch.load(path, map_location="cpu", weights_only=True)


def first_line(e: Exception) -> str:
    text = (str(e).strip().splitlines() or [""])[0]
    return f"{type(e).__name__}: {text[:120]}" if text else type(e).__name__


def make_ema(model, decay: float):
    """The exponential moving average of ``model``'s weights and buffers, or None when ``decay`` is 0."""
    if not decay:
        return None
    from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

    return AveragedModel(model, multi_avg_fn=get_ema_multi_avg_fn(decay), use_buffers=True)


def ema_state(ema) -> dict:
    """The checkpoint entries of an EMA: ``ema_model`` (a state dict of the network) and ``ema_count``."""
    if ema is None:
        return {}
    return {"ema_model": ema.module.state_dict(), "ema_count": int(ema.n_averaged)}


def load_run_checkpoint(path: Path, cfg, model, opt, ema=None) -> tuple[int, float]:
    """Load the checkpoint at ``path`` into ``model`` and ``opt``; returns (step, seconds so far). ``cfg`` is the
    run's configuration (a :class:`TrainConfig`, or any dataclass with ``to_dict`` / ``from_dict``, e.g. the box
    corrector's :class:`vpcnet.box_net.BoxTrainConfig`); the checkpoint's must equal it.

    Raises:
        ValueError: a checkpoint of a run with another configuration.
        DataError: a file that does not load (cut off, damaged, NaN, tensors that do not fit).
    """
    try:
        state = load_checkpoint(path)
        saved = type(cfg).from_dict(json.loads(state["train_config"]))
        tensors, step, seconds = dict(state["model"]), int(state["step"]), float(state.get("seconds", 0.0))
    except Exception as e:  # torch raises several types for cut-off or foreign files
        raise DataError(path, f"does not load ({first_line(e)})") from None
    if saved.to_dict() != cfg.to_dict():
        raise ValueError(f"{path}: holds a run with another configuration; use another --out")
    check_finite(tensors, path)
    load_state(model, tensors, path)
    try:
        opt.load_state_dict(state["optimizer"])
    except Exception as e:
        raise DataError(path, f"optimizer state does not load ({first_line(e)})") from None
    if ema is not None:
        if "ema_model" not in state:
            raise DataError(path, "has no ema_model although its configuration has ema > 0")
        check_finite(dict(state["ema_model"]), path)
        load_state(ema.module, dict(state["ema_model"]), path)
        ema.n_averaged.fill_(int(state["ema_count"]))
    return step, seconds


def _resume(out: Path, cfg: TrainConfig, model, opt, rank: int, ema=None) -> tuple[int, float, bool]:
    """Resume from ``checkpoint.pt``, or from ``checkpoint.prev.pt`` when the newest does not load.

    Returns:
        (start step, seconds so far, whether the next save may move checkpoint.pt to checkpoint.prev.pt:
        not after a fallback, which would put the damaged file over the good one).

    Raises:
        DataError: checkpoints present but none loads (naming checkpoint.pt and both reasons).
    """
    ckpt, prev = out / "checkpoint.pt", out / PREV_CHECKPOINT
    failed: list[str] = []  # why each file tried did not load
    for path in (ckpt, prev):
        if not path.is_file():
            if path == ckpt and prev.is_file():
                failed.append("missing")
            continue
        try:
            step, seconds = load_run_checkpoint(path, cfg, model, opt, ema)
        except DataError as e:
            failed.append(e.reason)
            continue
        if failed and rank == 0:
            print(f"note: {ckpt}: {failed[0]}; resuming from {path} (step {step})", file=sys.stderr)
        return step, seconds, not failed
    if len(failed) == 1:
        raise DataError(ckpt, f"{failed[0]}; no {PREV_CHECKPOINT} to fall back to (move it away to start afresh)")
    if failed:
        raise DataError(ckpt, f"{failed[0]}; and {PREV_CHECKPOINT}: {failed[1]} (move both away to start afresh)")
    return 0, 0.0, True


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

    Raises:
        ValueError: ``out`` holds a run with another configuration.
        DataError: ``out`` cannot be written or is held by another run, or its checkpoints do not load.
    """
    out = Path(out)
    if _dist_info()[0] != 0:  # rank 0 holds the lock and writes the folder
        return _train(cfg, out, progress, command, stop_at, max_seconds, device)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DataError(out, f"cannot create the run folder ({e.strerror})") from None
    with run_lock(out, "vpcnet train"):
        return _train(cfg, out, progress, command, stop_at, max_seconds, device)


def _train(cfg: TrainConfig, out: Path, progress, command, stop_at, max_seconds, device) -> Path:
    from kitti_io.provenance import provenance

    rank, world = _dist_info()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    ckpt_path = out / "checkpoint.pt"
    mcfg = cfg.model_config()
    torch.manual_seed(cfg.seed)
    device = resolve_device(device)
    model = build_model(mcfg).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    ema = make_ema(model, cfg.ema)
    start, elapsed, keep_previous = _resume(out, cfg, model, opt, rank, ema)
    net = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(model,
                                                        device_ids=[device.index] if device.type == "cuda" else None)
    train_split = load_split(cfg.data, "train", progress=progress if rank == 0 else False)
    val_split = load_split(cfg.data, "val", progress=progress if rank == 0 else False)
    if rank == 0:
        atomic_write_json(out / "run.json", {**provenance(cfg.to_dict()), **({"command": command} if command else {}),
                                             "model_config": mcfg.to_dict(), "world_size": world,
                                             **_box_error_record(cfg)})
    log_fields = ["step", "lr", "alpha", "total", "emd_coarse", "cd_dense", "cd_refined", "field_l1", "seconds"]
    truncate_log(out / "train_log.csv", start) if rank == 0 else None
    truncate_log(out / "val_log.csv", start) if rank == 0 else None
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
                              sample_batch(train_split, idx, n_target, mcfg.num_coarse, rng, cfg.max_input,
                                           cfg.box_error_draw()))
        lr, alpha = lr_at(step, cfg), alpha_at(step, cfg.steps, cfg.alpha)
        for g in opt.param_groups:
            g["lr"] = lr
        losses = model.loss(net(pts, mask), gt, gtc, weight=alpha, emd=cfg.emd)
        opt.zero_grad(set_to_none=True)
        losses["total"].backward()
        opt.step()
        if ema is not None:
            ema.update_parameters(model)
        done = step + 1
        stopping = done == stop_at or (max_seconds is not None and time.perf_counter() - t0 > max_seconds)
        if world > 1:  # rank 0's clock decides, so that every rank stops at the same step
            flag = torch.tensor([int(stopping)])
            torch.distributed.broadcast(flag, 0)
            stopping = bool(flag.item())
        if rank == 0:
            row = {"step": done, "lr": lr, "alpha": alpha, "seconds": round(elapsed + time.perf_counter() - t0, 3),
                   **{k: float(v.detach()) for k, v in losses.items()}}
            append_csv(out / "train_log.csv", log_fields, row)
            bar.set_postfix({k: f"{row[k]:.4f}" for k in ("total", "emd_coarse", "cd_dense", "field_l1") if k in row})
            if done % cfg.val_every == 0 or done == cfg.steps:
                append_csv(out / "val_log.csv", ["step", "val_emd_coarse", "val_cd_dense"],
                            {"step": done, **validate(ema.module if ema is not None else model, val_split, mcfg,
                                                      cfg.val_samples, cfg.max_input)})
            if done % cfg.ckpt_every == 0 or done == cfg.steps or stopping:
                save_checkpoint({"model": model.state_dict(), "optimizer": opt.state_dict(), "step": done,
                                 "seconds": elapsed + time.perf_counter() - t0,
                                 "train_config": json.dumps(cfg.to_dict()),
                                 "model_config": json.dumps(mcfg.to_dict()), **ema_state(ema)}, ckpt_path,
                                 keep_previous)
                keep_previous = True
                plot_learning_curve(out)
        if stopping:
            break
    if rank == 0 and start >= cfg.steps:
        plot_learning_curve(out)
    return ckpt_path


def _box_error_record(cfg: TrainConfig) -> dict:
    """The draw of box-error training, its settings and the SHA-256 of its table, for run.json."""
    from kitti_io.provenance import file_sha256

    draw = cfg.box_error_draw()
    if draw is None:
        return {}
    return {"box_error_draw": {**asdict(draw), "table_sha256": file_sha256(draw.table)}}


def append_csv(path: Path, fields: list[str], row: dict) -> None:
    new = not path.is_file()
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        if new:
            w.writeheader()
        w.writerow(row)


def truncate_log(path: Path, step: int) -> None:
    """Drop log rows past the checkpoint's step (written after the last checkpoint of a killed run) and a
    row cut off by a kill or a full disk (fewer fields than the header); rewritten atomically, or removed
    when no row is left (so that a cut-off header is written anew)."""
    if not path.is_file():
        return
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        fields = reader.fieldnames
    keep = [r for r in rows if None not in r.values() and (r.get("step") or "").isdigit() and int(r["step"]) <= step]
    if not fields or not keep:
        path.unlink()
        return
    with atomic_open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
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
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return path


@torch.no_grad()
def recalibrate_batchnorm(model, split: SplitData, cfg: TrainConfig, batches: int = 200, seed: int = 777) -> None:
    """Replace BN running statistics by their average over ``batches`` training batches ("precise BN").

    The running statistics of a short CPU run lag behind its last weight updates (momentum 0.1), and in
    the refiner, whose BN layers see a per-shape global feature tiled onto every point, that lag made the
    eval-mode output much worse than the train-mode one. Re-estimating the statistics with the final
    weights, in training mode and without gradients, removes the lag. The batches are drawn as in training,
    box error included (``cfg.box_error``). The model is left in eval mode.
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
        pts, mask, _, _ = sample_batch(split, idx, mcfg.num_output, mcfg.num_coarse, rng, cfg.max_input,
                                       cfg.box_error_draw())  # the inputs the network trained on
        model(pts, mask)
    for m, mom in zip(norms, saved):
        m.momentum = mom
    model.eval()
