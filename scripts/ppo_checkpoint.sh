#!/usr/bin/env bash
# A policy folder from a PPO training checkpoint, to evaluate it with `eval curves --policy`:
#   bash scripts/ppo_checkpoint.sh RUN_DIR STEPS   ->   RUN_DIR_ckSTEPS/
# (the run's policy.json and spaces.npz, the checkpoint's model and normalisation statistics)
set -euo pipefail
[[ $# -eq 2 ]] || { echo "usage: bash scripts/ppo_checkpoint.sh RUN_DIR STEPS" >&2; exit 2; }
run=${1%/}; steps=$2; out=${run}_ck$steps
for f in "$run/policy.json" "$run/spaces.npz" "$run/checkpoints/ppo_${steps}_steps.zip" \
         "$run/checkpoints/ppo_vecnormalize_${steps}_steps.npz"; do
    [[ -f $f ]] || { echo "missing $f" >&2; exit 1; }
done
mkdir -p "$out"
cp "$run/policy.json" "$run/spaces.npz" "$out/"
cp "$run/checkpoints/ppo_${steps}_steps.zip" "$out/model.zip"
cp "$run/checkpoints/ppo_vecnormalize_${steps}_steps.npz" "$out/vecnormalize.npz"
echo "$out"
