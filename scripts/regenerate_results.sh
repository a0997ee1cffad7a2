#!/usr/bin/env bash
# Regenerate the committed harness results under results/ (registration, completeness, shape, tables) from
# a clean checkout, so that every result names the commit it was made at. Users' own runs go elsewhere
# (give --out); this script is the one explicit step that rewrites results/.
#
#   bash scripts/regenerate_results.sh            # everything (about 30-40 min on 2 cores)
#   bash scripts/regenerate_results.sh shape      # only some parts: registration, downstream, outside,
#                                                 # completeness, shape, pose, follow, tables
#   bash scripts/regenerate_results.sh vpcnet-eval tables   # opt-in: Tables 1-2 and the test metrics in the
#                                                 # shipped weights' JSON (vpcnet eval --update-weights-json)
#   ONLY=sim bash scripts/regenerate_results.sh   # only the sim_00 runs of the parts (after a simulator
#                                                 # change); ONLY=real only the KITTI sample's
#
# Needs the real KITTI sample at ../shared/data/kitti (VPC_SHARED_DATA overrides the data folder) and makes
# sim_00 in the simulation cache on first use. Training and robustness results are not remade here, and
# the evaluation only when asked (vpcnet-eval): they depend on the weights only (see the README).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN="${VPC_BIN:-.venv/bin}"  # another checkout may use this one's virtualenv, with PYTHONPATH set to it
KITTI="${VPC_SHARED_DATA:-../shared/data}/kitti"
PARTS=("${@:-registration downstream outside completeness shape pose follow tables}")
PARTS=(${PARTS[*]})

source scripts/require_clean_tree.sh
want() { [[ " ${PARTS[*]} " == *" $1 "* ]]; }
real() { [ "${ONLY:-}" != sim ]; }  # the runs on the KITTI sample
sim() { [ "${ONLY:-}" != real ]; }  # the runs on sim_00
fresh() { rm -rf "$1"; }

if want registration && real; then
  T=results/tracking_0000/registration
  fresh "$T"
  $BIN/harness registration --seq tracking_0000 --kitti-root "$KITTI" --compare --quiet --out "$T"
  for m in pcn topnet 3depn; do
    for b in gt noisy estimated detected; do
      $BIN/harness registration --seq tracking_0000 --kitti-root "$KITTI" --model $m --box-source $b \
        --cache "$T/completions" --out "$T/$m-$b" --quiet
    done
  done
fi
if want registration && sim; then
  fresh results/sim_00/registration
  $BIN/harness registration --seq sim_00 --quiet --out results/sim_00/registration
fi
# The downstream protocols of issue 12 (registration/<protocol>-<model>-<boxes>): scan-to-model for every
# model in estimated and detected boxes, the completed protocol with the yaw-only solver; the published
# script's first-crop pairing and the small_gicp back-end beside the defaults. Run after `registration`,
# which clears these folders. sim_00 runs on frames 0-49 (half the drive, to keep the time down).
if want downstream && real; then
  T=results/tracking_0000/registration
  for m in vpcnet pcn topnet 3depn template; do
    for b in estimated detected; do
      rm -rf "$T/s2m-$m-$b"
      $BIN/harness registration --seq tracking_0000 --kitti-root "$KITTI" --model $m --box-source $b \
        --protocol scan-to-model --cache "$T/completions" --out "$T/s2m-$m-$b" --quiet --workers 2
    done
  done
  # The scan-to-model solver (yaw-only, gated, point-to-plane) for the partial and completed inputs alike.
  for m in vpcnet pcn topnet 3depn template; do
    for b in estimated detected; do
      rm -rf "$T/yaw-$m-$b"
      $BIN/harness registration --seq tracking_0000 --kitti-root "$KITTI" --model $m --box-source $b \
        --icp yaw --icp-method point-to-plane --cache "$T/completions" --out "$T/yaw-$m-$b" --quiet --workers 2
    done
  done
  for m in vpcnet template; do
    rm -rf "$T/first-$m-gt" "$T/small_gicp-$m-detected"
    $BIN/harness registration --seq tracking_0000 --kitti-root "$KITTI" --model $m --box-source gt --pairs first \
      --cache "$T/completions" --out "$T/first-$m-gt" --quiet
    $BIN/harness registration --seq tracking_0000 --kitti-root "$KITTI" --model $m --box-source detected \
      --icp small_gicp --cache "$T/completions" --out "$T/small_gicp-$m-detected" --quiet
  done
fi
if want downstream && sim; then
  S=results/sim_00/registration
  for m in vpcnet pcn topnet 3depn template; do
    for p in completed scan-to-model; do
      rm -rf "$S/$p-$m-detected"
      $BIN/harness registration --seq sim_00 --frames 0-49 --model $m --box-source detected --protocol $p \
        --cache "$S/completions" --out "$S/$p-$m-detected" --quiet --workers 2 --no-figures
    done
  done
fi
# An outside completion method through files (issue 14): the crops of tracking_0000 exported in PCN's layout
# (runs/outside/, not committed), completed by scripts/mirror_completion.py (the car mirrored across its
# plane of symmetry; it reads only the exported files), evaluated with --model files:DIR. Run after
# `registration`, which clears these folders.
if want outside && real; then
  T=results/tracking_0000/registration
  for b in gt estimated; do
    E=runs/outside/export-$b
    rm -rf "$E" "$T/files-mirror-$b"
    $BIN/harness export --seq tracking_0000 --kitti-root "$KITTI" --box-source $b --quiet --out "$E"
    $BIN/python scripts/mirror_completion.py "$E" "$E/mirror"
    $BIN/harness registration --seq tracking_0000 --kitti-root "$KITTI" --model "files:$E/mirror" --box-source $b \
      --out "$T/files-mirror-$b" --quiet
  done
fi
if want pose && real; then
  for b in estimated detected; do
    fresh results/tracking_0000/pose/$b
    $BIN/harness pose --seq tracking_0000 --kitti-root "$KITTI" --box-source $b --quiet --out results/tracking_0000/pose/$b
  done
fi
if want pose && sim; then
  fresh results/sim_00/pose/detected
  $BIN/harness pose --seq sim_00 --frames 0-49 --box-source detected --quiet --out results/sim_00/pose/detected
fi
if want completeness && real; then
  fresh results/tracking_0000/completeness
  $BIN/harness completeness --seq tracking_0000 --kitti-root "$KITTI" --quiet --out results/tracking_0000/completeness
fi
if want completeness && sim; then
  fresh results/sim_00/completeness
  $BIN/harness completeness --seq sim_00 --quiet --out results/sim_00/completeness
fi
if want shape && real; then
  fresh results/tracking_0000/shape
  $BIN/harness shape --seq tracking_0000 --kitti-root "$KITTI" --quiet --out results/tracking_0000/shape
fi
if want shape && sim; then
  fresh results/sim_00/shape
  $BIN/harness shape --seq sim_00 --quiet --out results/sim_00/shape
fi
# The follow score of issue 31 (harness follow): the shipped networks, both templates and the box-error-trained
# candidates (results/training/candidates/*_be_4k, pcn_wide_4k) and pcn+fit on the real sample's crops with >= 100 points.
if want follow && real; then
  C=results/training/candidates
  fresh results/tracking_0000/follow
  $BIN/harness follow --seq tracking_0000 --kitti-root "$KITTI" --quiet --out results/tracking_0000/follow \
    --model "vpcnet,pcn,topnet,template,template_fit,pcn+fit,pcn@$C/pcn_be_4k/weights.pt,pcn@$C/pcn_wide_4k/weights.pt,topnet@$C/topnet_be_4k/weights.pt"
fi
# vpcnet eval, only when asked (`bash scripts/regenerate_results.sh vpcnet-eval`): the source of Tables 1 and 2,
# and the one step that rewrites the test metrics in the shipped weights' JSON (it depends on the weights only).
if want vpcnet-eval; then
  fresh results/vpcnet_eval
  $BIN/vpcnet eval --out results/vpcnet_eval --update-weights-json
fi
if want tables; then
  $BIN/harness tables --out results/tables
fi
