"""The models shipped in ``sb3_satgraph/models/``: list and load them by name.

Each ``<gnn>-<task>[-<variant>].zip`` has a ``.json`` beside it with the config, seed,
steps, wall-clock and git commit that made it (``scripts/train_pretrained.py``).
"""

from __future__ import annotations

import json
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
            out[meta.stem] = json.loads(meta.read_text())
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


def load_pretrained(name: str, device: str = "cpu", **kwargs: Any):
    """Load a shipped model (``"sat"``, ``"search"``, ``"track"``, ``"gcn-sat"``, ...).

    Returns the SB3 algorithm (``PPO`` or ``MaskablePPO``) with its policy; act with
    ``model.predict(obs)`` on 15x15 envs or ``model.policy.predict_graph(obs)`` on any size.
    """
    path = model_path(name)
    meta = json.loads(path.with_suffix(".json").read_text())
    if meta.get("algo") == "ppo_mask":
        from sb3_contrib import MaskablePPO as algo
    else:
        from stable_baselines3 import PPO as algo
    import sb3_satgraph.policies  # noqa: F401  (the policy classes the zip refers to)

    return algo.load(path, device=device, **kwargs)
