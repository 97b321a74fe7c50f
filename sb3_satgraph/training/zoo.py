"""Hand the package's envs, policies and algorithms over to rl-zoo3.

rl-zoo3 resolves an algorithm name through ``rl_zoo3.utils.ALGOS``, a policy name through
the algorithm's ``policy_aliases`` and an Optuna sampler through
``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER``; :func:`register_with_zoo` adds ours to
those tables, so ``zoo_configs/*.yml`` name everything with literals.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Any

from sb3_satgraph.training.callbacks import EPISODE_INFO_KEYS

_REPO_CONFIGS = Path(__file__).resolve().parents[2] / "zoo_configs"
_INSTALLED_CONFIGS = Path(sys.prefix) / "share" / "sb3-satgraph" / "zoo_configs"


def default_config(algo: str) -> Path:
    """``zoo_configs/<algo>.yml`` of the checkout (editable install) or of the install."""
    for folder in (_REPO_CONFIGS, _INSTALLED_CONFIGS):
        path = folder / f"{algo}.yml"
        if path.is_file():
            return path
    raise ValueError(
        f"no zoo config for algo {algo!r}: looked for {algo}.yml in {_REPO_CONFIGS} and "
        f"{_INSTALLED_CONFIGS}; pass --conf-file"
    )


def resolve_config(conf: str) -> Path:
    """A zoo config given as a path, or as the name of one of the package's configs
    (``ppo``, ``ppo_mask``, ``ppo_finetune``)."""
    path = Path(conf)
    if path.is_file():
        return path
    if path.suffix in ("", ".yml") and len(path.parts) == 1:
        return default_config(path.stem)
    raise ValueError(f"--conf-file {conf!r}: no such file")


def _sample_graph_ppo_params(trial, n_actions: int, n_envs: int, additional_args: dict) -> dict:
    """rl-zoo's PPO search space with the graph policy's width in place of ``net_arch``."""
    from rl_zoo3.hyperparams_opt import sample_ppo_params

    params = sample_ppo_params(trial, n_actions, n_envs, additional_args)
    params["policy_kwargs"] = {"hidden_dim": trial.suggest_categorical("hidden_dim", [32, 64, 128])}
    return params


def register_with_zoo() -> None:
    """Make ``ppo_mask``, ``SATGraphPolicy`` and the graph-policy sampler known to rl-zoo3."""
    from rl_zoo3 import hyperparams_opt
    from rl_zoo3.utils import ALGOS
    from sb3_contrib import MaskablePPO
    from stable_baselines3 import A2C, PPO

    import sb3_satgraph  # noqa: F401  (registers the envs)
    from sb3_satgraph.policies import MaskableSATGraphPolicy, SATGraphPolicy

    ALGOS.setdefault("ppo_mask", MaskablePPO)
    for algo in (PPO, A2C):
        algo.policy_aliases["SATGraphPolicy"] = SATGraphPolicy
    MaskablePPO.policy_aliases["SATGraphPolicy"] = MaskableSATGraphPolicy
    # rl-zoo's PPO sampler draws an MLP `net_arch`, which the graph policy has no use for.
    hyperparams_opt.HYPERPARAMS_SAMPLER["ppo"] = _sample_graph_ppo_params
    hyperparams_opt.HYPERPARAMS_SAMPLER["ppo_mask"] = _sample_graph_ppo_params
    hyperparams_opt.HYPERPARAMS_CONVERTER.setdefault(
        "ppo_mask", hyperparams_opt.HYPERPARAMS_CONVERTER["ppo"]
    )


_CHECKPOINT = re.compile(r"rl_model_(\d+)_steps\.zip$")


def latest_checkpoint(run_folder: str | Path) -> tuple[Path, int]:
    """The newest ``rl_model_<steps>_steps.zip`` of an rl-zoo run folder and its steps.

    Raises
    ------
    ValueError
        If the folder holds no checkpoint.
    """
    folder = Path(run_folder)
    found = []
    for path in folder.glob("rl_model_*_steps.zip"):
        match = _CHECKPOINT.search(path.name)
        if match:
            found.append((int(match.group(1)), path))
    if not found:
        raise ValueError(
            f"--resume: no checkpoint rl_model_<steps>_steps.zip in {folder}; train with "
            "--save-freq to write checkpoints"
        )
    steps, path = max(found)
    return path, steps


def continue_step_count() -> None:
    """Make rl-zoo's continued training keep counting timesteps from the checkpoint.

    rl-zoo calls ``model.learn(n)``, which restarts the count at 0; a resumed run should
    go on from the checkpoint's step (so checkpoints, logs and schedules line up), which is
    ``learn(n, reset_num_timesteps=False)`` with ``n`` the steps still to do.
    """
    from rl_zoo3.exp_manager import ExperimentManager

    original = ExperimentManager.learn
    if getattr(original, "_continues_step_count", False):
        return

    def learn(self: Any, model: Any) -> None:
        # Swapped on the class for the duration of the run, not set on the instance:
        # checkpoints pickle the instance's attributes.
        algo = type(model)
        plain = algo.learn

        def learn_on(agent: Any, total_timesteps: int, **kwargs: Any) -> Any:
            return plain(agent, total_timesteps, reset_num_timesteps=False, **kwargs)

        algo.learn = learn_on
        try:
            return original(self, model)
        finally:
            algo.learn = plain

    learn._continues_step_count = True
    ExperimentManager.learn = learn


__all__ = [
    "EPISODE_INFO_KEYS",
    "continue_step_count",
    "default_config",
    "resolve_config",
    "latest_checkpoint",
    "register_with_zoo",
]
