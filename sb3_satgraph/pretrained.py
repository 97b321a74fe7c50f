"""The models shipped in ``sb3_satgraph/models/``: list, load and describe them.

Each ``<gnn>-<task>[-<variant>].zip`` has a ``.json`` beside it with the config, seed,
steps, wall-clock and git commit that made it (``scripts/train_pretrained.py``).

This module is the one owner of that contract: :func:`load_model` is the only place
that decides between ``PPO`` and ``MaskablePPO``, and :func:`read_metadata` /
:func:`write_metadata` the only reader and writer of the ``.json``.
"""

from __future__ import annotations

import base64
import json
import os
import zipfile
from pathlib import Path
from typing import Any

MODELS_DIR = Path(__file__).resolve().parent / "models"

#: Short names: the task alone means our policy (``gnn="hetero"``).
_ALIASES = {"sat": "hetero-sat", "search": "hetero-search", "track": "hetero-track"}

#: ``algo`` of the metadata (rl-zoo's names) for models trained with ``MaskablePPO``.
_MASKABLE_ALGO = "ppo_mask"


def available_models() -> dict[str, dict[str, Any]]:
    """Name -> metadata of every shipped model."""
    out = {}
    for meta in sorted(MODELS_DIR.glob("*.json")):
        if meta.with_suffix(".zip").is_file():
            out[meta.stem] = read_metadata(meta)
    return out


def model_path(name: str) -> Path:
    """Path of a shipped model's ``.zip``.

    Raises
    ------
    ValueError
        If no model of that name ships, listing those that do.
    """
    name = _ALIASES.get(name, name)
    path = MODELS_DIR / f"{name}.zip"
    if not path.is_file():
        known = sorted(available_models()) or ["(none)"]
        raise ValueError(f"no pretrained model {name!r}; available: {', '.join(known)}")
    return path


def _metadata_path(path_or_name: str | os.PathLike[str]) -> Path:
    """The ``.json`` of a model given as a path (``.zip`` or ``.json``) or a shipped name."""
    # A bare string without a suffix or separator is a shipped name, as in load_pretrained.
    text = os.fspath(path_or_name)
    if not isinstance(path_or_name, str) or text.endswith((".zip", ".json")) or "/" in text:
        return Path(text).with_suffix(".json")
    return model_path(text).with_suffix(".json")


def read_metadata(path_or_name: str | os.PathLike[str]) -> dict[str, Any]:
    """The metadata ``.json`` of a model.

    Parameters
    ----------
    path_or_name : str or os.PathLike
        The model's ``.zip``, its ``.json``, or the name of a shipped model
        (``"sat"``, ``"gcn-sat"``, ...).

    Returns
    -------
    dict
        The metadata as written by :func:`write_metadata`.

    Raises
    ------
    FileNotFoundError
        If the model has no ``.json`` beside it.
    ValueError
        If ``path_or_name`` is neither a path nor a shipped model's name.
    """
    return json.loads(_metadata_path(path_or_name).read_text())


def write_metadata(zip_path: str | os.PathLike[str], meta: dict[str, Any]) -> Path:
    """Write ``meta`` as the ``.json`` beside the model ``zip_path``.

    The file is replaced atomically, so an evaluation listing the models never reads a
    half-written one.

    Parameters
    ----------
    zip_path : str or os.PathLike
        The model's ``.zip`` (it need not exist yet).
    meta : dict
        JSON-serialisable metadata; written as given, with indent 2 and a trailing
        newline.

    Returns
    -------
    pathlib.Path
        The ``.json`` written.
    """
    path = Path(zip_path).with_suffix(".json")
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(meta, indent=2) + "\n")
    os.replace(tmp, path)
    return path


def _is_maskable_zip(path: Path) -> bool:
    """Whether the policy class saved in the SB3 zip ``path`` is a maskable policy."""
    import cloudpickle
    from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy

    with zipfile.ZipFile(path) as archive:
        data = json.loads(archive.read("data"))
    serialized = data.get("policy_class", {}).get(":serialized:")
    if serialized is None:
        return False
    policy_class = cloudpickle.loads(base64.b64decode(serialized.encode()))
    return isinstance(policy_class, type) and issubclass(policy_class, MaskableActorCriticPolicy)


def load_model(path: str | os.PathLike[str], device: str = "cpu", **kwargs: Any) -> Any:
    """Load a saved SB3 model of a SATGraph policy, ``PPO`` or ``MaskablePPO``.

    The algorithm is the ``algo`` of the ``.json`` beside the zip when there is one
    (``"ppo_mask"`` means ``MaskablePPO``), else it follows the policy class saved in
    the zip: loading with the wrong class fails or, worse, silently drops the mask.

    Parameters
    ----------
    path : str or os.PathLike
        The model's ``.zip``.
    device : str
        Torch device of the loaded policy.
    **kwargs
        Passed on to ``load``.

    Returns
    -------
    stable_baselines3.PPO or sb3_contrib.MaskablePPO
        The model with its policy.
    """
    import sb3_satgraph.policies  # noqa: F401  (the policy classes the zip refers to)

    path = Path(path)
    meta_path = path.with_suffix(".json")
    if meta_path.is_file():
        maskable = read_metadata(meta_path).get("algo") == _MASKABLE_ALGO
    else:
        maskable = _is_maskable_zip(path)
    if maskable:
        from sb3_contrib import MaskablePPO as algo
    else:
        from stable_baselines3 import PPO as algo
    return algo.load(path, device=device, **kwargs)


def load_pretrained(name: str, device: str = "cpu", **kwargs: Any) -> Any:
    """Load a shipped model (``"sat"``, ``"search"``, ``"track"``, ``"gcn-sat"``, ...).

    Returns the SB3 algorithm (``PPO`` or ``MaskablePPO``) with its policy; act with
    ``model.predict(obs)`` on 15x15 envs or ``model.policy.predict_graph(obs)`` on any size.
    """
    return load_model(model_path(name), device=device, **kwargs)
