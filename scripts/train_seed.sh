#!/usr/bin/env bash
# Extra training seeds of the shipped PPO-recipe models (ablations, tracking-weighted policy;
# the hetero models of each task: scripts/train_imitation_models.sh SEED), exported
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
$T --task sat    --gnn hetero           --steps 120000 --w-search 0.5 --w-track 3.0 --variant track3-seed$SEED
