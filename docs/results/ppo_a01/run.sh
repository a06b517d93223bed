#!/bin/bash
# PPO inside the looser constant-velocity clearance shield (alpha 0.1), contacts while moving cost 5
cd /work/main
MUJOCO_GL=egl .venv/bin/chico-hrc train ppo --out runs/ppo_a01/seed_$1 --seed $1 --timesteps 600000 \
  --n-envs 8 --initial-action 1.0 --eval-freq 0 --checkpoint-freq 100000 --cost-weight 5 \
  --shield-config alpha=0.1 --no-progress >> runs/ppo_a01/seed_$1.log 2>&1
echo done >> runs/ppo_a01/seed_$1.log
