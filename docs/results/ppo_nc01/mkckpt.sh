#!/bin/bash
# mkckpt.sh SEED STEPS: a policy folder from a checkpoint (final run's policy.json/spaces.npz)
set -e
d=runs/ppo_nc01/seed_$1; o=runs/ppo_nc01/seed_$1_ck$2
mkdir -p $o
cp $d/policy.json $d/spaces.npz $o/
cp $d/checkpoints/ppo_$2_steps.zip $o/model.zip
cp $d/checkpoints/ppo_vecnormalize_$2_steps.npz $o/vecnormalize.npz
