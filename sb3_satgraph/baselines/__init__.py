"""Non-learned agents (MODEL.md 9): random, lawnmower, greedy and next-best-view."""

from sb3_satgraph.baselines.base import Agent, RandomAgent
from sb3_satgraph.baselines.greedy import GreedyAgent, viewpoint_gains
from sb3_satgraph.baselines.lawnmower import LawnmowerAgent
from sb3_satgraph.baselines.nbv import NBVAgent

#: The baselines by the names the evaluation harness uses.
BASELINES = {
    "random": RandomAgent,
    "lawnmower": LawnmowerAgent,
    "greedy": GreedyAgent,
    "nbv1": lambda: NBVAgent(hops=3, horizon=1),
    "nbv3": lambda: NBVAgent(hops=3, horizon=3),
    # The thesis's "search prioritized" NBV variant (section 5.6.2).
    "nbv3-search": lambda: NBVAgent(hops=3, horizon=3, search_weight=3.0, track_weight=0.5),
}

__all__ = [
    "BASELINES",
    "Agent",
    "GreedyAgent",
    "LawnmowerAgent",
    "NBVAgent",
    "RandomAgent",
    "viewpoint_gains",
]
