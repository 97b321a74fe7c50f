"""Is there a planner teacher for pure search that beats both greedy and NBV m_p=3?

    python experiments/search_teacher_probe.py --episodes 60

Greedy removes search entropy fastest early, NBV m_p=3 removes the most by the end
(``heldout-search``). A student of greedy inherits greedy's end; a teacher that switches
from greedy to NBV m_p=3 at step k could be better at both. This plays greedy, NBV m_p=3 and
the switching teachers on the validation episodes (``heldout-search``, base seed 424242,
never used by the results page) and prints each one's entropy decrease at step 100 and at
the end.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import pandas as pd

from sb3_satgraph.baselines import BASELINES, GreedyAgent, NBVAgent
from sb3_satgraph.baselines.base import Agent
from sb3_satgraph.evaluation import evaluate
from sb3_satgraph.training.selection import VALIDATION_SEED


class SwitchingAgent(Agent):
    """Greedy until step ``switch``, NBV m_p=3 from then on."""

    def __init__(self, switch: int) -> None:
        self.switch = switch
        self.name = f"greedy-then-nbv3@{switch}"
        self.early, self.late = GreedyAgent(), NBVAgent(hops=3, horizon=3)

    def reset(self, env: Any, seed: int | None = None) -> None:
        super().reset(env, seed)
        self.early.reset(env, seed)
        self.late.reset(env, seed)

    def act(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        planner = self.early if self.env.world.t < self.switch else self.late
        return planner.act(obs, info)


def value_at(steps: pd.DataFrame, step: int) -> pd.Series:
    """Mean entropy decrease at ``step`` per agent (an episode that ended earlier counts
    its last value)."""
    upto = steps[steps.step <= step].sort_values("step")
    last = upto.groupby(["agent", "member", "point", "episode"]).tail(1)
    return last.groupby("agent").entropy_decrease.mean()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=60)
    parser.add_argument("--switch", default="50,100,150", help="comma-separated steps")
    parser.add_argument("--out", default="logs/search_teacher_probe")
    args = parser.parse_args()
    switches = [int(k) for k in args.switch.split(",")]
    for k in switches:
        BASELINES[f"switch{k}"] = lambda k=k: SwitchingAgent(k)
    result = evaluate(
        "heldout-search",
        agents=["greedy", "nbv3", *[f"switch{k}" for k in switches]],
        episodes=args.episodes,
        seed=VALIDATION_SEED,
        out=args.out,
        workers=1,  # the switching agents exist in this process only
        make_plots=False,
    )
    table = pd.DataFrame(
        {
            "step 100": value_at(result.steps, 100),
            "end": result.episodes.groupby("agent").entropy_decrease.mean(),
        }
    )
    print(table.round(4).to_string())


if __name__ == "__main__":
    main()
