#!/usr/bin/env bash
# PPO inside the SeS-GCN clearance shield (alpha 0.07) with the stop-limit brake, otherwise
# the shipped hyperparameters; one seed: bash run.sh SEED
set -euo pipefail
S=$1
chico-hrc train ppo --out runs/ppo_protective/seed_$S --seed $S --timesteps 400000 --n-envs 8 \
    --initial-action 1.0 --eval-freq 0 --checkpoint-freq 100000 \
    --config docs/results/ppo_protective/ppo.yml --no-progress
