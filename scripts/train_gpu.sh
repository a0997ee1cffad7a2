#!/usr/bin/env bash
# Train the paper preset of VPC-Net and PCN on one CUDA GPU within a wall-clock budget, then export both
# with the same JSON as the shipped cpu weights (issue 13, part 6). Not used by the CPU path or the tests.
#
#   bash scripts/train_gpu.sh OUT [SECONDS_PER_MODEL=240] [STEPS=100000]
#
# Each model trains for at most SECONDS_PER_MODEL (vpcnet train --max-seconds; the run is checkpointed and a
# re-run of the same command continues it), with the default recipe scaled to STEPS: a budget that stops
# early leaves the schedule where it was, and the JSON records the steps actually made. The procedural data
# split is built first on all cores (it needs Open3D); on a machine without the project's dependencies, run
# `make setup` first. OUT gets runs/<model>/ and <model>_paper.pt + .json.
set -euo pipefail
out=${1:?usage: train_gpu.sh OUT [SECONDS_PER_MODEL] [STEPS]}
seconds=${2:-240}
steps=${3:-100000}
py=${PYTHON:-python3}
mkdir -p "$out"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || { echo "error: no CUDA GPU here" >&2; exit 2; }
"$py" - <<'PY'
import os
from vpcnet.data import DataConfig, load_split
for split in ("train", "val"):
    load_split(DataConfig(), split, workers=os.cpu_count() or 1)
PY
for model in vpcnet pcn; do
    "$py" -m vpcnet.cli train --model "$model" --preset paper --steps "$steps" --device cuda \
        --max-seconds "$seconds" --ckpt-every 1000 --val-every 1000 --out "$out/runs/$model"
    "$py" -m vpcnet.cli export "$out/runs/$model/checkpoint.pt" "$out/${model}_paper.pt"
done
