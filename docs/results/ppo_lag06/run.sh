#!/bin/bash
# PPO-Lagrangian inside the shipped shield; cost limit 0.6, half of the mean episode cost of that shield
# with full speed requested on 16 training-split operators (moving-only cost, near miss 0.01)
cd /work/main
MUJOCO_GL=egl .venv/bin/chico-hrc train ppo --out runs/ppo_lag06/seed_$1 --seed $1 --timesteps 400000 \
  --n-envs 8 --initial-action 1.0 --eval-freq 0 --checkpoint-freq 100000 --lagrangian \
  --cost-limit 0.6 --no-progress >> runs/ppo_lag06/seed_$1.log 2>&1
echo done >> runs/ppo_lag06/seed_$1.log
