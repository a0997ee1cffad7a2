"""What the training-experiment scripts of scripts/ share (issue 13; issue 32 step 9): the scores, ratio cells
and report files of scripts/refiner_merge.py, oracle_merge.py, drive_mix.py and seed_spread.py, and the
validation scores of a finished run that scripts/recipe_sweep.py and convergence.py compare.

A library module, installed with the package, so that each script imports it as it imports any harness module
(``python scripts/X.py`` needs no ``sys.path`` edit) and no script imports another.
"""
from __future__ import annotations

import json
from pathlib import Path

__all__ = ["METRICS", "ratio_cells", "write_table_report", "validation_scores"]

METRICS = ("cd_l1", "cd_l2", "emd", "fidelity")  # the columns of vpcnet.evaluate.evaluate_model's per-partial rows


def ratio_cells(mine, ref, metrics, suffix: str) -> dict:
    """``"{m} {suffix}"`` -> "ratio [lo, hi]" of mean(mine[m]) / mean(ref[m]) over the partials both hold (frames
    indexed by (seed, partial)), 95% intervals over shapes (:func:`harness.metrics.stats.ratio_of_means_ci`)."""
    from harness.metrics.stats import ratio_of_means_ci

    both = mine.join(ref, suffixes=("", "_ref"), how="inner")
    cells = {}
    for m in metrics:
        iv = ratio_of_means_ci(both[m], both[f"{m}_ref"], both.index.get_level_values("seed"))
        cells[f"{m} {suffix}"] = f"{iv.estimate:.3f} [{iv.lo:.3f}, {iv.hi:.3f}]"
    return cells


def write_table_report(out: Path, table, per, per_name: str, head: list[str], prov: dict) -> None:
    """table.csv, ``per_name`` (the per-partial rows), table.md (``head``, the table, the provenance) and
    provenance.json into ``out``, each written atomically; the table printed."""
    from kitti_io.atomic import atomic_to_csv, atomic_write_text
    from kitti_io.provenance import provenance_markdown

    out.mkdir(parents=True, exist_ok=True)
    atomic_to_csv(table, out / "table.csv")
    atomic_to_csv(per, out / per_name)
    md = [*head, "", table.to_markdown(index=False), "", provenance_markdown(prov)]
    atomic_write_text(out / "table.md", "\n".join(md) + "\n")
    atomic_write_text(out / "provenance.json", json.dumps(prov, indent=1) + "\n")
    print(table.to_string(index=False))


def validation_scores(ckpt: Path, name: str, bn_batches: int = 200) -> dict | None:
    """Mean CD-L1, CD-L2, EMD, Fidelity and the partial count of a finished run's final output on its
    validation split (2 partials of each of 64 shapes, after the precise-BN recalibration of ``bn_batches``
    training batches, seed 777, that export applies), or None while the run is unfinished."""
    import torch

    from vpcnet.data import load_split
    from vpcnet.evaluate import evaluate_model, pick_partials
    from vpcnet.train import TrainConfig, load_checkpoint, recalibrate_batchnorm
    from vpcnet.weights import load_model

    state = load_checkpoint(ckpt)
    cfg = TrainConfig.from_dict(json.loads(state["train_config"]))
    if int(state["step"]) < cfg.steps:
        return None
    torch.manual_seed(0)
    model, _ = load_model(ckpt)
    recalibrate_batchnorm(model, load_split(cfg.data, "train"), cfg, bn_batches, seed=777)
    val = load_split(cfg.data, "val")
    per = evaluate_model(model, name, val, pick_partials(val, 64, 2))
    return {**{k: round(float(per[k].mean()), 4) for k in METRICS}, "partials": len(per)}
