#!/bin/bash
# PPO inside the constant-velocity clearance shield (alpha 0.05), std 0.2, near-contact cost 0.01
cd /work/main
MUJOCO_GL=egl .venv/bin/chico-hrc train ppo --out runs/ppo_nc01/seed_$1 --seed $1 --timesteps 800000 \
  --n-envs 8 --initial-action 1.0 --eval-freq 0 --cost-moving-only --checkpoint-freq 100000 \
  --config runs/ppo_nc01/ppo.yml --no-progress \
  --shield-config forecaster=const_velocity margins=clearance alpha=0.05 "${@:2}" \
  >> runs/ppo_nc01/seed_$1.log 2>&1
