"""Agent names of the harness -> agents: the baselines and learned models."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_satgraph.baselines import BASELINES, Agent, is_baseline, make_baseline
from sb3_satgraph.envs.observation import NUM_NODE_FEATURES, OTHER_ROBOTS, feature_columns
from sb3_satgraph.policies import GNN_TYPES

#: Prefix of "independent" learned play (MODEL.md 11): ``independent:hetero:sat`` runs the
#: single-robot model ``hetero:sat`` on every robot of a team, each on its own view.
INDEPENDENT = "independent:"


class LearnedAgent(Agent):
    """A saved SB3 model acting through its graph policy (any map size, any team).

    A single-robot model reads the six columns of MODEL.md 7 (and its channels); a team
    model (``team_column=True``, MODEL.md 11) reads the team column too. The agent hands
    the model the columns it was trained on:

    * a team model in a single-robot episode gets a team column of zeros (there are no
      other robots), so it can be compared at R = 1;
    * a single-robot model in a team of R > 1 needs ``independent=True``: every robot runs
      it on its own view with the team column dropped, with no coordination (the
      "independent" baseline a team policy must beat). Without it a 7-column observation
      is refused, so that a single-robot model never plays a team silently.

    Parameters
    ----------
    model : stable_baselines3.common.base_class.BaseAlgorithm
        A model whose policy is a SATGraph policy.
    name : str
        Label in tables and plots.
    deterministic : bool
        Take the most likely move (default) or sample.
    independent : bool
        Let a single-robot model play every robot of a team on its own (see above).
    """

    def __init__(
        self, model: Any, name: str, deterministic: bool = True, independent: bool = False
    ) -> None:
        self.model, self.name, self.deterministic = model, name, deterministic
        extractor = model.policy.features_extractor
        self.team_column = bool(getattr(extractor, "team_column", False))
        if independent and self.team_column:
            raise ValueError(
                f"independent: {name!r} is a team model (team_column=True); independent "
                "play runs a single-robot model on every robot"
            )
        self.independent = bool(independent)
        channels = tuple(getattr(extractor, "observation_channels", ()))
        self._width = len(feature_columns(channels, self.team_column))

    @property
    def env_options(self) -> dict[str, Any]:
        extractor = self.model.policy.features_extractor
        options: dict[str, Any] = {}
        channels = getattr(extractor, "observation_channels", ())
        if channels:
            options["observation_channels"] = channels
        if getattr(extractor, "team_aware_channels", False):
            options["team_aware_channels"] = True
        return options

    def model_view(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """``obs`` (one observation or a batch) with the columns of ``x`` the model reads."""
        width = np.shape(obs["x"])[-1]
        if width == self._width:
            return obs
        if self.team_column and width == self._width - 1:
            # One robot: nobody else is on any node.
            x = np.insert(np.asarray(obs["x"]), OTHER_ROBOTS, 0.0, axis=-1)
        elif not self.team_column and width == self._width + 1:
            if not self.independent:
                raise ValueError(
                    f"agent {self.name!r} is a single-robot model and this team has more "
                    f"than one robot: name it {INDEPENDENT}{self.name} to run it on every "
                    "robot's own view, or use a team model (team_column=True)"
                )
            x = np.delete(np.asarray(obs["x"]), OTHER_ROBOTS, axis=-1)
        else:
            raise ValueError(
                f"agent {self.name!r}: the observation has {width} node columns, the model "
                f"reads {self._width} (the {NUM_NODE_FEATURES} of MODEL.md 7, the team "
                "column if a team model, then its channels)"
            )
        return {**obs, "x": x}

    def act(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        return int(self.act_batch(obs))

    def act_team(
        self, observations: Sequence[dict[str, np.ndarray]], infos: Sequence[dict[str, Any]]
    ) -> np.ndarray:
        # One policy call for the whole team: the robots share the policy's parameters and
        # each is decoded apart, so the batch does not change any robot's move.
        batch = {key: np.stack([obs[key] for obs in observations]) for key in observations[0]}
        return self.act_batch(batch)

    def act_batch(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Actions for a batch of observations (stacked along a leading axis), or one
        action (``()``) for a single observation."""
        view = self.model_view(obs)
        return self.model.policy.predict_graph(view, deterministic=self.deterministic)


def _model_spec(spec: str) -> str:
    """The model part of a learned agent's name (``independent:`` removed)."""
    return spec.removeprefix(INDEPENDENT)


def learned_model_paths(spec: str) -> list[Path]:
    """The model files behind a learned agent name, one per training seed.

    ``GNN:TASK`` (e.g. ``hetero:sat``) names the shipped models ``GNN-TASK.zip`` and
    ``GNN-TASK-seed<k>.zip``; anything ending in ``.zip`` is a path; either may follow
    ``independent:``.
    """
    from sb3_satgraph.pretrained import MODELS_DIR, model_path

    spec = _model_spec(spec)
    if spec.endswith(".zip"):
        path = Path(spec)
        if not path.is_file():
            raise ValueError(f"agent {spec!r}: no such model file")
        return [path]
    gnn, _, task = spec.partition(":")
    base = model_path(f"{gnn}-{task}")  # raises with the list of shipped models
    return [base, *sorted(MODELS_DIR.glob(f"{gnn}-{task}-seed*.zip"))]


def is_learned(spec: str) -> bool:
    spec = _model_spec(spec)
    return spec.endswith(".zip") or spec.partition(":")[0] in GNN_TYPES


def check_agent(spec: str) -> int:
    """Validate an agent name; return how many members (training seeds) it has."""
    if is_baseline(spec):
        make_baseline(spec)  # raises on bad options
        return 1
    if is_learned(spec):
        return len(learned_model_paths(spec))
    known = (
        sorted(BASELINES)
        + [f"{g}:<task>" for g in GNN_TYPES]
        + ["rollout:<key>=<value>:...", "<path>.zip", f"{INDEPENDENT}<learned agent>"]
    )
    raise ValueError(f"unknown agent {spec!r}; known: {', '.join(known)}")


def make_agent(spec: str, member: int = 0) -> Agent:
    """Build the agent named ``spec`` (for learned agents, training seed ``member``).

    Baselines plan a team in robot order (MODEL.md 11); ``independent:<learned agent>``
    runs a single-robot model on every robot (:class:`LearnedAgent`).
    """
    if is_baseline(spec):
        return make_baseline(spec)
    check_agent(spec)
    from sb3_satgraph.pretrained import load_model

    # The one loader: it picks PPO or MaskablePPO from the model's metadata or zip.
    model = load_model(learned_model_paths(spec)[member], device="cpu")
    return LearnedAgent(model, spec, independent=spec.startswith(INDEPENDENT))
