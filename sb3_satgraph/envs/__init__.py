"""The Gymnasium environment and its registration, and the PettingZoo team env."""

from gymnasium.envs.registration import register, registry

from sb3_satgraph.envs.observation import OBSERVATION_KEYS, observation_space, repad_observation
from sb3_satgraph.envs.satgraph_env import SATGraphEnv
from sb3_satgraph.envs.team import SATGraphTeamEnv
from sb3_satgraph.envs.wrappers import RepadObservation

_ENTRY_POINT = "sb3_satgraph.envs.satgraph_env:SATGraphEnv"

#: The thesis's training set-ups (section 4.2.2), 15x15 cluttered maps.
ENV_IDS = {
    "SATGraph-v0": {},
    "SATGraph-Search-v0": {"task": "search", "num_targets": 0, "search_init": "mixed"},
    "SATGraph-Track-v0": {"task": "track", "num_targets": (1, 6), "max_steps": 250},
    "SATGraph-SAT-v0": {"task": "sat", "num_targets": (1, 6), "max_steps": 800},
}


def register_envs() -> None:
    """Register the ``SATGraph-*`` ids with Gymnasium (idempotent)."""
    for env_id, kwargs in ENV_IDS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=_ENTRY_POINT, kwargs=dict(kwargs))


__all__ = [
    "ENV_IDS",
    "OBSERVATION_KEYS",
    "RepadObservation",
    "SATGraphEnv",
    "SATGraphTeamEnv",
    "observation_space",
    "register_envs",
    "repad_observation",
]
