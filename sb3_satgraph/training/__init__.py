"""Training glue: rl-zoo3 registration, callbacks and checkpoint resumption."""

from sb3_satgraph.training.callbacks import EpisodeInfoCallback
from sb3_satgraph.training.zoo import (
    EPISODE_INFO_KEYS,
    default_config,
    latest_checkpoint,
    register_with_zoo,
    use_team_vec_env,
)

__all__ = [
    "EPISODE_INFO_KEYS",
    "EpisodeInfoCallback",
    "default_config",
    "latest_checkpoint",
    "register_with_zoo",
    "use_team_vec_env",
]
