#!/bin/bash
# eval.sh SPLIT TAG POLICY_DIR...: 40 operators of SPLIT, full speed and each policy
cd /work/main
sp=$1; tag=$2; shift 2
MUJOCO_GL=egl .venv/bin/chico-hrc eval curves --out runs/ppo_nc01/${sp}40_$tag --split $sp \
  --episodes 40 --workers ${WORKERS:-2} --no-progress --controllers full_speed --policy "$@" \
  > runs/ppo_nc01/${sp}40_$tag.log 2>&1
