"""Has training flattened? Runs of one model and recipe at doubling step counts, compared on the validation
split (issue 13, part 2): results/training/convergence/.

    python scripts/convergence.py RUN [RUN ...] [--out results/training/convergence]

Each RUN is a finished ``vpcnet train`` folder. Its final output (the refined one for VPC-Net) is scored on
the procedural validation split after the precise-BN recalibration that export applies
(``harness.runs.script_support.validation_scores``: 2 partials of each of the 64 validation shapes), never on the test
split. Runs are grouped by model, recipe and batch and ordered by steps; the criterion: **training has
flattened when doubling the steps improves the final validation CD-L1 by less than 2%**. The validation
curves (dense output, every 250 steps) go into curves.png. Scores are kept in final.csv and a re-run scores
only new runs (keyed by the checkpoint's sha256); ``--all-scored`` lists every run final.csv holds beside the
named ones, so a longer run can be judged against a shorter one whose folder is gone.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from kitti_io.atomic import atomic_savefig, atomic_to_csv, atomic_write_text

REPO = Path(__file__).resolve().parents[1]

OUT = REPO / "results" / "training" / "convergence"
FLAT = 0.02  # a doubling of the steps that improves CD-L1 by less than this share: flattened


def score_runs(runs: list[Path], out: Path, all_scored: bool = False):
    """final.csv rows for ``runs`` (scored or read back), as a DataFrame; with ``all_scored``, every row of
    final.csv too, so that a run scored before can be compared after its folder is gone."""
    import pandas as pd

    from harness.runs.script_support import validation_scores
    from kitti_io.provenance import file_sha256
    from vpcnet.schedules import recipe_of
    from vpcnet.train import TrainConfig, load_checkpoint

    path = out / "final.csv"
    done = pd.read_csv(path) if path.is_file() else pd.DataFrame(columns=["checkpoint_sha256"])
    rows = done.to_dict("records")
    for run in runs:
        ckpt = run / "checkpoint.pt"
        sha = file_sha256(ckpt)
        if sha in set(done["checkpoint_sha256"]):
            continue
        state = load_checkpoint(ckpt)
        cfg = TrainConfig.from_dict(json.loads(state["train_config"]))
        print(f"scoring {run} ({cfg.model}, {cfg.steps} steps)", flush=True)
        scores = validation_scores(ckpt, run.name)
        if scores is None:
            raise SystemExit(f"error: {run}: the run has not finished ({int(state['step'])} of {cfg.steps} steps)")
        seconds = float(pd.read_csv(run / "train_log.csv")["seconds"].iloc[-1])
        rows.append({"run": run.name, "model": cfg.model, "recipe": recipe_of(cfg.to_dict()), "batch": cfg.batch,
                     "refiner_input": cfg.refiner_input if cfg.model == "vpcnet" else "", "steps": cfg.steps,
                     **scores, "seconds": round(seconds, 1), "checkpoint_sha256": sha})
        out.mkdir(parents=True, exist_ok=True)
        atomic_to_csv(pd.DataFrame(rows), path)
    keep = {file_sha256(r / "checkpoint.pt") for r in runs}
    return pd.DataFrame([r for r in rows if all_scored or r["checkpoint_sha256"] in keep])


def doubling_table(final):
    """Rows of ``final`` grouped by (model, recipe, batch, refiner input) and ordered by steps, with the CD-L1
    gain over the run with half the steps (``gain``: 1 - cd_l1 / cd_l1 at steps / 2; empty without one) and
    the verdict of the criterion."""
    import pandas as pd

    out = []
    keys = ["model", "recipe", "batch", "refiner_input"]
    for _, g in final.fillna({"refiner_input": ""}).groupby(keys, sort=False):
        by_steps = dict(zip(g["steps"], g["cd_l1"]))
        for r in g.sort_values("steps").to_dict("records"):
            half = by_steps.get(r["steps"] // 2) if r["steps"] % 2 == 0 else None
            gain = None if half is None else 1.0 - r["cd_l1"] / half
            r["gain_over_half"] = None if gain is None else round(gain, 4)
            r["flattened"] = "" if gain is None else ("yes" if gain < FLAT else "no")
            out.append(r)
    return pd.DataFrame(out)


def curves(runs: list[Path], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for run in runs:
        v = pd.read_csv(run / "val_log.csv")
        ax.plot(v["step"], v["val_cd_dense"], marker=".", label=run.name)
    ax.set_xlabel("step")
    ax.set_ylabel("validation CD-L1 x10^3 (dense output)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="finished vpcnet train folders")
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--all-scored", action="store_true",
                    help="also list every run already in OUT/final.csv (its folder need not exist any more); "
                         "the curves show the named runs only")
    args = ap.parse_args(argv)
    runs = [Path(r) for r in args.runs]
    for r in runs:
        if not (r / "checkpoint.pt").is_file():
            print(f"error: {r}: no checkpoint.pt (not a vpcnet train folder)", file=sys.stderr)
            return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    from kitti_io.provenance import provenance, provenance_markdown

    table = doubling_table(score_runs(runs, out, args.all_scored))
    curves(runs, out / "curves.png")
    prov = provenance({"runs": [str(r) for r in runs], "all_scored": args.all_scored,
                       "criterion": f"doubling the steps improves the final validation CD-L1 by less than {FLAT:.0%}",
                       "split": "procedural validation, 64 shapes x 2"})
    cols = ["model", "recipe", "batch", "refiner_input", "steps", "cd_l1", "cd_l2", "emd", "fidelity", "partials",
            "seconds", "gain_over_half", "flattened"]
    md = ["# Has training flattened? (issue 13)", "",
          "Final output of each run on the procedural validation split (64 shapes x 2 partials, LiDAR and depth), "
          "after the precise-BN recalibration of export: CD-L1 and CD-L2 x10^3, EMD x10^2, Fidelity x10^3. "
          f"Criterion: flattened when doubling the steps improves CD-L1 by less than {FLAT:.0%} "
          "(`gain_over_half` = 1 - CD-L1 / CD-L1 of the run with half the steps). `seconds`: training wall time "
          "on this machine's CPU, under whatever else ran beside it (not for comparing speed).", "",
          table[cols].to_markdown(index=False), "", "Validation curves (dense output): curves.png.", "",
          provenance_markdown(prov)]
    atomic_write_text(out / "convergence.md", "\n".join(md) + "\n")
    atomic_write_text(out / "provenance.json", json.dumps(prov, indent=1) + "\n")
    print(table[cols].to_string(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
