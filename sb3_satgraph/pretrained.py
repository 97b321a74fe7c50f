"""The models shipped in ``sb3_satgraph/models/``: list, load and describe them.

Each ``<gnn>-<task>[-<variant>].zip`` has a ``.json`` beside it with the config, seed,
steps, wall-clock and git commit that made it (``scripts/train_pretrained.py``).

This module is the one owner of that contract: :func:`load_model` is the only place
that loads a model to act (safely, without unpickling: :mod:`sb3_satgraph.safe_load`),
and :func:`read_metadata` / :func:`write_metadata` the only reader and writer of the
``.json``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

MODELS_DIR = Path(__file__).resolve().parent / "models"

#: Short names: the task alone means our policy (``gnn="hetero"``).
_ALIASES = {"sat": "hetero-sat", "search": "hetero-search", "track": "hetero-track"}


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
        If no model of that name ships, listing those that do, or if the name is not a
        plain name (a path: ``../x``, ``/abs/x``, ``a/b``), which could reach a file
        outside ``models/``.
    """
    name = _ALIASES.get(name, name)
    # A shipped name is one file name of models/; load_model takes any other path.
    if (
        not isinstance(name, str)
        or not name
        or name in (".", "..")
        or "/" in name
        or "\\" in name
        or "\0" in name
        or Path(name).is_absolute()
    ):
        raise ValueError(
            f"name must be the name of a shipped model (no folders), got {name!r}; load "
            "another file with sb3_satgraph.pretrained.load_model(path)"
        )
    path = MODELS_DIR / f"{name}.zip"
    if path.resolve().parent != MODELS_DIR.resolve() or not path.is_file():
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


def load_model(
    path: str | os.PathLike[str],
    device: str = "cpu",
    trust_pickle: bool = False,
    **kwargs: Any,
) -> Any:
    """Load a saved SB3 model of a SATGraph policy, ``PPO`` or ``MaskablePPO``, to act.

    Nothing in the file is unpickled (:mod:`sb3_satgraph.safe_load`,
    docs/security.md): the policy class must be one of ours, which also picks the
    algorithm (a ``MaskableSATGraphPolicy`` is a ``MaskablePPO`` model, so the mask is
    never dropped), the spaces are rebuilt from the saved env settings and the weights
    load with ``torch.load(weights_only=True)``.

    Parameters
    ----------
    path : str or os.PathLike
        The model's ``.zip``.
    device : str
        Torch device of the loaded policy.
    trust_pickle : bool
        Load with SB3's own ``load``, which unpickles the file's ``data`` (and so runs
        whatever code it holds): only for files of a source you trust, e.g. to keep the
        training state that the safe path leaves out.
    **kwargs
        Passed on to the loader (attributes set on the model, as for SB3's ``load``).

    Returns
    -------
    stable_baselines3.PPO or sb3_contrib.MaskablePPO
        The model with its policy.

    Raises
    ------
    ValueError
        One line naming the file if it is not a SATGraph model (empty, truncated, another
        policy, a policy class outside the allow-list).
    """
    from sb3_satgraph.safe_load import algorithm_class, read_model_zip, safe_load

    if trust_pickle:
        algo = algorithm_class(read_model_zip(path).algo)
        return algo.load(path, device=device, **kwargs)
    return safe_load(path, device=device, **kwargs)


def load_pretrained(name: str, device: str = "cpu", **kwargs: Any) -> Any:
    """Load a shipped model (``"sat"``, ``"search"``, ``"track"``, ``"gcn-sat"``, ...).

    Returns the SB3 algorithm (``PPO`` or ``MaskablePPO``) with its policy; act with
    ``model.predict(obs)`` on 15x15 envs or ``model.policy.predict_graph(obs)`` on any size.
    """
    return load_model(model_path(name), device=device, **kwargs)
