#!/usr/bin/env bash
# PPO with a cost on steps where the shield finds no clear plan (RewardConfig.no_clear_plan_cost
# 0.1), otherwise the shipped hyperparameters; one seed: bash run.sh SEED
set -euo pipefail
S=$1
chico-hrc train ppo --out runs/ppo_noclear/seed_$S --seed $S --timesteps 400000 --n-envs 8 \
    --initial-action 1.0 --eval-freq 0 --checkpoint-freq 100000 \
    --config docs/results/ppo_noclear/ppo.yml --no-progress
