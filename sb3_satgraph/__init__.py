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


__all__ = ["ENV_IDS", "SATGraphEnv", "__version__", "load_pretrained", "register_envs"]
