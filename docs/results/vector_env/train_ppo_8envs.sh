#!/bin/bash
# train ppo collection speed: batched vs dummy vs subproc, 8 envs, 4096 steps (one rollout), interleaved twice


for r in 1 2; do
for kind in batched dummy subproc; do
  rm -rf /tmp/vec_train_$kind
  echo "round $r kind $kind"
  PYTHONPATH=$REPO nice -n 5 python -m hrc_env.cli train ppo --out /tmp/vec_train_$kind --num-envs 8 --timesteps 4096 --eval-freq 0 --checkpoint-freq 100000 --no-progress --vec-env $kind
done
done
