#!/usr/bin/env bash
# Issue 13: does the training seed move the downstream result? Register the real sample (tracking_0000,
# detected boxes: no labelled box reaches the crop or the completion) with the shipped weights of each
# network and with the seed replicates exported into EXPORT_DIR, then compare every replicate with the
# shipped weights on the same pairs (scripts/drive_mix.py --registration: paired differences with intervals
# over tracks), into results/training/seeds/registration.md:
#
#   bash scripts/seed_downstream.sh EXPORT_DIR vpcnet_seed1_4k vpcnet_seed2_4k pcn_seed1_4k pcn_seed2_4k
#
# Each NAME is EXPORT_DIR/NAME.pt (with its JSON, as scripts/drive_mix.sh and `vpcnet export` write them),
# named `<model>_*` after its network, which is read from the JSON.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN="${VPC_BIN:-.venv/bin}"
KITTI="${VPC_SHARED_DATA:-../shared/data}/kitti"
E="${1:?usage: bash scripts/seed_downstream.sh EXPORT_DIR NAME...}"
shift
[ $# -gt 0 ] || { echo "error: name at least one exported weights file of EXPORT_DIR" >&2; exit 2; }
source scripts/require_clean_tree.sh
OUT=results/training/seeds
T="$OUT/registration_tracking_0000"
models=() shipped=()
for r in "$@"; do
  [ -f "$E/$r.pt" ] && [ -f "$E/$r.json" ] || { echo "error: $E/$r.pt: no such weights file with its JSON" >&2; exit 2; }
  m=$($BIN/python -c 'import json,sys; print(json.load(open(sys.argv[1]))["model"])' "$E/$r.json")
  case "$r" in "${m}_"*) ;; *) echo "error: $E/$r.pt: weights of $m must be named ${m}_*" >&2; exit 2;; esac
  models+=("$m@$E/$r.pt")
  case " ${shipped[*]} " in *" $m "*) ;; *) shipped+=("$m");; esac
done
rm -rf "$T"
for m in "${shipped[@]}" "${models[@]}"; do
  tag=$(basename "${m#*@}" .pt)
  $BIN/harness registration --seq tracking_0000 --kitti-root "$KITTI" --model "$m" --box-source detected \
    --cache "$T/completions" --out "$T/$tag-detected" --quiet --no-figures
done
$BIN/python scripts/drive_mix.py --registration "$T" --out "$OUT"
