#!/usr/bin/env bash
# Extra training seeds of the shipped PPO-recipe models (the ablations; the hetero models of each task and the
# tracking-weighted policy: scripts/train_imitation_models.sh SEED), exported
# as <gnn>-<task>[-variant]-seed<k>; the harness averages every seed of an agent.
#   bash scripts/train_seed.sh 2
# One thread: it is meant to run beside an evaluation on the other core.
set -euo pipefail
cd "$(dirname "$0")/.."
SEED=${1:?usage: train_seed.sh SEED}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1} MKL_NUM_THREADS=${MKL_NUM_THREADS:-1}
PY=.venv/bin/python
T="$PY scripts/train_pretrained.py --seed $SEED"
$T --task sat    --gnn gcn              --steps 120000 --variant seed$SEED
$T --task sat    --gnn static_attention --steps 120000 --variant seed$SEED
