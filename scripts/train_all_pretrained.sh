#!/usr/bin/env bash
# The shipped models, in order; re-running resumes whatever a kill interrupted.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
# Our policy per task: imitation of the greedy planner, then PPO fine-tuning (both seeds).
bash scripts/train_imitation_models.sh 1
bash scripts/train_imitation_models.sh 2
# The ablations and the tracking-weighted policy: PPO from scratch, seeds 1 and 2.
$PY scripts/train_pretrained.py --task sat    --gnn gcn              --steps 120000
$PY scripts/train_pretrained.py --task sat    --gnn static_attention --steps 120000
# The thesis's tracking-weighted policy of the trade-off experiment (Table 5.2).
$PY scripts/train_pretrained.py --task sat --gnn hetero --steps 120000 --w-search 0.5 --w-track 3.0 --variant track3
bash scripts/train_seed.sh 2
