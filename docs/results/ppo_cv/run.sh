#!/bin/bash
cd /work/main
run() { MUJOCO_GL=egl .venv/bin/chico-hrc train ppo --out runs/ppo_cv/seed_$1 --seed $1 --timesteps 300000 --n-envs 8 --initial-action 1.0 --eval-freq 0 --cost-moving-only --no-progress --shield-config forecaster=const_velocity margins=clearance alpha=0.05 > runs/ppo_cv/seed_$1.log 2>&1; }
run 0 & run 1 & wait
run 2
echo done > runs/ppo_cv/DONE
