#!/bin/bash
# mkckpt.sh SEED STEPS: a policy folder from a checkpoint (the run's policy.json/spaces.npz)
set -e
cd /work/main
d=runs/ppo_lag2m/seed_$1; o=runs/ppo_lag2m/seed_$1_ck$2
mkdir -p $o
cp $d/policy.json $d/spaces.npz $o/
cp $d/checkpoints/ppo_$2_steps.zip $o/model.zip
cp $d/checkpoints/ppo_vecnormalize_$2_steps.npz $o/vecnormalize.npz
