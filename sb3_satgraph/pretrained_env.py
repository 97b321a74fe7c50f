"""The Gymnasium env that a shipped or saved model was made for.

A model reads the node columns it was trained with: the shipped ``hetero-*`` models read
three extra channels (``belief_mass``, ``view_gain``, ``reach_gain``) that a plain
``gym.make("SATGraph-SAT-v0")`` does not produce, and a team model plays a team env.
:func:`make_pretrained_env` builds the env from what the model records: the ``.json``
beside it (:mod:`sb3_satgraph.pretrained`) where there is one, else the readable
(JSON, never unpickled) policy options inside the SB3 ``.zip``.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym

#: Env of a saved model that records none: a team model plays the team env.
DEFAULT_ENV_ID = "SATGraph-SAT-v0"
DEFAULT_TEAM_ENV_ID = "SATGraph-Team-v0"
#: Reward weights of the env; a model trained with others records them in its ``.json``.
_REWARD_WEIGHTS = ("w_search", "w_track")


def _model_file(name: str | os.PathLike[str]) -> Path:
    """The ``.zip`` of a shipped model's name, or the saved model at a path."""
    from sb3_satgraph.pretrained import model_path

    text = os.fspath(name)
    if isinstance(name, str) and not text.endswith(".zip") and "/" not in text:
        return model_path(text)  # raises, listing the shipped models
    path = Path(text)
    if not path.is_file():
        raise ValueError(f"name={text!r}: no such model file; give a shipped name or a .zip")
    return path


def _readable_policy_kwargs(path: Path) -> dict[str, Any]:
    """The JSON-readable policy options saved in an SB3 zip (no unpickling)."""
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as error:
        raise ValueError(f"name={os.fspath(path)!r} is not a saved SB3 model: {error}") from None
    kwargs = data.get("policy_kwargs") if isinstance(data, dict) else None
    if not isinstance(kwargs, dict):
        return {}
    return {key: value for key, value in kwargs.items() if not key.startswith(":")}


def pretrained_env_kwargs(name: str | os.PathLike[str]) -> tuple[str, dict[str, Any]]:
    """The env id and options a model was made for (what :func:`make_pretrained_env` uses).

    Parameters
    ----------
    name : str or os.PathLike
        A shipped model's name (``"sat"``, ``"hetero-sat-team"``, ...; see
        :func:`sb3_satgraph.pretrained.available_models`) or a saved model's ``.zip``.

    Returns
    -------
    tuple of (str, dict)
        The registered env id and its keyword options: ``observation_channels``, and
        ``num_robots``, ``team_aware_channels``, the reward weights or other world options
        (the ``.json``'s ``env_kwargs``, e.g. ``grid_size``) where the model records them.

    Raises
    ------
    ValueError
        If ``name`` is neither a shipped model nor a readable SB3 ``.zip``.
    """
    path = _model_file(name)
    meta_path = path.with_suffix(".json")
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    policy = _readable_policy_kwargs(path)
    team = bool(policy.get("team_column", meta.get("team_column", False)))
    env_id = meta.get("env_id") or (DEFAULT_TEAM_ENV_ID if team else DEFAULT_ENV_ID)
    channels = policy.get("observation_channels", meta.get("observation_channels")) or []
    kwargs: dict[str, Any] = {"observation_channels": list(channels)}
    if "num_robots" in meta:
        kwargs["num_robots"] = int(meta["num_robots"])
    if policy.get("team_aware_channels"):
        kwargs["team_aware_channels"] = True
    # World options the model was trained with where they are not its env id's defaults
    # (a team model trained on 21x21 maps needs that padding to be fed by ``predict``).
    for key, value in meta.get("env_kwargs", {}).items():
        kwargs[key] = tuple(value) if isinstance(value, list) else value
    for key in _REWARD_WEIGHTS:
        # Only weights other than the env's default of 1: the thesis's models record 1.
        if meta.get(key, 1.0) != 1.0:
            kwargs[key] = float(meta[key])
    return env_id, kwargs


def make_pretrained_env(name: str | os.PathLike[str], **overrides: Any) -> gym.Env:
    """The Gymnasium env a shipped model (or a saved ``.zip``) was made for.

    Its observation has the node columns the model reads (its ``observation_channels``,
    and the team column for a team model), so ``model.predict(obs)`` and
    ``model.policy.predict_graph(obs)`` accept it.

    Parameters
    ----------
    name : str or os.PathLike
        A shipped model's name (``"sat"``, ``"search"``, ``"track"``, ``"hetero-sat"``,
        ``"gcn-sat"``, ``"hetero-sat-team"``, ...) or the path of a saved ``.zip``. A
        ``.zip`` without a ``.json`` beside it records no env id: it gets
        ``SATGraph-SAT-v0`` (``SATGraph-Team-v0`` for a team model) unless ``env_id`` is
        given.
    **overrides
        ``env_id`` (another registered SATGraph id), and any env option (``grid_size``,
        ``num_targets``, ``render_mode``, ...), which replaces the model's. Changing
        ``observation_channels`` makes an env the model cannot read.

    Returns
    -------
    gymnasium.Env
        ``gym.make(env_id, **options)``, wrapped as Gymnasium wraps registered envs.

    Raises
    ------
    ValueError
        If ``name`` is neither a shipped model nor a readable SB3 ``.zip``, or an option
        is invalid for the env.

    Examples
    --------
    >>> import sb3_satgraph
    >>> env = sb3_satgraph.make_pretrained_env("sat")
    >>> model = sb3_satgraph.load_pretrained("sat")
    >>> obs, info = env.reset(seed=0)
    >>> action, _ = model.predict(obs, deterministic=True)
    """
    env_id, kwargs = pretrained_env_kwargs(name)
    env_id = overrides.pop("env_id", env_id)
    if not isinstance(env_id, str):
        raise ValueError(f"env_id must be a registered SATGraph id (a str), got {env_id!r}")
    return gym.make(env_id, **{**kwargs, **overrides})
