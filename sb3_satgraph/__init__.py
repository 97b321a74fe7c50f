"""sb3-satgraph: search and track of moving targets on graphs, for Stable-Baselines3.

Importing the package registers the ``SATGraph-*`` Gymnasium environments (cheaply: the
policy, torch and the baselines load only when used).
"""

from typing import Any

from sb3_satgraph.envs import ENV_IDS, SATGraphEnv, register_envs
from sb3_satgraph.version import __version__

register_envs()


def load_pretrained(name: str, device: str = "cpu", **kwargs: Any):
    """Load a shipped model by name (``"sat"``, ``"search"``, ``"track"``, ``"gcn-sat"``, ...).

    See :func:`sb3_satgraph.pretrained.load_pretrained`.
    """
    from sb3_satgraph.pretrained import load_pretrained as load

    return load(name, device=device, **kwargs)


def make_pretrained_env(name: str, **overrides: Any):
    """The Gymnasium env a shipped model (``"sat"``, ...) or a saved ``.zip`` was made for.

    See :func:`sb3_satgraph.pretrained_env.make_pretrained_env`.
    """
    from sb3_satgraph.pretrained_env import make_pretrained_env as make

    return make(name, **overrides)


__all__ = [
    "ENV_IDS",
    "SATGraphEnv",
    "__version__",
    "load_pretrained",
    "make_pretrained_env",
    "register_envs",
]
