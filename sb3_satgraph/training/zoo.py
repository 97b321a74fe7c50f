"""Hand the package's envs, policies and algorithms over to rl-zoo3.

rl-zoo3 resolves an algorithm name through ``rl_zoo3.utils.ALGOS``, a policy name through
the algorithm's ``policy_aliases`` and an Optuna sampler through
``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER``; :func:`register_with_zoo` adds ours to
those tables, so ``zoo_configs/*.yml`` name everything with literals. A team id
(``SATGraph-Team-v0``) trains one shared policy on every robot: :func:`use_team_vec_env`
makes rl-zoo build its envs as a :class:`~sb3_satgraph.envs.vec_env.TeamVecEnv`.
"""

from __future__ import annotations

import re
import sys
import zipfile
from collections.abc import Callable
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


#: Graph networks the Optuna sampler chooses from (``policy_kwargs["gnn"]``).
SAMPLED_GNNS = ("hetero", "gcn", "static_attention")
SAMPLED_HIDDEN_DIMS = (32, 64, 128)


def _sample_graph_ppo_params(trial, n_actions: int, n_envs: int, additional_args: dict) -> dict:
    """rl-zoo's PPO search space, with the graph network's ``gnn`` and width in place of
    the MLP's ``net_arch`` and ``activation_fn``.

    The graph policy has no MLP, so rl-zoo's own sampler would search two dimensions that
    change nothing; this one draws the same ranges for the other hyperparameters
    (``rl_zoo3.hyperparams_opt.sample_ppo_params``) and never suggests those two, so they
    are absent from the trial's reported parameters.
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
    return _convert_graph_ppo_params(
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


def register_with_zoo() -> None:
    """Make ``ppo_mask``, ``SATGraphPolicy`` and the graph-policy sampler known to rl-zoo3."""
    from rl_zoo3 import hyperparams_opt
    from rl_zoo3.utils import ALGOS
    from sb3_contrib import MaskablePPO
    from stable_baselines3 import A2C, PPO

    import sb3_satgraph  # noqa: F401  (registers the envs)
    from sb3_satgraph.policies import MaskableSATGraphPolicy, SATGraphPolicy

    ALGOS.setdefault("ppo_mask", MaskablePPO)
    _resolve_rollout_buffer_class()
    # rl-zoo reads a run's args.yml / config.yml with yaml.UnsafeLoader (docs/security.md).
    from sb3_satgraph.safe_load import use_safe_yaml_in_zoo

    use_safe_yaml_in_zoo()
    for algo in (PPO, A2C):
        algo.policy_aliases["SATGraphPolicy"] = SATGraphPolicy
    MaskablePPO.policy_aliases["SATGraphPolicy"] = MaskableSATGraphPolicy
    # rl-zoo's PPO sampler draws an MLP `net_arch`, which the graph policy has no use for.
    for algo_name in ("ppo", "ppo_mask"):
        hyperparams_opt.HYPERPARAMS_SAMPLER[algo_name] = _sample_graph_ppo_params
        hyperparams_opt.HYPERPARAMS_CONVERTER[algo_name] = _convert_graph_ppo_params


def _resolve_rollout_buffer_class() -> None:
    """Let a config name its ``rollout_buffer_class`` by import path, as it names its
    ``callback``: rl-zoo3 evaluates ``replay_buffer_class`` strings but passes a
    ``rollout_buffer_class`` string on to the algorithm unchanged."""
    from rl_zoo3.exp_manager import ExperimentManager
    from rl_zoo3.utils import get_class_by_name

    original = ExperimentManager._preprocess_hyperparams
    if getattr(original, "_resolves_rollout_buffer_class", False):
        return

    def preprocess(self: Any, hyperparams: dict[str, Any]) -> Any:
        name = hyperparams.get("rollout_buffer_class")
        if isinstance(name, str):
            hyperparams["rollout_buffer_class"] = get_class_by_name(name)
        return original(self, hyperparams)

    preprocess._resolves_rollout_buffer_class = True  # type: ignore[attr-defined]
    ExperimentManager._preprocess_hyperparams = preprocess  # type: ignore[method-assign]


def use_team_vec_env(env_id: str | None, vec_env: str | None = None) -> Callable[[], None]:
    """Make rl-zoo build the envs of a team id as a ``TeamVecEnv`` (one slot per robot).

    rl-zoo builds every env with SB3's ``make_vec_env`` and its ``VecEnv`` class, which
    ``ExperimentManager.default_vec_env_cls`` overrides (for training and the evaluation
    during training). For a team id (:func:`~sb3_satgraph.envs.is_team_env_id`)
    it is set to :class:`~sb3_satgraph.envs.vec_env.TeamVecEnv`, so ``n_envs`` team envs
    of R robots give ``n_envs * R`` slots of one shared policy; other ids are left alone.

    Parameters
    ----------
    env_id : str or None
        The ``--env`` of the command line.
    vec_env : str or None
        Its ``--vec-env``; ``subproc`` is refused for a team id (TeamVecEnv steps its team
        envs in this process).

    Returns
    -------
    callable
        Puts rl-zoo's default back.

    Raises
    ------
    ValueError
        For ``--vec-env subproc`` with a team id.
    """
    from rl_zoo3.exp_manager import ExperimentManager

    import sb3_satgraph  # noqa: F401  (registers the envs)
    from sb3_satgraph.envs import is_team_env_id

    if env_id is None or not is_team_env_id(env_id):
        return lambda: None
    if vec_env not in (None, "dummy"):
        raise ValueError(
            f"--vec-env {vec_env}: {env_id} is a team env; its robots are the slots of a "
            "TeamVecEnv, which steps the team envs in this process (leave out --vec-env)"
        )
    from rl_zoo3 import hyperparams_opt

    from sb3_satgraph.envs.vec_env import TeamVecEnv

    previous = ExperimentManager.default_vec_env_cls
    ExperimentManager.default_vec_env_cls = TeamVecEnv
    # -optimize: a trial's policy_kwargs replace the config's, so the team column that
    # the team env's observation carries is added back to every sampled trial.
    tables = (hyperparams_opt.HYPERPARAMS_SAMPLER, hyperparams_opt.HYPERPARAMS_CONVERTER)
    saved = [dict(table) for table in tables]
    for table in tables:
        for algo in ("ppo", "ppo_mask"):
            if table.get(algo) in (_sample_graph_ppo_params, _convert_graph_ppo_params):
                table[algo] = _with_team_column(table[algo])

    def restore() -> None:
        ExperimentManager.default_vec_env_cls = previous
        for table, before in zip(tables, saved, strict=True):
            table.clear()
            table.update(before)

    return restore


def _with_team_column(function: Callable[..., dict[str, Any]]) -> Callable[..., dict[str, Any]]:
    """``function`` (a sampler or converter of ours) with ``team_column=True`` added to
    the policy kwargs it returns."""

    def team(*args: Any) -> dict[str, Any]:
        params = function(*args)
        params["policy_kwargs"] = {**params.get("policy_kwargs", {}), "team_column": True}
        return params

    return team


def use_safe_pretrained_agent(trust_pickle: bool = False) -> Callable[[], None]:
    """Make rl-zoo load ``-i`` / ``--trained-agent`` without unpickling (docs/security.md).

    rl-zoo continues training with ``ALGOS[algo].load(...)``, SB3's ``load``, which
    unpickles the file's ``data``, and loads a ``vecnormalize.pkl`` or
    ``replay_buffer.pkl`` beside it (pickles too). Here the model goes through
    :func:`sb3_satgraph.safe_load.load_for_training`, which refuses a file whose
    cloudpickled entries it cannot rebuild, and those pickles are refused, unless
    ``trust_pickle`` (``--trust-pickle``), which keeps rl-zoo's own loading.

    Returns
    -------
    callable
        Puts rl-zoo's methods back.
    """
    import os

    from rl_zoo3.exp_manager import ExperimentManager
    from rl_zoo3.utils import ALGOS

    from sb3_satgraph.safe_load import load_for_training, refuse_pickle_file

    original_load, original_normalize = (
        ExperimentManager._load_pretrained_agent,
        ExperimentManager._maybe_normalize,
    )
    if trust_pickle:
        return lambda: None

    def load_pretrained_agent(self: Any, hyperparams: dict[str, Any], env: Any) -> Any:
        # rl-zoo's _load_pretrained_agent, with the safe loader in place of SB3's load.
        print("Loading pretrained agent")
        hyperparams.pop("policy", None)
        hyperparams.pop("policy_kwargs", None)
        folder = os.path.dirname(self.trained_agent)
        refuse_pickle_file(os.path.join(folder, "replay_buffer.pkl"), False, "a replay buffer")
        return load_for_training(
            ALGOS[self.algo],
            self.trained_agent,
            trust_pickle=False,
            env=env,
            seed=self.seed,
            tensorboard_log=self.tensorboard_log,
            verbose=self.verbose,
            device=self.device,
            **hyperparams,
        )

    def maybe_normalize(self: Any, env: Any, eval_env: bool) -> Any:
        stats = os.path.join(
            os.path.dirname(self.trained_agent), str(self.env_name), "vecnormalize.pkl"
        )
        refuse_pickle_file(stats, False, "VecNormalize statistics")
        return original_normalize(self, env, eval_env)

    ExperimentManager._load_pretrained_agent = load_pretrained_agent  # type: ignore[method-assign]
    ExperimentManager._maybe_normalize = maybe_normalize  # type: ignore[method-assign]

    def restore() -> None:
        ExperimentManager._load_pretrained_agent = original_load  # type: ignore[method-assign]
        ExperimentManager._maybe_normalize = original_normalize  # type: ignore[method-assign]

    return restore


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
    "SAMPLED_GNNS",
    "check_resume_env",
    "continue_step_count",
    "default_config",
    "resolve_config",
    "latest_checkpoint",
    "register_with_zoo",
    "use_safe_pretrained_agent",
    "use_team_vec_env",
]
