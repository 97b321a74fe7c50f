#!/usr/bin/env bash
# The shipped models, in order; re-running resumes whatever a kill interrupted.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
# Our policy per task and the tracking-weighted policy: imitation of the greedy planner, then PPO fine-tuning (both seeds).
bash scripts/train_imitation_models.sh 1
bash scripts/train_imitation_models.sh 2
# The ablations: PPO from scratch, seeds 1 and 2.
$PY scripts/train_pretrained.py --task sat    --gnn gcn              --steps 120000
$PY scripts/train_pretrained.py --task sat    --gnn static_attention --steps 120000
bash scripts/train_seed.sh 2
# The team model: imitation of team greedy with team-aware channels, from hetero-sat (seeds 1 and 2).
$PY scripts/train_team_model.py --recipe team-imitation --expert greedy --from hetero-sat --team-aware-channels --seed 1
$PY scripts/train_team_model.py --recipe team-imitation --expert greedy --from hetero-sat --team-aware-channels --seed 2 --variant seed2
