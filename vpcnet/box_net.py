"""A learned box corrector: from a partial in the canonical frame of a wrong box, the box error it sits in.

Every completion network of :mod:`vpcnet.zoo` was trained in perfect boxes, and puts the car on the box's
axes whatever its points say (issue 31); box-error training makes a network follow its points, at a price in
perfect boxes (validation CD-L1 1.13-1.38 times, docs/results.md). Here following is made structural instead:
a small PointNet is trained, on the same procedural partials and the same draw of box error as box-error
training (:mod:`vpcnet.box_error`), to say how the vehicle sits in its box, the change ``(dyaw, scale, shift)``
of :func:`kitti_io.canonical.box_change` (``q = scale * R(dyaw) q0 + shift``, ``q0`` the points in the perfect
box). The harness's ``--model NAME+canon`` moves the box by it, lets NAME complete in the corrected box (where
a perfect box would put the points, so NAME keeps the shape it learned in perfect boxes) and maps the
completion back (:class:`harness.completion.methods.CanonMethod`). It is the learned counterpart of
``+rebox``, whose box comes from a template fit, and the issue's structural alternative to augmentation.

Outputs per partial: a logit that the box is turned round (``|dyaw| > 90 deg``), the turn modulo 180 deg
``t`` in radians, the shift (3,) in box lengths (canonical frame: x along the length, y up, z across) and the
log length ratio. The turn's loss is ``|sin(t_pred - t)|`` (180-deg periodic, so a turn near +-90 deg has no
seam), the shift's and the log scale's are L1, the turn round's binary cross-entropy (weight ``flip_weight``).
The last layer starts at zero: an untrained corrector says the box is right.

Training (``vpcnet train-box``) draws its batches like :func:`vpcnet.train.train` (the batch of step k from a
generator seeded by (seed, k); checkpoints every ``ckpt_every`` steps, resumed exactly; one run per folder),
and validates on a fixed draw of box errors on the validation split against the box as given (the error of
doing nothing). Outputs: ``checkpoint.pt``, ``train_log.csv``, ``val_log.csv``, ``run.json``; ``export`` writes
the weights file the harness loads (``{"model", "model_config", "name"}``, fp16, ``torch.load(weights_only=True)``).
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from kitti_io.atomic import atomic_open, atomic_write_json
from kitti_io.errors import DataError
from kitti_io.progress import progress as progress_bar
from kitti_io.runlock import run_lock

from .box_error import BOX_ERRORS, DRAW_OF, TABLE_OF, TABLES_DIR, BoxErrorDraw, apply_box_errors, draw_box_errors
from .data import DataConfig, SplitData, load_split
from .layers import PointMLP, masked_max, pad_batch, widths

__all__ = ["BoxNetConfig", "BoxNet", "BoxTrainConfig", "box_targets", "box_loss", "train_box_net",
           "export_box_net", "load_box_net", "predict_box_changes", "correct_boxes", "mirror_average",
           "SHIPPED_BOX_NET", "MIN_CORRECT_POINTS"]

SHIPPED_BOX_NET = Path(__file__).resolve().parent / "weights" / "boxnet_cpu.pt"
#: crops with fewer points keep their box in :func:`correct_boxes` as used by ``+canon`` and ``--box-source tracked``
#: (the same 10 as the pose refinement's ``RefineParams.min_align_points``, a test keeps them equal)
MIN_CORRECT_POINTS = 10


@dataclass(frozen=True)
class BoxNetConfig:
    """Layer widths: a per-point MLP, its max-pooled feature concatenated to each point's, a second MLP,
    max-pooled, then fully connected layers to the 6 outputs (flip logit, turn, shift (3), log scale)."""

    mlp1: tuple[int, ...] = (64, 128)
    mlp2: tuple[int, ...] = (256, 512)
    fc: tuple[int, ...] = (256, 128)

    def __post_init__(self) -> None:
        for k in ("mlp1", "mlp2", "fc"):
            object.__setattr__(self, k, widths(getattr(self, k), k))

    def to_dict(self) -> dict:
        return {"arch": "boxnet", **{k: list(v) for k, v in asdict(self).items()}}

    @classmethod
    def from_dict(cls, d) -> "BoxNetConfig":
        d = dict(d)
        if d.pop("arch", None) != "boxnet":
            raise ValueError("not a box corrector's configuration")
        return cls(**{k: tuple(v) for k, v in d.items()})


class BoxNet(nn.Module):
    """(B, N, 3) canonical partials and a (B, N) mask of real points -> (B, 6): flip logit, turn mod 180
    (rad), shift (3, box lengths), log length ratio."""

    def __init__(self, config: BoxNetConfig = BoxNetConfig()) -> None:
        super().__init__()
        self.config = config
        self.mlp1 = PointMLP(3, config.mlp1, bn=True, last_act=True)
        self.mlp2 = PointMLP(2 * config.mlp1[-1], config.mlp2, bn=True, last_act=True)
        self.fc = PointMLP(config.mlp2[-1], config.fc, bn=True, last_act=True)
        self.out = nn.Linear(config.fc[-1], 6)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, points: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        f = self.mlp1(points, mask)
        g = masked_max(f, mask)
        f = self.mlp2(torch.cat([f, g.unsqueeze(1).expand_as(f)], dim=-1), mask)
        return self.out(self.fc(masked_max(f, mask)))


def box_targets(dyaw: np.ndarray, scale: np.ndarray, shift: np.ndarray) -> torch.Tensor:
    """(B, 6) float32 targets of box changes (dyaw (B,) rad, scale (B,), shift (B, 3)): turned round (0/1),
    the turn wrapped to [-90, 90) deg, the shift, log scale."""
    dyaw = np.asarray(dyaw, dtype=np.float64)
    flip = np.abs(np.mod(dyaw + np.pi, 2 * np.pi) - np.pi) > np.pi / 2
    turn = np.mod(dyaw + np.pi / 2, np.pi) - np.pi / 2
    t = np.column_stack([flip.astype(np.float64), turn, np.asarray(shift, np.float64), np.log(scale)])
    return torch.from_numpy(t.astype(np.float32))


def decode(out: torch.Tensor) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Network outputs (B, 6) -> ``(dyaw (B,) rad, scale (B,), shift (B, 3), p_flip (B,))``: the turn round taken
    where its probability is above 1/2."""
    o = out.detach().double().cpu().numpy()
    p_flip = 1.0 / (1.0 + np.exp(-o[:, 0]))
    turn = np.mod(o[:, 1] + np.pi / 2, np.pi) - np.pi / 2
    dyaw = turn + np.where(p_flip > 0.5, np.pi, 0.0)
    dyaw = np.mod(dyaw + np.pi, 2 * np.pi) - np.pi
    return dyaw, np.exp(o[:, 5]), o[:, 2:5].copy(), p_flip


def box_loss(out: torch.Tensor, target: torch.Tensor, flip_weight: float = 0.2) -> dict[str, torch.Tensor]:
    """Per-term means over the batch (module docstring) and their ``total``."""
    flip = nn.functional.binary_cross_entropy_with_logits(out[:, 0], target[:, 0])
    turn = torch.sin(out[:, 1] - target[:, 1]).abs().mean()
    shift = (out[:, 2:5] - target[:, 2:5]).abs().sum(dim=1).mean()
    scale = (out[:, 5] - target[:, 5]).abs().mean()
    return {"total": flip_weight * flip + turn + shift + scale, "flip": flip, "turn": turn, "shift": shift,
            "scale": scale}


@dataclass
class BoxTrainConfig:
    """One training run of the box corrector (``vpcnet train-box``)."""

    steps: int = 6000
    batch: int = 16
    lr: float = 1e-3
    warmup: int = 200
    lr_floor: float = 1e-6
    seed: int = 0
    max_input: int = 512
    box_error: str = "detected_wide"
    flip_weight: float = 0.2
    val_every: int = 250
    val_samples: int = 512
    ckpt_every: int = 250
    threads: int = 0
    net: BoxNetConfig = field(default_factory=BoxNetConfig)
    data: DataConfig = field(default_factory=DataConfig)

    def __post_init__(self) -> None:
        if self.box_error not in BOX_ERRORS[1:]:
            raise ValueError(f"box_error must be one of {', '.join(BOX_ERRORS[1:])}, got {self.box_error!r}")
        for k in ("steps", "batch", "max_input", "val_every", "val_samples", "ckpt_every"):
            if getattr(self, k) < 1:
                raise ValueError(f"{k} must be >= 1, got {getattr(self, k)}")

    def draw(self) -> BoxErrorDraw:
        return BoxErrorDraw(str(TABLES_DIR / TABLE_OF[self.box_error]), **DRAW_OF[self.box_error])

    def to_dict(self) -> dict:
        d = asdict(self)
        d["net"] = self.net.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "BoxTrainConfig":
        d = dict(d)
        net = BoxNetConfig.from_dict(d.pop("net"))
        data = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.pop("data").items()}
        return cls(**d, net=net, data=DataConfig(**data))

    def lr_at(self, step: int) -> float:
        """Linear warm-up, then cosine decay to ``lr_floor``."""
        if step < self.warmup:
            return self.lr * (step + 1) / self.warmup
        frac = (step - self.warmup) / max(1, self.steps - self.warmup)
        return self.lr_floor + 0.5 * (self.lr - self.lr_floor) * (1.0 + math.cos(math.pi * frac))


def sample_box_batch(split: SplitData, idx: np.ndarray, rng: np.random.Generator, max_input: int,
                     draw: BoxErrorDraw):
    """Partials of ``idx`` (subsampled to at most ``max_input`` points) moved by one draw of box error each.

    Returns:
        points (B, Nmax, 3), mask (B, Nmax), targets (B, 6) (:func:`box_targets`).
    """
    parts = [split.partial(i) for i in idx]
    parts = [p if len(p) <= max_input else p[np.sort(rng.choice(len(p), max_input, replace=False))] for p in parts]
    err = draw_box_errors(rng, len(parts), draw)
    points, mask = pad_batch(apply_box_errors(parts, *err))
    return points, mask, box_targets(*err)


def box_errors_deg(pred: tuple, target: torch.Tensor) -> dict[str, np.ndarray]:
    """Per-partial errors of predicted box changes ``(dyaw, scale, shift, ...)`` against targets (B, 6): turn
    mod 180 deg, turned round wrongly (0/1), shift (box lengths, Euclidean), |log scale|."""
    t = target.double().numpy()
    dyaw, scale, shift = pred[0], pred[1], pred[2]
    true_dyaw = t[:, 1] + np.where(t[:, 0] > 0.5, np.pi, 0.0)
    d = np.mod(dyaw - true_dyaw + np.pi, 2 * np.pi) - np.pi
    turn = np.degrees(np.abs(np.mod(d + np.pi / 2, np.pi) - np.pi / 2))
    return {"turn_deg": turn, "flipped": (np.abs(d) > np.pi / 2).astype(float),
            "shift": np.linalg.norm(shift - t[:, 2:5], axis=1), "log_scale": np.abs(np.log(scale) - t[:, 5])}


@torch.no_grad()
def validate_box_net(model: BoxNet, val: SplitData, cfg: BoxTrainConfig) -> dict[str, float]:
    """Median turn error (deg, mod 180), share turned round wrongly, median shift error (box lengths) and median
    |log scale| error of the corrected box, and of the box as given (``given_*``), on a fixed draw."""
    model.eval()
    idx = np.linspace(0, len(val) - 1, min(cfg.val_samples, len(val))).astype(int)
    rng = np.random.default_rng(24680)
    rows: dict[str, list] = {}
    for lo in range(0, len(idx), 64):
        pts, mask, tgt = sample_box_batch(val, idx[lo:lo + 64], rng, cfg.max_input, cfg.draw())
        for prefix, pred in (("", decode(model(pts, mask))),
                             ("given_", (np.zeros(len(tgt)), np.ones(len(tgt)), np.zeros((len(tgt), 3))))):
            for k, v in box_errors_deg(pred, tgt).items():
                rows.setdefault(prefix + k, []).append(v)
    model.train()
    out = {}
    for k, v in rows.items():
        v = np.concatenate(v)
        out[k] = float(v.mean() if k.endswith("flipped") else np.median(v))
    return out


def train_box_net(cfg: BoxTrainConfig, out: str | Path, progress: bool | None = None, command: str | None = None,
                  stop_at: int | None = None) -> Path:
    """Train (or resume) a box corrector in ``out``; returns the checkpoint path.

    Raises:
        ValueError: ``out`` holds a run with another configuration.
        DataError: ``out`` cannot be written or is held by another run, or its checkpoint does not load.
    """
    from kitti_io.provenance import provenance

    from .train import append_csv, load_run_checkpoint, save_checkpoint, truncate_log

    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DataError(out, f"cannot create the run folder ({e.strerror})") from None
    with run_lock(out, "vpcnet train-box"):
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        model = BoxNet(cfg.net)
        opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
        ckpt = out / "checkpoint.pt"
        start, elapsed = load_run_checkpoint(ckpt, cfg, model, opt) if ckpt.is_file() else (0, 0.0)
        train_split = load_split(cfg.data, "train", progress=progress)
        val_split = load_split(cfg.data, "val", progress=progress)
        atomic_write_json(out / "run.json", {**provenance(cfg.to_dict()), **({"command": command} if command else {})})
        truncate_log(out / "train_log.csv", start)
        truncate_log(out / "val_log.csv", start)
        draw = cfg.draw()
        model.train()
        t0 = time.perf_counter()
        bar = progress_bar(range(start, cfg.steps), initial=start, total=cfg.steps, desc="train boxnet",
                           unit="step", progress=progress)
        fields = ["step", "lr", "total", "flip", "turn", "shift", "scale", "seconds"]
        val_fields = ["step", "turn_deg", "flipped", "shift", "log_scale",
                      "given_turn_deg", "given_flipped", "given_shift", "given_log_scale"]
        for step in bar:
            rng = np.random.default_rng([cfg.seed, step])
            idx = rng.integers(0, len(train_split), cfg.batch)
            pts, mask, tgt = sample_box_batch(train_split, idx, rng, cfg.max_input, draw)
            lr = cfg.lr_at(step)
            for g in opt.param_groups:
                g["lr"] = lr
            losses = box_loss(model(pts, mask), tgt, cfg.flip_weight)
            opt.zero_grad(set_to_none=True)
            losses["total"].backward()
            opt.step()
            done = step + 1
            row = {"step": done, "lr": lr, "seconds": round(elapsed + time.perf_counter() - t0, 3),
                   **{k: float(v.detach()) for k, v in losses.items()}}
            append_csv(out / "train_log.csv", fields, row)
            bar.set_postfix({k: f"{row[k]:.4f}" for k in ("total", "flip", "turn", "shift")})
            if done % cfg.val_every == 0 or done == cfg.steps:
                append_csv(out / "val_log.csv", val_fields, {"step": done, **validate_box_net(model, val_split, cfg)})
            if done % cfg.ckpt_every == 0 or done == cfg.steps or done == stop_at:
                save_checkpoint({"model": model.state_dict(), "optimizer": opt.state_dict(), "step": done,
                                 "seconds": elapsed + time.perf_counter() - t0,
                                 "train_config": json.dumps(cfg.to_dict()),
                                 "model_config": json.dumps(cfg.net.to_dict())}, ckpt)
            if done == stop_at:
                break
    return ckpt


def export_box_net(checkpoint: str | Path, path: str | Path, name: str = "boxnet_cpu", mirror: bool = False) -> Path:
    """The weights file of a trained corrector (fp16 floats) and a JSON of the same stem (its training
    configuration, steps and last validation row). ``mirror``: the file says that its answers are to be merged
    with those of the crop's left-right mirror (:func:`mirror_average`; ``+canon`` reads it, :func:`load_box_net`)."""
    from .train import load_checkpoint

    checkpoint = Path(checkpoint)
    try:
        state = load_checkpoint(checkpoint)
        cfg = BoxTrainConfig.from_dict(json.loads(state["train_config"]))
    except Exception as e:
        raise DataError(checkpoint, f"not a box corrector checkpoint ({e.__class__.__name__})") from None
    tensors = {k: (v.half() if v.is_floating_point() else v) for k, v in state["model"].items()}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "wb") as f:
        torch.save({"model": tensors, "model_config": json.dumps(cfg.net.to_dict()), "name": name,
                    "mirror": bool(mirror)}, f)
    import csv

    from kitti_io.provenance import command_line, file_sha256

    val, run = checkpoint.parent / "val_log.csv", checkpoint.parent / "run.json"
    last = list(csv.DictReader(open(val)))[-1] if val.is_file() else {}
    trained = json.loads(run.read_text()) if run.is_file() else {}
    atomic_write_json(path.with_suffix(".json"), {
        "name": name, "steps": int(state["step"]), "train_seconds": round(float(state.get("seconds", 0.0)), 1),
        "train_command": trained.get("command"), "train_git_commit": trained.get("git_commit"),
        "export_command": command_line(), "checkpoint_sha256": file_sha256(checkpoint), "sha256": file_sha256(path),
        "mirror": bool(mirror), "train_config": cfg.to_dict(), "validation": last})
    return path


def load_box_net(path: str | Path | None = None) -> tuple[BoxNet, dict]:
    """A box corrector in eval mode (default: the shipped one) and its info (path, sha256, name, mirror: whether
    its answers are meant to be merged with the mirrored crop's, :func:`predict_box_changes`; False for files
    exported before the flag existed).

    Raises:
        DataError: a missing or unreadable file, NaN or inf tensors, tensors that do not fit its configuration.
    """
    from kitti_io.provenance import file_sha256

    from .weights import check_finite, load_state

    path = Path(path) if path is not None else SHIPPED_BOX_NET
    if not path.is_file():
        raise DataError(path, "box corrector weights file not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
        cfg = BoxNetConfig.from_dict(json.loads(state["model_config"]))
        tensors = dict(state["model"])
        mirror = state.get("mirror", False)
        if not isinstance(mirror, bool):
            raise TypeError("mirror")
    except Exception as e:
        raise DataError(path, f"not a box corrector weights file ({e.__class__.__name__})") from None
    check_finite(tensors, path)
    model = BoxNet(cfg)
    load_state(model, tensors, path)
    model.eval()
    return model, {"path": str(path), "sha256": file_sha256(path), "name": state.get("name") or path.stem,
                   "mirror": mirror}


@torch.no_grad()
def mirror_average(out: torch.Tensor, out_mirrored: torch.Tensor) -> torch.Tensor:
    """Raw outputs (B, 6) of the clouds and of their left-right mirrors (z -> -z) merged into one answer.

    A car is left-right symmetric, so its mirror sits in the mirrored change: the turn negated, the cross shift
    negated, the rest the same. The merge averages the turn-round logits, the log length ratios and the shifts (the
    mirror's cross shift negated) and takes the mean direction of the doubled turns (``t`` and the mirror's ``-t``),
    so that two answers near +-90 deg do not average to 0.
    """
    m = out_mirrored
    merged = (out + m * torch.tensor([1.0, -1.0, 1.0, 1.0, -1.0, 1.0], dtype=out.dtype)) / 2
    merged[:, 1] = 0.5 * torch.atan2(torch.sin(2 * out[:, 1]) - torch.sin(2 * m[:, 1]),
                                     torch.cos(2 * out[:, 1]) + torch.cos(2 * m[:, 1]))
    return merged


def predict_box_changes(model: BoxNet, clouds: list[np.ndarray], max_input: int = 512, batch: int = 64,
                        seed: int = 0, mirror: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The box change each canonical cloud (N_i, 3) sits in: ``(dyaw (K,), scale (K,), shift (K, 3), p_flip (K,))``
    (:func:`decode`). Clouds above ``max_input`` points are subsampled by a generator seeded by ``seed`` and the
    cloud's own bytes, so a crop's answer does not depend on the others in the call. An empty cloud gets no
    change. ``mirror``: each answer merged with that of the cloud's left-right mirror (:func:`mirror_average`)."""
    import zlib

    K = len(clouds)
    dyaw, scale, shift, p = np.zeros(K), np.ones(K), np.zeros((K, 3)), np.zeros(K)
    take = [i for i, c in enumerate(clouds) if len(c)]
    for lo in range(0, len(take), batch):
        ids = take[lo:lo + batch]
        sub = []
        for i in ids:
            c = np.asarray(clouds[i], dtype=np.float32)[:, :3]
            if len(c) > max_input:
                rng = np.random.default_rng([seed, zlib.crc32(c.tobytes())])
                c = c[np.sort(rng.choice(len(c), max_input, replace=False))]
            sub.append(c)
        pts, mask = pad_batch(sub)
        out = model(pts, mask)
        if mirror:
            out = mirror_average(out, model(pts * torch.tensor([1.0, 1.0, -1.0]), mask))
        d, s, t, pf = decode(out)
        dyaw[ids], scale[ids], shift[ids], p[ids] = d, s, t, pf
    return dyaw, scale, shift, p



def correct_boxes(model: BoxNet, crops, mirror: bool = False, min_points: int = 0) -> list:
    """Each crop's box moved to where the corrector says its vehicle sits: K pairs (points (N_i, >=3) velodyne
    frame, :class:`kitti_io.boxes.Box`) in, K boxes out (:func:`kitti_io.canonical.box_with_change` of the
    :func:`predict_box_changes` answer for the points in the box's canonical frame). Crops with fewer than
    ``min_points`` points keep their box; ``mirror`` as in :func:`predict_box_changes`."""
    from kitti_io.canonical import box_with_change, to_canonical

    crops = list(crops)
    dyaw, scale, shift, _ = predict_box_changes(model, [to_canonical(p, b) for p, b in crops], mirror=mirror)
    return [b if len(p) < min_points else box_with_change(b, a, s, t)
            for (p, b), a, s, t in zip(crops, dyaw, scale, shift)]
