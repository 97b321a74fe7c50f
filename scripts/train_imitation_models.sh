#!/usr/bin/env bash
# The shipped models of the imitation recipe: behaviour cloning + DAgger from a planner
# (greedy; the rollout planner for search) (satgraph-imitate), then PPO fine-tuning with zoo_configs/ppo_finetune.yml.
#   bash scripts/train_imitation_models.sh 1      # seed 1 (the base models)
#   bash scripts/train_imitation_models.sh 2      # seed 2 (exported as <name>-seed2)
# Re-running resumes whatever a kill interrupted (imitation rounds and PPO checkpoints).
set -euo pipefail
cd "$(dirname "$0")/.."
SEED=${1:?usage: train_imitation_models.sh SEED}
VARIANT=$([ "$SEED" = 1 ] && echo "" || echo "seed$SEED")
SUFFIX=$([ "$SEED" = 1 ] && echo "" || echo "-seed$SEED")
PY=.venv/bin/python
T="$PY scripts/train_pretrained.py --recipe imitation --expert greedy --seed $SEED"
# sat ships its last checkpoint (it was trained before the validation selection existed),
# with target_xi clipped at its cloning data's largest value (scripts/bound_target_xi.py);
# track and search ship their validation-best checkpoint (scripts/select_checkpoint.py).
$T --task sat    --rounds 5 --steps-per-round 8000 --steps 160000 ${VARIANT:+--variant $VARIANT} \
    --select-episodes 0 --bound-target-xi
$T --task track  --rounds 4 --imitation-epochs 3 --steps-per-round 8000 --steps 80000 ${VARIANT:+--variant $VARIANT}
# search learns from the rollout planner (ahead of greedy early in the episode), labelled by
# two worker processes; it ships its last checkpoint.
$T --task search --expert rollout --rounds 4 --imitation-epochs 3 --steps-per-round 6000 \
    --steps 80000 --select-episodes 0 --imitation-workers 2 ${VARIANT:+--variant $VARIANT}
# The tracking-weighted policy of the trade-off experiment (thesis Table 5.2): the teacher
# is greedy planning with the same reward weights.
$T --task sat --rounds 4 --imitation-epochs 3 --steps-per-round 8000 --steps 80000 \
    --w-search 0.5 --w-track 3.0 --variant "track3$SUFFIX" --select-episodes 0
# PRM graphs of the same maps (MODEL.md 12, SATGraph-SAT-PRM-v0, 12 move slots): greedy as
# the teacher; ships its last checkpoint.
$T --task sat --env-id SATGraph-SAT-PRM-v0 --variant "prm$SUFFIX" --rounds 4 --imitation-epochs 3 \
    --steps-per-round 6000 --steps 40000 --select-episodes 0 --bound-target-xi
