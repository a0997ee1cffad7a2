"""Do crops of simulated drives in the training mix help? Weights trained with and without them, scored on
the same partials (issue 13, part 3): results/training/drive_mix/.

    python scripts/drive_mix.py WEIGHTS... [--splits val,drives,test] [--val-drives 2] [--per-track 8]
                                [--out results/training/drive_mix]
    python scripts/drive_mix.py --registration DIR [--out ...]   # only the downstream comparison

Each weights file is scored on
  * ``val``: the procedural validation split, 2 partials (LiDAR, depth) of each of its 64 shapes;
  * ``drives``: crops of the validation drives (``DataConfig.sim_val_drives``; seeds 1,500,000+k, trained on by
    no run), up to ``--per-track`` crops of each vehicle track evenly spaced along it, scored against the
    vehicle's true shape; the crops a network will see on a street (occlusion, parked rows, every range);
  * ``test``: the procedural test split as ``vpcnet eval`` scores it (reporting only: no choice is made on it).
CD-L1, CD-L2 (x10^3), EMD (x10^2), Fidelity (x10^3) as :mod:`vpcnet.evaluate` computes them. Each file is
compared with the shipped weights of its network (``vpcnet/weights/<model>_cpu.pt``, listed or not): the ratio
of means with a 95% interval over shapes (a drive track is one shape; :func:`harness.metrics.stats.ratio_of_means_ci`).

``--registration DIR``: DIR holds ``harness registration`` runs named ``<model>-<boxes>`` (shipped) and
``<model>_<anything>-<boxes>`` (other weights of that model, ``--model NAME@WEIGHTS``: trained with drives, or a
seed replicate of the shipped recipe, whose difference is the spread retraining alone gives); each new run's completed
errors against the shipped run's on the same pairs (:func:`harness.metrics.registration_stats.compare_completed`: paired
differences with intervals over tracks), beside the still baseline (no registration), into registration.md.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from harness.runs.script_support import METRICS, ratio_cells, write_table_report

REPO = Path(__file__).resolve().parents[1]
SPLITS = ("val", "drives", "test")


def label_of(info: dict, path: Path) -> str:
    """How a weights file is named in the tables: its network, and the file when it is not the shipped one."""
    from vpcnet.weights import shipped_path
    from vpcnet.zoo import config_from_dict, name_of

    model = name_of(config_from_dict(info["model_config"]))
    try:
        shipped = path.resolve() == shipped_path(model, "cpu").resolve()
    except Exception:  # an unknown model name: never the shipped file
        shipped = False
    return f"{model} (shipped)" if shipped else f"{model} ({path.stem})"


def base_model(stem: str) -> str | None:
    """The network a run of other weights belongs to: ``pcn_seed1_4k`` -> ``pcn``, ``stn_pfe_drives_4k`` ->
    ``stn_pfe`` (the longest network name followed by ``_``); None for a shipped network's own name."""
    from vpcnet.zoo import model_names

    hits = [m for m in model_names if stem.startswith(m + "_")]
    return max(hits, key=len) if hits and stem not in model_names else None


def registration_report(folder: Path, out: Path) -> int:
    """registration.md / registration.json of ``--registration`` (module docstring)."""
    import pandas as pd

    from harness.protocols.compare import compare_completed
    from kitti_io.atomic import atomic_write_text
    from kitti_io.provenance import provenance, provenance_markdown

    def ci(d: dict, nd: int = 3) -> str:
        return f"{d['estimate']:+.{nd}f} [{d['lo']:+.{nd}f}, {d['hi']:+.{nd}f}]"

    runs = {p.name: p for p in sorted(folder.iterdir()) if (p / "pairs.csv").is_file()}
    rows, detail = [], {}
    for name, p in runs.items():
        stem, _, boxes = name.rpartition("-")
        model = base_model(stem)
        if model is None or f"{model}-{boxes}" not in runs:
            continue
        new, ref = pd.read_csv(p / "pairs.csv"), pd.read_csv(runs[f"{model}-{boxes}"] / "pairs.csv")
        res = compare_completed(new, ref)
        detail[name] = res
        rows.append({"run": name, "against": f"{model}-{boxes}", "pairs": res["pairs"], "tracks": res["tracks"],
                     "still E_R mean": round(float(ref["rot_err_still"].mean()), 3),
                     "shipped E_R mean": round(float(ref["rot_err_complete"].mean()), 3),
                     "new E_R mean": round(float(new["rot_err_complete"].mean()), 3),
                     "E_R mean difference [95% CI]": ci(res["rot_err"]["mean"]),
                     "E_R median difference": ci(res["rot_err"]["median"]),
                     "E_T mean difference (m)": ci(res["trans_err"]["mean"])})
    if not rows:
        print(f"error: {folder}: no <model>_*-<boxes> run beside a <model>-<boxes> run", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    prov = provenance({"folder": str(folder), "runs": sorted(runs)})
    md = ["# Downstream: registration with other weights of a network against the shipped ones", "",
          "Completed protocol (partial crop against completed crop of the adjacent frame), each new network's "
          "errors minus the shipped network's on the same pairs, 95% intervals over tracks "
          "(harness.metrics.registration_stats.compare_completed); `still` is no registration at all (identity "
          "rotation). Rotation "
          "errors in degrees.", "", pd.DataFrame(rows).to_markdown(index=False), "", provenance_markdown(prov)]
    atomic_write_text(out / "registration.md", "\n".join(md) + "\n")
    atomic_write_text(out / "registration.json",
                      json.dumps({"comparisons": detail, "provenance": prov}, indent=1) + "\n")
    print(pd.DataFrame(rows).to_string(index=False))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("weights", nargs="*", help="weights files (.pt with their JSON)")
    ap.add_argument("--registration", default=None, help="folder of registration runs to compare (see above)")
    ap.add_argument("--splits", default="val,drives,test")
    ap.add_argument("--val-drives", type=int, default=2)
    ap.add_argument("--per-track", type=int, default=8)
    ap.add_argument("--out", default=str(REPO / "results/training/drive_mix"))
    ap.add_argument("--heading", default=None,
                    help="the report's first paragraph, for weights that differ from the shipped ones in something "
                         "other than drive crops (default: the drive-mix text)")
    args = ap.parse_args(argv)
    if args.registration:
        return registration_report(Path(args.registration), Path(args.out))
    if not args.weights:
        print("error: give weights files, or --registration DIR", file=sys.stderr)
        return 2
    splits = [s for s in args.splits.split(",") if s]
    if not splits or set(splits) - set(SPLITS) or args.val_drives < 1 or args.per_track < 1:
        print(f"error: --splits takes {', '.join(SPLITS)}; --val-drives and --per-track must be >= 1", file=sys.stderr)
        return 2

    import pandas as pd
    import torch

    from kitti_io.errors import DataError
    from kitti_io.provenance import provenance
    from vpcnet.data import DataConfig, load_split
    from vpcnet.evaluate import evaluate_model, pick_drive_crops, pick_partials, weights_meta
    from vpcnet.weights import load_model, shipped_path

    torch.set_num_threads(1)
    paths = [Path(p) for p in args.weights]
    models = {}
    try:
        for p in paths:
            model, info = load_model(p)
            models[label_of(info, p)] = (model, info, p)
        for lab, (_, info, _) in list(models.items()):
            base = lab.rsplit(" (", 1)[0]
            if f"{base} (shipped)" not in models:
                sp = shipped_path(base, "cpu")
                model, sinfo = load_model(sp)
                models[f"{base} (shipped)"] = (model, sinfo, sp)
    except DataError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2

    per = []
    for split_name in splits:
        if split_name == "drives":
            split = load_split(replace(DataConfig(), sim_val_drives=args.val_drives), "val")
            idx = pick_drive_crops(split, args.per_track)
        else:
            split = load_split(DataConfig(), split_name)
            idx = pick_partials(split, len(split.gt), 2)
        for lab, (model, _, _) in models.items():
            df = evaluate_model(model, lab, split, idx, progress=False).assign(split=split_name)
            per.append(df)
            print(split_name, lab, {m: round(float(df[m].mean()), 3) for m in METRICS}, flush=True)
    per = pd.concat(per, ignore_index=True)

    rows = []
    for split_name in splits:
        sub = per[per["split"] == split_name]
        for lab, (_, info, p) in models.items():
            mine = sub[sub["model"] == lab].set_index(["seed", "partial"])
            meta = weights_meta(info) or {}
            data = (meta.get("train_config") or {}).get("data") or {}
            row = {"split": split_name, "weights": lab, "steps": meta.get("steps"),
                   "seed": (meta.get("train_config") or {}).get("seed"), "sim_drives": data.get("sim_drives", 0),
                   "partials": len(mine), "shapes": mine.index.get_level_values("seed").nunique(),
                   **{m: round(float(mine[m].mean()), 3) for m in METRICS}}
            base = f"{lab.rsplit(' (', 1)[0]} (shipped)"
            if lab != base:
                row.update(ratio_cells(mine, sub[sub["model"] == base].set_index(["seed", "partial"]), METRICS,
                                       "/ shipped"))
            rows.append(row)
    table = pd.DataFrame(rows)
    prov = provenance({"weights": {lab: {"path": str(p), "sha256": info["sha256"]}
                                   for lab, (_, info, p) in models.items()},
                       "splits": splits, "val_drives": args.val_drives, "per_track": args.per_track})
    scored = ("`val`, the procedural validation split (2 partials per shape); `drives`, crops of the validation "
              f"drives (seeds 1,500,000+k, up to {args.per_track} per vehicle track) against each vehicle's true "
              "shape; `test`, the procedural test split (reporting only). CD-L1 and CD-L2 x10^3, EMD x10^2, Fidelity "
              "x10^3; each file's ratio to the shipped weights of its network, with 95% intervals over shapes (a drive "
              "track is one shape).")
    if args.heading:
        md = ["# Other weights of a network against the shipped ones (issue 13)", "",
              f"{args.heading} Scored on the same partials: {scored}"]
    else:
        md = ["# Crops of simulated drives in the training mix (issue 13, part 3)", "",
              "Each network trained with and without the crops of simulated drives (`vpcnet train --sim-drives N`, "
              f"seeds 1,000,000+k) at equal steps and batch, scored on the same partials: {scored} A row with "
              "`sim_drives` 0 and another `seed` is the shipped recipe and data retrained from another seed: its "
              "ratio is the spread retraining alone gives, against which a drive-mix ratio is read."]
    write_table_report(Path(args.out), table, per, "per_partial.csv", md, prov)
    return 0


if __name__ == "__main__":
    sys.exit(main())
