"""Hand the package's envs, policies and algorithms over to rl-zoo3.

rl-zoo3 resolves an algorithm name through ``rl_zoo3.utils.ALGOS``, a policy name through
the algorithm's ``policy_aliases`` and an Optuna sampler through
``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER``; :func:`register_with_zoo` adds ours to
those tables, so ``zoo_configs/*.yml`` name everything with literals. What changes in
rl-zoo's training itself (safe ``-i`` loading, team envs, resumed step counts) lives in
one subclass, :class:`sb3_satgraph.training.experiment.SATGraphExperimentManager`.
"""

from __future__ import annotations

import re
import sys
import zipfile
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
    (``ppo``, ``ppo_mask``, ``ppo_finetune``, ``ppo_anchor``)."""
    path = Path(conf)
    if path.is_file():
        return path
    if path.suffix in ("", ".yml") and len(path.parts) == 1:
        return default_config(path.stem)
    raise ValueError(f"--conf-file {conf!r}: no such file")


#: The trial user attribute that makes the sampler add ``team_column=True`` (set by
#: ``SATGraphExperimentManager.objective`` for a team id).
TEAM_COLUMN_ATTR = "team_column"

#: Graph networks the Optuna sampler chooses from (``policy_kwargs["gnn"]``).
SAMPLED_GNNS = ("hetero", "gcn", "static_attention")
SAMPLED_HIDDEN_DIMS = (32, 64, 128)


def _sample_graph_ppo_params(trial, n_actions: int, n_envs: int, additional_args: dict) -> dict:
    """rl-zoo's PPO search space, with the graph network's ``gnn`` and width in place of
    the MLP's ``net_arch`` and ``activation_fn``.

    The graph policy has no MLP, so rl-zoo's own sampler would search two dimensions that
    change nothing; this one draws the same ranges for the other hyperparameters
    (``rl_zoo3.hyperparams_opt.sample_ppo_params``) and never suggests those two, so they
    are absent from the trial's reported parameters. A trial of a team env (user
    attribute :data:`TEAM_COLUMN_ATTR`) gets ``team_column=True``: its policy kwargs
    replace the config's, which carry it.
    """
    batch_size_pow = trial.suggest_int("batch_size_pow", 2, 10)
    n_steps_pow = trial.suggest_int("n_steps_pow", 5, 12)
    one_minus_gamma = trial.suggest_float("one_minus_gamma", 0.0001, 0.03, log=True)
    one_minus_gae_lambda = trial.suggest_float("one_minus_gae_lambda", 0.0001, 0.1, log=True)
    learning_rate = trial.suggest_float("learning_rate", 1e-5, 0.002, log=True)
    ent_coef = trial.suggest_float("ent_coef", 0.00000001, 0.1, log=True)
    clip_range = trial.suggest_categorical("clip_range", [0.1, 0.2, 0.3, 0.4])
    n_epochs = trial.suggest_categorical("n_epochs", [1, 5, 10, 20])
    max_grad_norm = trial.suggest_float("max_grad_norm", 0.3, 2)
    gnn = trial.suggest_categorical("gnn", list(SAMPLED_GNNS))
    hidden_dim = trial.suggest_categorical("hidden_dim", list(SAMPLED_HIDDEN_DIMS))
    # As rl-zoo does: show the values, not their encodings, in the study.
    trial.set_user_attr("gamma", 1 - one_minus_gamma)
    trial.set_user_attr("n_steps", 2**n_steps_pow)
    trial.set_user_attr("batch_size", 2**batch_size_pow)
    params = _convert_graph_ppo_params(
        {
            "batch_size_pow": batch_size_pow,
            "n_steps_pow": n_steps_pow,
            "one_minus_gamma": one_minus_gamma,
            "one_minus_gae_lambda": one_minus_gae_lambda,
            "learning_rate": learning_rate,
            "ent_coef": ent_coef,
            "clip_range": clip_range,
            "n_epochs": n_epochs,
            "max_grad_norm": max_grad_norm,
            "gnn": gnn,
            "hidden_dim": hidden_dim,
        }
    )
    return with_team_column(params) if trial.user_attrs.get(TEAM_COLUMN_ATTR) else params


def _convert_graph_ppo_params(sampled: dict[str, Any]) -> dict[str, Any]:
    """A trial's parameters -> PPO keyword arguments (rl-zoo's converter for our space,
    used by ``--storage ... --trial-id`` too)."""
    params = dict(sampled)
    policy_kwargs = {"gnn": params.pop("gnn"), "hidden_dim": params.pop("hidden_dim")}
    params["gamma"] = 1 - params.pop("one_minus_gamma")
    params["gae_lambda"] = 1 - params.pop("one_minus_gae_lambda")
    for name in ("batch_size", "n_steps"):
        params[name] = 2 ** params.pop(f"{name}_pow")
    return {"policy_kwargs": policy_kwargs, **params}


def with_team_column(params: dict[str, Any]) -> dict[str, Any]:
    """``params`` (PPO keyword arguments) with ``team_column=True`` in ``policy_kwargs``.

    A team env's observation carries the team column, which the policy reads only with
    ``team_column=True``.
    """
    policy_kwargs = {**params.get("policy_kwargs", {}), "team_column": True}
    return {**params, "policy_kwargs": policy_kwargs}


def register_with_zoo() -> None:
    """Make ``ppo_mask``, ``ppo_anchor``, ``SATGraphPolicy`` and the graph-policy sampler
    known to rl-zoo3."""
    from rl_zoo3 import hyperparams_opt
    from rl_zoo3.utils import ALGOS
    from sb3_contrib import MaskablePPO
    from stable_baselines3 import A2C, PPO

    import sb3_satgraph  # noqa: F401  (registers the envs)
    from sb3_satgraph.policies import MaskableSATGraphPolicy, SATGraphPolicy
    from sb3_satgraph.training.anchored import AnchoredPPO

    ALGOS.setdefault("ppo_mask", MaskablePPO)
    # PPO with a KL penalty towards the starting policy (zoo_configs/ppo_anchor.yml).
    ALGOS.setdefault("ppo_anchor", AnchoredPPO)
    # rl-zoo reads a run's args.yml / config.yml with yaml.UnsafeLoader (docs/security.md).
    from sb3_satgraph.safe_load import use_safe_yaml_in_zoo

    use_safe_yaml_in_zoo()
    for algo in (PPO, A2C):  # AnchoredPPO shares PPO's aliases
        algo.policy_aliases["SATGraphPolicy"] = SATGraphPolicy
    MaskablePPO.policy_aliases["SATGraphPolicy"] = MaskableSATGraphPolicy
    # rl-zoo's PPO sampler draws an MLP `net_arch`, which the graph policy has no use for.
    for algo_name in ("ppo", "ppo_mask", "ppo_anchor"):
        hyperparams_opt.HYPERPARAMS_SAMPLER[algo_name] = _sample_graph_ppo_params
        hyperparams_opt.HYPERPARAMS_CONVERTER[algo_name] = _convert_graph_ppo_params


_CHECKPOINT = re.compile(r"rl_model_(\d+)_steps\.zip$")
_RUN_FOLDER = re.compile(r"^(?P<env>.+)_(?P<run>\d+)$")


def _is_valid_checkpoint(path: Path) -> bool:
    """Whether ``path`` is a readable SB3 save (a zip with its ``data`` entry).

    A run killed while SB3 writes a checkpoint leaves a 0-byte or truncated file.
    """
    if not zipfile.is_zipfile(path):
        return False
    try:
        with zipfile.ZipFile(path) as archive:
            return "data" in archive.namelist()
    except (OSError, zipfile.BadZipFile):
        return False


def latest_checkpoint(run_folder: str | Path) -> tuple[Path, int]:
    """The newest valid ``rl_model_<steps>_steps.zip`` of an rl-zoo run folder and its steps.

    Damaged checkpoints (0-byte or not a zip: a run killed during a save) are skipped,
    each named in a note on stderr.

    Raises
    ------
    ValueError
        If the folder does not exist or holds no valid checkpoint.
    """
    folder = Path(run_folder)
    if not folder.is_dir():
        raise ValueError(f"--resume: {folder} is not a folder (pass the run folder)")
    found = []
    for path in folder.glob("rl_model_*_steps.zip"):
        match = _CHECKPOINT.search(path.name)
        if match:
            found.append((int(match.group(1)), path))
    for steps, path in sorted(found, reverse=True):
        if _is_valid_checkpoint(path):
            return path, steps
        print(f"note: skipping damaged checkpoint {path} (not a model zip)", file=sys.stderr)
    raise ValueError(
        f"--resume: no {'valid ' if found else ''}checkpoint rl_model_<steps>_steps.zip in "
        f"{folder}; train with --save-freq to write checkpoints"
    )


def check_resume_env(run_folder: str | Path, env_id: str) -> None:
    """Refuse to resume a run folder under another ``--env`` than the one it trained on.

    rl-zoo names its run folders ``<env>_<n>``; a folder named after a registered env
    other than ``env_id`` is refused (other folder names are not checked).

    Raises
    ------
    ValueError
        Naming both envs.
    """
    import gymnasium as gym

    import sb3_satgraph  # noqa: F401  (registers the envs)

    match = _RUN_FOLDER.match(Path(run_folder).resolve().name)
    if match and match["env"] != env_id and match["env"] in gym.envs.registry:
        raise ValueError(
            f"--resume: {run_folder} is a run of {match['env']}, not of --env {env_id}; "
            f"pass --env {match['env']}"
        )


__all__ = [
    "EPISODE_INFO_KEYS",
    "SAMPLED_GNNS",
    "TEAM_COLUMN_ATTR",
    "check_resume_env",
    "default_config",
    "resolve_config",
    "latest_checkpoint",
    "register_with_zoo",
    "with_team_column",
]
