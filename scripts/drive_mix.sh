#!/usr/bin/env bash
# Issue 13, part 3: do crops of simulated drives in the training mix help? From two finished runs trained with
# `--sim-drives N` (same steps, batch and seed as the shipped VPC-Net and PCN), and seed replicates of the shipped
# recipe (the spread retraining alone gives), make results/training/drive_mix/:
#
#   bash scripts/drive_mix.sh RUNS_DIR      # RUNS_DIR/vpcnet_drives_4k and RUNS_DIR/pcn_drives_4k, finished
#   bash scripts/drive_mix.sh RUNS_DIR vpcnet_drives_4k pcn_drives_4k pcn_seed1_4k   # the runs to score
#
# Each run's network is read from its run.json; a run's name must start with it (`harness shape` and
# drive_mix.py --registration pair `<model>_*` with the shipped `<model>`).
# 1. export each run as the shipped weights were exported (VPC-Net with --merge fps), into RUNS_DIR/export;
# 2. scripts/drive_mix.py: procedural validation split, crops of the validation drives, test split, each
#    against the shipped weights of its network;
# 3. the real sample, tracking_0000: harness shape in labelled boxes (hidden-surface recall, the same box for
#    every model, so differences are shape) and harness registration with detected boxes (no labelled box
#    reaches the crop or the completion), each new network beside the shipped one.
# The training runs' records (run.json, logs, curves) and the exported weights with their JSON are copied beside the tables.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN="${VPC_BIN:-.venv/bin}"
KITTI="${VPC_SHARED_DATA:-../shared/data}/kitti"
RUNS="${1:?usage: bash scripts/drive_mix.sh RUNS_DIR}"
OUT="${OUT:-results/training/drive_mix}"  # OUT=results/training/X and HEADING="..." for other comparisons
source scripts/require_clean_tree.sh
shift
NAMES=("$@"); [ ${#NAMES[@]} -gt 0 ] || NAMES=(vpcnet_drives_4k pcn_drives_4k)
E="$RUNS/export"
mkdir -p "$E" "$OUT"
weights=() shape_models=() reg_models=() shipped=()
for r in "${NAMES[@]}"; do
  [ -f "$RUNS/$r/checkpoint.pt" ] || { echo "error: $RUNS/$r: no checkpoint.pt (not a finished training run)" >&2; exit 2; }
  m=$($BIN/python -c 'import json,sys; print(json.load(open(sys.argv[1]))["config"]["model"])' "$RUNS/$r/run.json")
  case "$r" in "${m}_"*) ;; *) echo "error: $RUNS/$r: a run of $m must be named ${m}_*" >&2; exit 2;; esac
  merge=(); [ "$m" = vpcnet ] && merge=(--merge fps)  # as the shipped VPC-Net is exported
  $BIN/vpcnet export "$RUNS/$r/checkpoint.pt" "$E/$r.pt" "${merge[@]}"
  mkdir -p "$OUT/$r"
  cp "$RUNS/$r/run.json" "$RUNS/$r/train_log.csv" "$RUNS/$r/val_log.csv" "$OUT/$r/"
  [ -f "$RUNS/$r/learning_curve.png" ] && cp "$RUNS/$r/learning_curve.png" "$OUT/$r/"
  cp "$E/$r.json" "$OUT/$r/weights.json"; cp "$E/$r.pt" "$OUT/$r/weights.pt"  # usable as --model NAME@weights.pt
  weights+=("$E/$r.pt") shape_models+=("$m@$E/$r.pt") reg_models+=("$m@$E/$r.pt")
  case " ${shipped[*]} " in *" $m "*) ;; *) shipped+=("$m");; esac
done
shape_models=("${shipped[@]}" "${shape_models[@]}") reg_models=("${shipped[@]}" "${reg_models[@]}")
$BIN/python scripts/drive_mix.py "${weights[@]}" --out "$OUT" ${HEADING:+--heading "$HEADING"}
rm -rf "$OUT/shape_tracking_0000" "$OUT/registration_tracking_0000"
list=$(IFS=,; echo "${shape_models[*]},template")
$BIN/harness shape --seq tracking_0000 --kitti-root "$KITTI" --quiet --no-mmd --model "$list" --out "$OUT/shape_tracking_0000"
for m in "${reg_models[@]}"; do
  tag=$(basename "${m#*@}" .pt)
  $BIN/harness registration --seq tracking_0000 --kitti-root "$KITTI" --model "$m" --box-source detected \
    --cache "$OUT/registration_tracking_0000/completions" --out "$OUT/registration_tracking_0000/$tag-detected" \
    --quiet --no-figures
done
$BIN/python scripts/drive_mix.py --registration "$OUT/registration_tracking_0000" --out "$OUT"
