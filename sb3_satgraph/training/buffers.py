"""A rollout buffer that decodes the rollout's graphs once, for PPO's many minibatches.

PPO reads every rollout sample ``n_epochs`` times in random minibatches. SB3's
``DictRolloutBuffer`` indexes the padded observation arrays for each minibatch, and the
policy then decodes them into a graph. :class:`GraphRolloutBuffer` decodes the whole rollout
once (:class:`~sb3_satgraph.policies.decode.DecodedRollout`) when the first minibatch is
drawn. It hands the policy rollout indices instead of arrays, and the policy assembles
each minibatch's graph from the decoded rollout. The minibatches, and so the updates, are
the same as with ``DictRolloutBuffer``: SB3 draws the same permutation, and the graph
equals the decoded arrays.

Use it with :class:`~sb3_satgraph.policies.SATGraphPolicy`:
``PPO(SATGraphPolicy, env, rollout_buffer_class=GraphRolloutBuffer)``, and
:class:`MaskableGraphRolloutBuffer` with ``MaskablePPO``. The zoo configs set them
(``rollout_buffer_class``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib.common.maskable.buffers import (
    MaskableDictRolloutBuffer,
    MaskableDictRolloutBufferSamples,
)
from stable_baselines3.common.buffers import DictRolloutBuffer
from stable_baselines3.common.type_aliases import DictRolloutBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from sb3_satgraph.envs.observation import OBSERVATION_KEYS
from sb3_satgraph.policies.decode import ROLLOUT_SAMPLES, DecodedRollout, RolloutSamples


class _DecodesRolloutOnce:
    """What both graph buffers share: the checks, the decoded rollout and its reset."""

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        *args: Any,
        **kwargs: Any,
    ) -> None:
        name = type(self).__name__
        if not isinstance(observation_space, spaces.Dict) or set(observation_space.spaces) != set(
            OBSERVATION_KEYS
        ):
            raise ValueError(
                f"{name} needs a SATGraph env's padded graph observation (keys "
                f"{OBSERVATION_KEYS}), got {observation_space}; use SB3's own buffer for "
                "other observations"
            )
        super().__init__(buffer_size, observation_space, action_space, device, *args, **kwargs)
        if self.device.type != "cpu":
            raise ValueError(
                f"{name} decodes on the CPU; got device={self.device}. Train on the CPU, "
                "or use SB3's own buffer"
            )

    def reset(self) -> None:
        super().reset()
        self.decoded: DecodedRollout | None = None

    def _rollout_samples(self, batch_inds: np.ndarray) -> dict[str, RolloutSamples]:
        """The minibatch's observations: indices into the rollout, decoded once."""
        if self.decoded is None:  # the first minibatch of this rollout, after flattening
            self.decoded = DecodedRollout(
                {key: th.as_tensor(value) for key, value in self.observations.items()}
            )
        return {ROLLOUT_SAMPLES: RolloutSamples(self.decoded, th.as_tensor(batch_inds))}


class GraphRolloutBuffer(_DecodesRolloutOnce, DictRolloutBuffer):
    """``DictRolloutBuffer`` whose minibatches are rollout indices into a decoded rollout.

    Parameters are those of :class:`stable_baselines3.common.buffers.DictRolloutBuffer`;
    ``observation_space`` must be a SATGraph env's padded graph ``Dict`` and ``device``
    the CPU.
    """

    def _get_samples(
        self, batch_inds: np.ndarray, env: VecNormalize | None = None
    ) -> DictRolloutBufferSamples:
        return DictRolloutBufferSamples(
            observations=self._rollout_samples(batch_inds),
            actions=self.to_torch(self.actions[batch_inds].astype(np.float32, copy=False)),
            old_values=self.to_torch(self.values[batch_inds].flatten()),
            old_log_prob=self.to_torch(self.log_probs[batch_inds].flatten()),
            advantages=self.to_torch(self.advantages[batch_inds].flatten()),
            returns=self.to_torch(self.returns[batch_inds].flatten()),
        )


class MaskableGraphRolloutBuffer(_DecodesRolloutOnce, MaskableDictRolloutBuffer):
    """:class:`GraphRolloutBuffer` for sb3-contrib's ``MaskablePPO`` (with
    :class:`~sb3_satgraph.policies.MaskableSATGraphPolicy`); parameters are those of
    ``MaskableDictRolloutBuffer``."""

    def _get_samples(  # type: ignore[override]
        self, batch_inds: np.ndarray, env: VecNormalize | None = None
    ) -> MaskableDictRolloutBufferSamples:
        return MaskableDictRolloutBufferSamples(
            observations=self._rollout_samples(batch_inds),
            actions=self.to_torch(self.actions[batch_inds]),
            old_values=self.to_torch(self.values[batch_inds].flatten()),
            old_log_prob=self.to_torch(self.log_probs[batch_inds].flatten()),
            advantages=self.to_torch(self.advantages[batch_inds].flatten()),
            returns=self.to_torch(self.returns[batch_inds].flatten()),
            action_masks=self.to_torch(self.action_masks[batch_inds].reshape(-1, self.mask_dims)),
        )
