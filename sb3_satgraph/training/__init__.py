"""Training glue: rl-zoo3 registration, callbacks and checkpoint resumption.

The rl-zoo3 experiment manager of ``satgraph-train``
(:mod:`sb3_satgraph.training.experiment`) is not imported here: it imports rl-zoo3 and
Optuna at the top.
"""

from sb3_satgraph.training.callbacks import EpisodeInfoCallback
from sb3_satgraph.training.zoo import (
    EPISODE_INFO_KEYS,
    default_config,
    latest_checkpoint,
    register_with_zoo,
)

__all__ = [
    "EPISODE_INFO_KEYS",
    "EpisodeInfoCallback",
    "default_config",
    "latest_checkpoint",
    "register_with_zoo",
]
