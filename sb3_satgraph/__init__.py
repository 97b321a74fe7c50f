"""sb3-satgraph: search and track of moving targets on graphs, for Stable-Baselines3.

Importing the package registers the ``SATGraph-*`` Gymnasium environments.
"""

from sb3_satgraph.envs import ENV_IDS, SATGraphEnv, register_envs
from sb3_satgraph.version import __version__

register_envs()

__all__ = ["ENV_IDS", "SATGraphEnv", "__version__", "register_envs"]
