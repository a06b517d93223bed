#!/bin/bash
# PPO inside the constant-velocity clearance shield with little exploration noise around full
# speed (log_std_init -1.6: std 0.2, against -0.5 / 0.61 in the shipped ppo.yml).
cd /work/main
mkdir -p runs/ppo_lowstd
sed 's/log_std_init: -0.5}/log_std_init: -1.6}/' agents/hyperparams/ppo.yml > runs/ppo_lowstd/ppo_lowstd.yml
run() { MUJOCO_GL=egl .venv/bin/chico-hrc train ppo --out runs/ppo_lowstd/seed_$1 --seed $1 \
    --timesteps 400000 --n-envs 8 --initial-action 1.0 --eval-freq 0 --cost-moving-only \
    --config runs/ppo_lowstd/ppo_lowstd.yml --no-progress \
    --shield-config forecaster=const_velocity margins=clearance alpha=0.05 > runs/ppo_lowstd/seed_$1.log 2>&1; }
run 0 & run 1 & wait
run 2
C="full_speed,forecast_yield:shield_forecaster=const_velocity,margins=clearance,alpha=0.05"
for sp in validation test; do
  MUJOCO_GL=egl .venv/bin/chico-hrc eval curves --out runs/ppo_lowstd/${sp}40 --split $sp \
      --episodes 40 --workers 2 --controllers "$C,ppo:runs/ppo_lowstd/seed_0,ppo:runs/ppo_lowstd/seed_1,ppo:runs/ppo_lowstd/seed_2"
done
# The constant-velocity shield between alpha 0.02 and 0.05 (the shipped calibration file has
# 0.01, 0.02, 0.05, ...: this one adds 0.03 and 0.04, same data; its 0.05 radii are identical)
MUJOCO_GL=egl .venv/bin/chico-hrc forecaster calibrate --checkpoint const_velocity --clearance \
    --alpha 0.02 0.03 0.04 0.05 0.5 --data ../shared/motion/human-robot-animations \
    ../shared/motion/cmu-mocap-subject62 operators:validation:40 --out runs/ppo_lowstd/cv_cal.json
S="forecast_yield:shield_forecaster=const_velocity,margins=clearance,calibration=runs/ppo_lowstd/cv_cal.json"
MUJOCO_GL=egl .venv/bin/chico-hrc eval curves --out runs/ppo_lowstd/test40_cv_sweep2 --split test \
    --episodes 40 --workers 1 --controllers "$S,alpha=0.03,$S,alpha=0.04,$S,alpha=0.05"
MUJOCO_GL=egl .venv/bin/chico-hrc eval curves --out runs/ppo_lowstd/test40_cv_settle --split test \
    --episodes 40 --workers 2 --controllers \
    "forecast_yield:shield_forecaster=const_velocity,margins=clearance,alpha=0.05,settle_s=1.0"
