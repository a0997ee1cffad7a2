"""The short-budget recipe comparison of results/training/recipe/ (issue 13, part 1): a learning-rate range
test, then short VPC-Net runs on the procedural training split that each change one thing of the paper's
recipe, compared on the validation split at equal steps and at equal wall time.

    python scripts/recipe_sweep.py [--steps 800] [--only A,B] [--runs runs/recipe] [--threads 1]
    python scripts/recipe_sweep.py --report        # the table and curves from the runs done so far
    python scripts/recipe_sweep.py --report --final   # and the final output of each run on the val split

Each variant trains with `vpcnet.train.train` in RUNS/<name> (a re-run continues), so the runs are the same
as ``vpcnet train`` with the options in the table. Run several workers with disjoint ``--only`` lists to use
several cores; the seconds column then reflects that load (stated in the report).

The range test (``lr_range``): Adam from 1e-6 to 1e-1, the rate multiplied by a constant each step over
``--range-steps`` steps, alpha 1; the smoothed loss by lr shows where training is fastest and where it
diverges. Not a `train` run (its lr schedule is exponential); RUNS/lr_range.csv.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from harness.runs.script_support import validation_scores
from kitti_io.atomic import atomic_open, atomic_savefig, atomic_to_csv

REPO = Path(__file__).resolve().parents[1]

OUT = REPO / "results" / "training" / "recipe"


def variants(steps: int) -> dict[str, dict]:
    """name -> TrainConfig overrides of the paper's recipe; each changes one thing (batch: at equal samples)."""
    warm = max(1, steps // 20)
    return {
        "paper": {},
        "alpha_fast": {"alpha": "fast"},
        "cosine_1e-4": {"schedule": "cosine", "warmup": warm},
        "cosine_3e-4": {"schedule": "cosine", "warmup": warm, "lr": 3e-4},
        "cosine_1e-3": {"schedule": "cosine", "warmup": warm, "lr": 1e-3},
        "ema_0.995": {"ema": 0.995},
        "batch_16": {"batch": 16, "steps": steps // 2},
        "batch_4": {"batch": 4, "steps": steps * 2},
        "cosine_2e-3": {"schedule": "cosine", "warmup": warm, "lr": 2e-3},
        "cosine_1e-3_alpha_fast": {"schedule": "cosine", "warmup": warm, "lr": 1e-3, "alpha": "fast"},
        "refiner_thin": {"refiner_input": "thin"},
        "refiner_dense": {"refiner_input": "dense"},
    }


def base_config(steps: int, threads: int, model: str):
    from vpcnet.train import TrainConfig

    return TrainConfig(model=model, preset="cpu", steps=steps, val_every=max(1, steps // 8),
                       ckpt_every=max(1, steps // 8),
                       threads=threads)


def lr_range(cfg, out: Path, n: int, lo: float = 1e-6, hi: float = 1e-1) -> Path:
    """The range test: one row per step (step, lr, loss) in ``out``; resumable only from the start."""
    import torch

    from vpcnet.data import load_split
    from vpcnet.train import sample_batch
    from vpcnet.zoo import build_model

    if out.is_file():
        return out
    torch.set_num_threads(cfg.threads or torch.get_num_threads())
    torch.manual_seed(cfg.seed)
    mcfg = cfg.model_config()
    model = build_model(mcfg)
    opt = torch.optim.Adam(model.parameters(), lr=lo)
    split = load_split(cfg.data, "train")
    rows = []
    model.train()
    for step in range(n):
        lr = lo * (hi / lo) ** (step / max(1, n - 1))
        for g in opt.param_groups:
            g["lr"] = lr
        rng = np.random.default_rng([cfg.seed, step, 0])
        pts, mask, gt, gtc = sample_batch(split, rng.integers(0, len(split), cfg.batch), mcfg.num_output,
                                          mcfg.num_coarse, rng, cfg.max_input)
        loss = model.loss(model(pts, mask), gt, gtc, weight=1.0, emd=cfg.emd)["total"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        rows.append({"step": step + 1, "lr": lr, "loss": float(loss.detach())})
        if not np.isfinite(rows[-1]["loss"]) or rows[-1]["loss"] > 20 * rows[0]["loss"]:
            break
    with atomic_open(out, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["step", "lr", "loss"])
        w.writeheader()
        w.writerows(rows)
    return out


def run_variant(name: str, overrides: dict, cfg, runs: Path) -> Path:
    from vpcnet.train import train

    c = replace(cfg, **overrides)
    if "steps" in overrides:
        c = replace(c, val_every=max(1, c.steps // 8), ckpt_every=max(1, c.steps // 8))
    print(f"[{time.strftime('%H:%M:%S')}] {name}: {json.dumps(overrides)}", flush=True)
    return train(c, runs / name, progress=False,
                 command=f"python scripts/recipe_sweep.py --only {name} (vpcnet train {options_of(overrides)})")


def options_of(overrides: dict) -> str:
    return " ".join(f"--{k.replace('_', '-')} {v}" for k, v in overrides.items()) or "--recipe paper"


def final_metrics(runs: Path, steps: int, bn_batches: int = 200) -> Path:
    """The final output of every finished run on the validation split, as `vpcnet eval` scores the test split:
    CD-L1, CD-L2 (x10^3), EMD (x10^2) and Fidelity (x10^3) of the refined output (the dense one for networks
    without a refiner) on 2 partials (LiDAR, depth) of each of the 64 validation shapes, after the precise-BN
    recalibration that export applies (`bn_batches` training batches, seed 777;
    :func:`harness.runs.script_support.validation_scores`). The validation curve of
    `vpcnet train` scores only the dense output, before the refiner, so the refiner variants are compared
    here. RUNS/final.csv, one row per run, continued on a re-run."""
    import pandas as pd

    out = runs / "final.csv"
    done = pd.read_csv(out) if out.is_file() else pd.DataFrame(columns=["variant"])
    rows = done.to_dict("records")
    for name, ov in variants(steps).items():
        ckpt = runs / name / "checkpoint.pt"
        if name in set(done["variant"]) or not ckpt.is_file():
            continue
        scores = validation_scores(ckpt, name, bn_batches)
        if scores is None:
            continue
        rows.append({"variant": name, **scores})
        atomic_to_csv(pd.DataFrame(rows), out)
    return out


def report(runs: Path, steps: int, argv: list[str]) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    from kitti_io.provenance import write_report

    OUT.mkdir(parents=True, exist_ok=True)
    rows, fig, ax = [], *plt.subplots(1, 3, figsize=(15, 4.5))
    for name, ov in variants(steps).items():
        run = runs / name
        if not (run / "val_log.csv").is_file():
            continue
        va, tr = pd.read_csv(run / "val_log.csv"), pd.read_csv(run / "train_log.csv")
        sec = tr.set_index("step")["seconds"]
        va["seconds"] = [sec.get(s, np.nan) for s in va["step"]]
        va["samples"] = va["step"] * ov.get("batch", 8)
        atomic_to_csv(va, OUT / f"val_{name}.csv")
        last = va.iloc[-1]
        rows.append({"variant": name, "options": options_of(ov), "steps": int(last["step"]),
                     "samples": int(last["samples"]), "seconds": round(float(last["seconds"]), 1),
                     "s_per_step": round(float(last["seconds"]) / float(last["step"]), 3),
                     "val_cd_l1_x1e3": round(float(last["val_cd_dense"]), 3),
                     "val_emd_coarse_x1e2": round(float(last["val_emd_coarse"]), 3),
                     "best_val_cd_l1_x1e3": round(float(va["val_cd_dense"].min()), 3)})
        ax[0].plot(va["step"], va["val_cd_dense"], "o-", ms=3, label=name)
        ax[1].plot(va["samples"], va["val_cd_dense"], "o-", ms=3, label=name)
        ax[2].plot(va["seconds"], va["val_cd_dense"], "o-", ms=3, label=name)
    for a, x in zip(ax, ("step", "training samples", "training seconds (this sweep's load)")):
        a.set_xlabel(x); a.set_ylabel("val CD-L1 dense x10^3"); a.grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    fig.tight_layout(); atomic_savefig(fig, OUT / "curves.png", dpi=90); plt.close(fig)
    table = pd.DataFrame(rows)
    atomic_to_csv(table, OUT / "table.csv")
    lines = ["# Short-budget recipe comparison (VPC-Net, cpu preset, procedural validation split)", "",
             f"Each variant changes one thing of the paper's recipe; {steps} steps of batch 8 unless stated "
             "(batch variants: equal training samples). Validation: CD-L1 (x10^3) of the dense output and EMD "
             "(x10^2) of the coarse one on the fixed 128-partial validation subset of `vpcnet train`.", ""]
    if len(table):
        lines += [table.to_markdown(index=False), ""]
    if (runs / "final.csv").is_file():
        fin = pd.read_csv(runs / "final.csv")
        atomic_to_csv(fin, OUT / "final.csv")
        lines += ["Final output on the validation split (refined output; `vpcnet eval`'s metrics on 128 validation "
                  "partials after precise BN; CD x10^3, EMD x10^2, Fidelity x10^3):", "",
                  fin.to_markdown(index=False), ""]
    if (runs / "lr_range.csv").is_file():
        lr = pd.read_csv(runs / "lr_range.csv")
        lr["smooth"] = lr["loss"].ewm(alpha=0.05).mean()
        atomic_to_csv(lr, OUT / "lr_range.csv")
        best = lr.loc[lr["smooth"].idxmin()]
        lines += [f"Range test: smoothed loss lowest at lr {best['lr']:.2e} (step {int(best['step'])} of "
                  f"{len(lr)}); the usual pick is a tenth of it.", ""]
        f2, a2 = plt.subplots(figsize=(6, 4))
        a2.semilogx(lr["lr"], lr["smooth"]); a2.set_xlabel("lr"); a2.set_ylabel("train loss (EWM 0.05)")
        a2.grid(alpha=0.3); f2.tight_layout(); atomic_savefig(f2, OUT / "lr_range.png", dpi=90); plt.close(f2)
    write_report(OUT / "README.md", lines, {"steps": steps, "runs": str(runs)}, argv)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=800)
    ap.add_argument("--range-steps", type=int, default=300)
    ap.add_argument("--model", default="vpcnet")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--runs", default=str(REPO / "runs" / "recipe"))
    ap.add_argument("--only", default=None, help="comma-separated variants (and lr_range) to train")
    ap.add_argument("--report", action="store_true", help="only write the report from the runs there")
    ap.add_argument("--final", action="store_true",
                    help="also score the final output of every finished run on the validation split (final.csv)")
    args = ap.parse_args(argv)
    runs = Path(args.runs)
    runs.mkdir(parents=True, exist_ok=True)
    cfg = base_config(args.steps, args.threads, args.model)
    if not args.report:
        names = args.only.split(",") if args.only else ["lr_range", *variants(args.steps)]
        for name in names:
            if name == "lr_range":
                lr_range(cfg, runs / "lr_range.csv", args.range_steps)
            else:
                run_variant(name, variants(args.steps)[name], cfg, runs)
    if args.final:
        final_metrics(runs, args.steps)
    report(runs, args.steps, sys.argv if argv is None else argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
