"""Non-learned agents (MODEL.md 9): random, lawnmower, greedy and next-best-view."""

from sb3_satgraph.baselines.base import Agent, RandomAgent
from sb3_satgraph.baselines.greedy import GreedyAgent, viewpoint_gains
from sb3_satgraph.baselines.lawnmower import LawnmowerAgent
from sb3_satgraph.baselines.nbv import NBVAgent
from sb3_satgraph.baselines.rollout import OracleRolloutAgent, RolloutAgent, parse_options

#: The baselines by the names the evaluation harness uses.
BASELINES = {
    "random": RandomAgent,
    "lawnmower": LawnmowerAgent,
    "greedy": GreedyAgent,
    "greedy-positions": lambda: GreedyAgent(claims="positions"),
    "nbv1": lambda: NBVAgent(hops=3, horizon=1),
    "nbv3": lambda: NBVAgent(hops=3, horizon=3),
    # The thesis's "search prioritized" NBV variant (section 5.6.2).
    "nbv3-search": lambda: NBVAgent(hops=3, horizon=3, search_weight=3.0, track_weight=0.5),
    "rollout": RolloutAgent,
    # Reads the true targets: the rollout family's ceiling, never a baseline of the results.
    "oracle-rollout": OracleRolloutAgent,
}
#: Baselines that take options in their name: ``rollout:samples=16:horizon=60``,
#: ``greedy:search_weight=0.5`` (the weights of its gain's two terms).
CONFIGURABLE = {
    "rollout": RolloutAgent,
    "oracle-rollout": OracleRolloutAgent,
    "greedy": GreedyAgent,
}


def is_baseline(spec: str) -> bool:
    """Whether ``spec`` names a baseline (with options, for a configurable one)."""
    return spec in BASELINES or spec.partition(":")[0] in CONFIGURABLE


def make_baseline(spec: str) -> Agent:
    """The baseline named ``spec``: a name of :data:`BASELINES`, or a configurable one
    with ``:key=value`` options (``rollout:samples=16:horizon=60``). Bad options are a
    ``ValueError`` naming them."""
    if spec in BASELINES:
        return BASELINES[spec]()
    name, _, text = spec.partition(":")
    if name not in CONFIGURABLE:
        raise ValueError(f"unknown baseline {spec!r}; known: {', '.join(BASELINES)}")
    options = parse_options(text)
    try:
        agent = CONFIGURABLE[name](**options)
    except TypeError:
        import inspect

        allowed = list(inspect.signature(CONFIGURABLE[name]).parameters)
        raise ValueError(
            f"agent {spec!r}: unknown option among {', '.join(options)}; "
            f"{name} takes {', '.join(allowed)}"
        ) from None
    agent.name = spec
    return agent


__all__ = [
    "BASELINES",
    "Agent",
    "GreedyAgent",
    "LawnmowerAgent",
    "NBVAgent",
    "OracleRolloutAgent",
    "RandomAgent",
    "RolloutAgent",
    "is_baseline",
    "make_baseline",
    "viewpoint_gains",
]
