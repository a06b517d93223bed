#!/bin/bash
# eval.sh SPLIT TAG POLICY_DIR...: 40 operators of SPLIT, each policy (no scripted rows)
cd /work/main
sp=$1; tag=$2; shift 2
C=$(printf 'ppo:%s,' "$@"); C=${C%,}
MUJOCO_GL=egl .venv/bin/chico-hrc eval curves --out runs/ppo_lag2m/${sp}40_$tag --split $sp \
  --episodes 40 --workers ${WORKERS:-2} --no-progress --controllers "$C" \
  > runs/ppo_lag2m/${sp}40_$tag.log 2>&1
echo done >> runs/ppo_lag2m/${sp}40_$tag.log
