"""The evaluation harness: metrics, episode recording, scenarios, runners and reports."""

from sb3_satgraph.evaluation.harness import EvaluationResult, evaluate
from sb3_satgraph.evaluation.recorder import EpisodeResult, run_episode
from sb3_satgraph.evaluation.scenarios import SCENARIOS, Scenario, get_scenario

__all__ = [
    "SCENARIOS",
    "EpisodeResult",
    "EvaluationResult",
    "Scenario",
    "evaluate",
    "get_scenario",
    "run_episode",
]
