"""Agent names of the harness -> agents: the baselines and learned models."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sb3_satgraph.baselines import BASELINES, Agent
from sb3_satgraph.policies import GNN_TYPES


class LearnedAgent(Agent):
    """A saved SB3 model acting through its graph policy (any map size).

    Parameters
    ----------
    model : stable_baselines3.common.base_class.BaseAlgorithm
        A model whose policy is a SATGraph policy.
    name : str
        Label in tables and plots.
    deterministic : bool
        Take the most likely move (default) or sample.
    """

    def __init__(self, model: Any, name: str, deterministic: bool = True) -> None:
        self.model, self.name, self.deterministic = model, name, deterministic

    @property
    def env_options(self) -> dict[str, Any]:
        channels = getattr(self.model.policy.features_extractor, "observation_channels", ())
        return {"observation_channels": channels} if channels else {}

    def act(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        return int(self.model.policy.predict_graph(obs, deterministic=self.deterministic))

    def act_batch(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Actions for a batch of observations (stacked along a leading axis)."""
        return self.model.policy.predict_graph(obs, deterministic=self.deterministic)


def learned_model_paths(spec: str) -> list[Path]:
    """The model files behind a learned agent name, one per training seed.

    ``GNN:TASK`` (e.g. ``hetero:sat``) names the shipped models ``GNN-TASK.zip`` and
    ``GNN-TASK-seed<k>.zip``; anything ending in ``.zip`` is a path.
    """
    from sb3_satgraph.pretrained import MODELS_DIR, model_path

    if spec.endswith(".zip"):
        path = Path(spec)
        if not path.is_file():
            raise ValueError(f"agent {spec!r}: no such model file")
        return [path]
    gnn, _, task = spec.partition(":")
    base = model_path(f"{gnn}-{task}")  # raises with the list of shipped models
    return [base, *sorted(MODELS_DIR.glob(f"{gnn}-{task}-seed*.zip"))]


def is_learned(spec: str) -> bool:
    return spec.endswith(".zip") or spec.partition(":")[0] in GNN_TYPES


def check_agent(spec: str) -> int:
    """Validate an agent name; return how many members (training seeds) it has."""
    if spec in BASELINES:
        return 1
    if is_learned(spec):
        return len(learned_model_paths(spec))
    known = sorted(BASELINES) + [f"{g}:<task>" for g in GNN_TYPES] + ["<path>.zip"]
    raise ValueError(f"unknown agent {spec!r}; known: {', '.join(known)}")


def make_agent(spec: str, member: int = 0) -> Agent:
    """Build the agent named ``spec`` (for learned agents, training seed ``member``)."""
    if spec in BASELINES:
        return BASELINES[spec]()
    check_agent(spec)
    from sb3_satgraph.pretrained import load_model

    # The one loader: it picks PPO or MaskablePPO from the model's metadata or zip.
    return LearnedAgent(load_model(learned_model_paths(spec)[member], device="cpu"), spec)
