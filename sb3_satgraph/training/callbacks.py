"""Callbacks for training runs."""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

#: ``info`` entries logged at the end of every episode (monitor CSV and TensorBoard).
EPISODE_INFO_KEYS = ("search_entropy", "track_entropy", "n_discovered", "num_targets")


class EpisodeInfoCallback(BaseCallback):
    """Log the final search entropy, track entropy and discoveries of every episode.

    Values go to SB3's logger as ``episode/<key>`` means (TensorBoard, stdout, CSV), plus
    ``episode/fraction_discovered``; the monitor CSV gets them through the Monitor's
    ``info_keywords`` (see ``zoo_configs/ppo.yml``).
    """

    def _on_step(self) -> bool:
        for done, info in zip(self.locals["dones"], self.locals["infos"], strict=True):
            if not done:
                continue
            for key in EPISODE_INFO_KEYS:
                if key in info:
                    self.logger.record_mean(f"episode/{key}", float(info[key]))
            if info.get("num_targets"):
                fraction = info["n_discovered"] / info["num_targets"]
                self.logger.record_mean("episode/fraction_discovered", float(np.float64(fraction)))
        return True
