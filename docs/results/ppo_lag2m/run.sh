#!/bin/bash
# Continue the three PPO-Lagrangian runs (cost limit 1.2, docs/results/ppo_lag/run.sh) from their
# 400k checkpoints to 2M steps.
cd /work/main
MUJOCO_GL=egl .venv/bin/chico-hrc train ppo --out runs/ppo_lag2m/seed_$1 --seed $1 --timesteps 2000000 \
  --n-envs 8 --initial-action 1.0 --eval-freq 0 --checkpoint-freq 400000 --lagrangian \
  --cost-limit 1.2 --no-progress --resume >> runs/ppo_lag2m/seed_$1.log 2>&1
echo done >> runs/ppo_lag2m/seed_$1.log
