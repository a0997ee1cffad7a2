"""How much of a difference between two networks is the training seed? Weights of the same recipe, data and
steps retrained from other seeds, scored on the same partials (issue 13): results/training/seeds/.

    python scripts/seed_spread.py WEIGHTS... [--splits val,test] [--pair vpcnet,pcn]
                                  [--out results/training/seeds]

Every weights file is scored with :func:`vpcnet.evaluate.evaluate_model` (CD-L1, CD-L2 x10^3, EMD x10^2,
Fidelity x10^3) on ``val`` (the procedural validation split, 2 partials of each of its 64 shapes) and
``test`` (the procedural test split, 2 partials of each of its 200 shapes, as ``vpcnet eval`` scores it); the
shipped weights of every network named are added. A file is known by its network and the seed in its JSON
(the shipped weights are seed 0); two files of one network and seed are refused.

table.md: each (split, network, seed), with its ratio to the same network's seed-0 weights (95% interval
over shapes: the spread the data gives, not the seed's), and each network's spread over seeds, (max - min) /
mean. pairs.md: for ``--pair A,B``, the ratio A / B for every pairing of an A seed with a B seed, each with
its interval over shapes; the range over pairings is what a claim "A beats B" has to survive; and A against B
with the seed as the unit (over_seeds.csv: means over seeds, Welch's interval on their difference).
"""
from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

from harness.runs.script_support import METRICS, ratio_cells, write_table_report

REPO = Path(__file__).resolve().parents[1]
SPLITS = ("val", "test")


def train_seed(info: dict) -> int:
    """The training seed in a weights file's JSON (0, the shipped seed, when the JSON does not say)."""
    from vpcnet.evaluate import weights_meta

    return int(((weights_meta(info) or {}).get("train_config") or {}).get("seed", 0))


def spread_rows(per, metrics=METRICS) -> list[dict]:
    """Per (split, model): mean of each metric over seeds and (max - min) / mean over the seeds' means.

    ``per``: per-partial rows with columns split, model, train_seed and the metrics."""
    rows = []
    for (split, model), sub in per.groupby(["split", "model"], sort=False):
        means = sub.groupby("train_seed")[list(metrics)].mean()
        row = {"split": split, "model": model, "seeds": len(means)}
        for m in metrics:
            row[f"{m} mean"] = round(float(means[m].mean()), 3)
            row[f"{m} spread"] = round(float((means[m].max() - means[m].min()) / means[m].mean()), 4)
        rows.append(row)
    return rows


def pairing_rows(per, a: str, b: str, metrics=METRICS) -> list[dict]:
    """Every seed of model ``a`` against every seed of model ``b``, per split: mean(a) / mean(b) over the
    partials both hold, with 95% intervals over shapes (``harness.runs.script_support.ratio_cells``)."""
    rows = []
    for split, sub in per.groupby("split", sort=False):
        seeds_a = sorted(sub.loc[sub["model"] == a, "train_seed"].unique())
        seeds_b = sorted(sub.loc[sub["model"] == b, "train_seed"].unique())
        for sa, sb in itertools.product(seeds_a, seeds_b):
            mine = sub[(sub["model"] == a) & (sub["train_seed"] == sa)].set_index(["seed", "partial"])
            ref = sub[(sub["model"] == b) & (sub["train_seed"] == sb)].set_index(["seed", "partial"])
            rows.append({"split": split, f"{a} seed": int(sa), f"{b} seed": int(sb),
                         **ratio_cells(mine, ref, metrics, f"{a} / {b}")})
    return rows


def over_seed_rows(per, a: str, b: str, metrics=METRICS, level: float = 0.95) -> list[dict]:
    """Model ``a`` against model ``b`` with the seed as the unit, per split and metric: the mean over each
    network's seeds (each seed's mean over its partials), their ratio, and Welch's ``level`` interval on the
    difference of the two means over seeds (``scipy.stats.ttest_ind(equal_var=False)``; NaN where a network
    has fewer than two seeds). This interval is the one that holds the training seed; with two or three seeds a
    side it is wide."""
    from scipy import stats

    rows = []
    for split, sub in per.groupby("split", sort=False):
        means = {m: sub[sub["model"] == m].groupby("train_seed")[list(metrics)].mean() for m in (a, b)}
        for metric in metrics:
            va, vb = means[a][metric].to_numpy(float), means[b][metric].to_numpy(float)
            row = {"split": split, "metric": metric, f"{a} seeds": len(va), f"{b} seeds": len(vb),
                   f"{a} mean": round(float(va.mean()), 3), f"{b} mean": round(float(vb.mean()), 3),
                   f"{a} / {b}": round(float(va.mean() / vb.mean()), 3)}
            lo = hi = float("nan")
            if len(va) >= 2 and len(vb) >= 2:
                ci = stats.ttest_ind(va, vb, equal_var=False).confidence_interval(level)
                lo, hi = float(ci.low), float(ci.high)
            row[f"{a} - {b} [{level:.0%} over seeds]"] = (
                f"{va.mean() - vb.mean():.3f} [{lo:.3f}, {hi:.3f}]")
            rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("weights", nargs="+", help="weights files (.pt with their JSON)")
    ap.add_argument("--splits", default="val,test")
    ap.add_argument("--pair", default="vpcnet,pcn", help="A,B: every seed of A against every seed of B")
    ap.add_argument("--out", default=str(REPO / "results/training/seeds"))
    args = ap.parse_args(argv)
    splits = [s for s in args.splits.split(",") if s]
    pair = args.pair.split(",")
    if not splits or set(splits) - set(SPLITS) or len(pair) != 2:
        print(f"error: --splits takes {', '.join(SPLITS)}; --pair takes two network names A,B", file=sys.stderr)
        return 2

    import pandas as pd
    import torch

    from kitti_io.atomic import atomic_to_csv, atomic_write_text
    from kitti_io.errors import DataError
    from kitti_io.provenance import provenance, provenance_markdown
    from vpcnet.data import DataConfig, load_split
    from vpcnet.evaluate import evaluate_model, pick_partials, weights_meta
    from vpcnet.weights import load_model, shipped_path
    from vpcnet.zoo import name_of

    torch.set_num_threads(1)
    models: dict[tuple[str, int], tuple] = {}
    try:
        paths = [Path(p) for p in args.weights]
        for p in paths:
            model, info = load_model(p)
            name, seed = name_of(model.config), train_seed(info)
            if (name, seed) in models:
                print(f"error: {p}: a second weights file of {name} with seed {seed} "
                      f"(the first: {models[name, seed][2]})", file=sys.stderr)
                return 2
            models[name, seed] = (model, info, p)
        for name in sorted({n for n, _ in models} | set(pair)):
            sp = shipped_path(name, "cpu")
            if not any(q.resolve() == sp.resolve() for *_, q in models.values()):
                model, info = load_model(sp)
                seed = train_seed(info)
                if (name, seed) in models:
                    print(f"error: {models[name, seed][2]}: seed {seed} of {name}, as the shipped weights",
                          file=sys.stderr)
                    return 2
                models[name, seed] = (model, info, sp)
    except (DataError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2

    per = []
    for split_name in splits:
        split = load_split(DataConfig(), split_name)
        idx = pick_partials(split, len(split.gt), 2)
        for (name, seed), (model, _, _) in sorted(models.items()):
            df = evaluate_model(model, name, split, idx, progress=False).assign(split=split_name, train_seed=seed)
            per.append(df)
            print(split_name, name, seed, {m: round(float(df[m].mean()), 3) for m in METRICS}, flush=True)
    per = pd.concat(per, ignore_index=True)

    rows = []
    for split_name in splits:
        sub = per[per["split"] == split_name]
        for (name, seed), (_, info, p) in sorted(models.items()):
            mine = sub[(sub["model"] == name) & (sub["train_seed"] == seed)].set_index(["seed", "partial"])
            meta = weights_meta(info) or {}
            row = {"split": split_name, "model": name, "seed": seed, "steps": meta.get("steps"), "file": p.name,
                   "partials": len(mine), **{m: round(float(mine[m].mean()), 3) for m in METRICS}}
            if seed != 0 and (name, 0) in models:
                ref = sub[(sub["model"] == name) & (sub["train_seed"] == 0)].set_index(["seed", "partial"])
                row.update(ratio_cells(mine, ref, METRICS, "/ seed 0"))
            rows.append(row)
    table = pd.DataFrame(rows)
    spread = pd.DataFrame(spread_rows(per))
    pairs = pd.DataFrame(pairing_rows(per, *pair))
    over = pd.DataFrame(over_seed_rows(per, *pair))
    prov = provenance({"weights": {f"{n} seed {s}": {"path": str(p), "sha256": info["sha256"]}
                                   for (n, s), (_, info, p) in sorted(models.items())},
                       "splits": splits, "pair": pair})
    head = ["# Seed spread: the same recipe, data and steps from other training seeds (issue 13)", "",
            "Each network's weights retrained with `vpcnet train --seed K` (everything else as shipped; the "
            "shipped weights are seed 0), scored on the same partials: `val`, the procedural validation split, "
            "`test`, the procedural test split, 2 partials per shape. CD-L1 and CD-L2 x10^3, EMD x10^2, Fidelity "
            "x10^3. The ratio to seed 0 has a 95% interval over shapes: it says what the data's sampling gives, "
            "not what the seed gives; the seed's own spread is the second table.", "",
            "## Spread over seeds, (max - min) / mean of the seeds' means", "",
            spread.to_markdown(index=False), "", "## Each seed", ""]
    write_table_report(Path(args.out), table, per, "per_partial.csv", head, prov)
    md = [f"# {pair[0]} / {pair[1]} at every pairing of their seeds", "",
          f"Ratio of means over the same partials with a 95% interval over shapes, for every seed of {pair[0]} "
          f"against every seed of {pair[1]}; the range over the pairings is what a claim that one beats the "
          "other has to survive (scripts/seed_spread.py, the per-partial rows in per_partial.csv).", "",
          pairs.to_markdown(index=False), "",
          "## With the seed as the unit", "",
          "The mean over each network's seeds (each seed's mean over the same partials), their ratio, and "
          "Welch's 95% interval on the difference of the two means over seeds: the interval that holds the "
          "training seed, where the intervals above hold only the choice of shapes.", "",
          over.to_markdown(index=False), "", provenance_markdown(prov)]
    atomic_write_text(Path(args.out) / "pairs.md", "\n".join(md) + "\n")
    atomic_to_csv(pairs, Path(args.out) / "pairs.csv")
    atomic_to_csv(over, Path(args.out) / "over_seeds.csv")
    print(pairs.to_string(index=False))
    print(over.to_string(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
