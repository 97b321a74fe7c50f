"""PPO anchored to its starting policy: a KL penalty towards a frozen copy, and a critic warm-up.

PPO fine-tuning of a cloned policy with ``zoo_configs/ppo_finetune.yml`` (step size 1e-4,
clip 0.1, ``target_kl`` 0.01) hardly moves it. :class:`AnchoredPPO` lets a larger step
size and clip range be used safely by adding to PPO's loss

    ``kl_anchor_coef * mean over the minibatch of KL(pi_anchor(.|s) || pi(.|s))``

where ``pi_anchor`` is a frozen copy of the policy training started from (the cloned
model), evaluated on the same observations as ``pi``. PPO's clip bounds how far one
update moves from the *previous* policy; the anchor bounds how far the whole run drifts
from the start, so the policy is free to move where the advantages agree and is pulled
back where they are noise. ``critic_warmup_updates`` first trains only the parameters that
the action logits do not read (the critic's own layers and SB3's value head) for that many
rollouts, so the critic fits PPO's returns before the policy moves on its advantages.

``train`` is SB3's ``PPO.train`` (stable-baselines3 2.x) re-written with the extra term;
with ``kl_anchor_coef=0`` and ``critic_warmup_updates=0`` it makes the same updates as
``PPO`` (the anchor is not evaluated). It works with
:class:`~sb3_satgraph.training.buffers.GraphRolloutBuffer`: the anchor reads the same
decoded minibatch. rl-zoo knows it as ``--algo ppo_anchor``
(:func:`~sb3_satgraph.training.zoo.register_with_zoo`; ``zoo_configs/ppo_anchor.yml``).

The anchor is the policy of ``anchor_path`` (a model file, read with the safe loader) if
given, else a deep copy of the policy taken when ``learn`` first runs. ``satgraph-train
--algo ppo_anchor -i MODEL.zip`` sets ``anchor_path`` to ``MODEL.zip`` when the loaded
model has none; the path is saved with every checkpoint, so ``--resume`` keeps anchoring
to the cloned model, not to the checkpoint.
"""

from __future__ import annotations

import copy
import inspect
import os
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.utils import explained_variance
from torch.nn import functional as F


def _check_options(kl_anchor_coef: Any, critic_warmup_updates: Any, anchor_path: Any) -> None:
    """Raise ``ValueError`` naming the option for a bad value."""
    if (
        isinstance(kl_anchor_coef, bool)
        or not isinstance(kl_anchor_coef, (int, float, np.integer, np.floating))
        or not np.isfinite(kl_anchor_coef)
        or kl_anchor_coef < 0
    ):
        raise ValueError(f"kl_anchor_coef must be a finite number >= 0, got {kl_anchor_coef!r}")
    if (
        isinstance(critic_warmup_updates, bool)
        or not isinstance(critic_warmup_updates, (int, np.integer))
        or critic_warmup_updates < 0
    ):
        raise ValueError(
            f"critic_warmup_updates must be an integer >= 0 (rollouts), got "
            f"{critic_warmup_updates!r}"
        )
    if anchor_path is not None and not isinstance(anchor_path, (str, os.PathLike)):
        raise ValueError(f"anchor_path must be a model file path or None, got {anchor_path!r}")


def categorical_kl(anchor_logits: th.Tensor, logits: th.Tensor) -> th.Tensor:
    """``KL(softmax(anchor_logits) || softmax(logits))`` per row, ``(B,)``.

    Masked directions carry a large negative finite logit: their anchor probability is 0
    and they add nothing (never ``0 * inf``).
    """
    log_q = th.log_softmax(anchor_logits, dim=-1)
    log_p = th.log_softmax(logits, dim=-1)
    q = log_q.exp()
    terms = th.where(q > 0, q * (log_q - log_p), th.zeros_like(q))
    return terms.sum(dim=-1)


class AnchoredPPO(PPO):
    """:class:`stable_baselines3.PPO` with a KL penalty towards a frozen anchor policy.

    Parameters
    ----------
    *args, **kwargs
        Those of ``PPO``.
    kl_anchor_coef : float
        Weight of ``KL(pi_anchor || pi)`` (mean over the minibatch) in the loss; 0 turns
        the penalty off. Must be >= 0.
    critic_warmup_updates : int
        For this many rollouts (calls of ``train``) from the start of training, update
        only the parameters the action logits do not depend on (the critic); the policy
        stays as it is. Must be >= 0.
    anchor_path : str, optional
        A model file whose policy is the anchor (e.g. the cloned model); default: a copy of
        this model's policy when ``learn`` first runs.

    Attributes
    ----------
    anchor_policy : SATGraphPolicy or None
        The frozen anchor (built by :meth:`build_anchor`); not saved with the model.
    warmup_done : int
        Rollouts of critic warm-up done in this run (saved, so a resumed run does not
        repeat it; a fresh ``learn`` call starts it at 0).

    Raises
    ------
    ValueError
        For a negative or non-numeric ``kl_anchor_coef`` or ``critic_warmup_updates``, or
        an ``anchor_path`` that is not a path, naming the option.
    """

    def __init__(
        self,
        *args: Any,
        kl_anchor_coef: float = 0.0,
        critic_warmup_updates: int = 0,
        anchor_path: str | None = None,
        **kwargs: Any,
    ) -> None:
        _check_options(kl_anchor_coef, critic_warmup_updates, anchor_path)
        self.kl_anchor_coef = float(kl_anchor_coef)
        self.critic_warmup_updates = int(critic_warmup_updates)
        self.anchor_path = None if anchor_path is None else os.fspath(anchor_path)
        self.warmup_done = 0
        self.anchor_policy: Any = None
        super().__init__(*args, **kwargs)

    def _setup_model(self) -> None:
        # Also reached by load(), which sets the options as attributes without __init__.
        _check_options(self.kl_anchor_coef, self.critic_warmup_updates, self.anchor_path)
        self.kl_anchor_coef = float(self.kl_anchor_coef)
        self.critic_warmup_updates = int(self.critic_warmup_updates)
        super()._setup_model()
        self.anchor_policy = None

    def _excluded_save_params(self) -> list[str]:
        # The anchor is a module: pickled into the file it would make the model one the
        # safe loader refuses. anchor_path (plain text) is saved instead.
        return [*super()._excluded_save_params(), "anchor_policy"]

    def build_anchor(self) -> Any:
        """The frozen anchor policy: ``anchor_path``'s policy, or a copy of the current one."""
        if self.anchor_path is not None:
            from sb3_satgraph.safe_load import build_model, read_model_zip

            anchor = build_model(read_model_zip(self.anchor_path), device=str(self.device)).policy
            own = {name: p.shape for name, p in self.policy.named_parameters()}
            theirs = {name: p.shape for name, p in anchor.named_parameters()}
            if own != theirs:
                raise ValueError(
                    f"anchor_path {self.anchor_path}: its policy's network differs from this "
                    "model's (another gnn, width or observation_channels)"
                )
        else:
            anchor = copy.deepcopy(self.policy)
        anchor.set_training_mode(False)
        for parameter in anchor.parameters():
            parameter.requires_grad_(False)
        return anchor

    def learn(
        self,
        total_timesteps: int,
        callback: Any = None,
        log_interval: int = 1,
        tb_log_name: str = "PPO",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> AnchoredPPO:
        """PPO's ``learn``; a fresh run (``reset_num_timesteps``) starts its critic
        warm-up again, a continued one (``--resume``) goes on with the count it saved."""
        if reset_num_timesteps:
            self.warmup_done = 0
        if self.anchor_policy is None and self.kl_anchor_coef > 0:
            self.anchor_policy = self.build_anchor()
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def anchor_kl(self, observations: Any) -> th.Tensor:
        """Mean ``KL(pi_anchor || pi)`` over a batch of observations (no gradient)."""
        if self.anchor_policy is None:
            self.anchor_policy = self.build_anchor()
        with th.no_grad():
            logits = self._actor_logits(self.policy, observations)
            return categorical_kl(
                self._actor_logits(self.anchor_policy, observations), logits
            ).mean()

    @staticmethod
    def _actor_logits(policy: Any, observations: Any) -> th.Tensor:
        features = policy.extract_features(observations, policy.pi_features_extractor)
        return policy.action_net(policy.mlp_extractor.forward_actor(features))

    def _critic_only_parameters(self, observations: Any) -> list[th.nn.Parameter]:
        """The parameters the action logits do not read (found by autograd, not by name)."""
        named = [p for p in self.policy.parameters() if p.requires_grad]
        logits = self._actor_logits(self.policy, observations)
        grads = th.autograd.grad(logits.sum(), named, allow_unused=True)
        return [p for p, g in zip(named, grads, strict=True) if g is None]

    def _evaluate(self, observations: Any, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        """``policy.evaluate_actions`` step by step, keeping the action logits."""
        policy = self.policy
        features = policy.extract_features(observations)
        if policy.share_features_extractor:
            latent_pi, latent_vf = policy.mlp_extractor(features)
        else:
            pi_features, vf_features = features
            latent_pi = policy.mlp_extractor.forward_actor(pi_features)
            latent_vf = policy.mlp_extractor.forward_critic(vf_features)
        distribution = policy._get_action_dist_from_latent(latent_pi)
        log_prob = distribution.log_prob(actions)
        values = policy.value_net(latent_vf)
        entropy = distribution.entropy()
        logits = policy.action_net(latent_pi)
        return values, log_prob, entropy, logits

    def train(self) -> None:
        """SB3's ``PPO.train`` with the anchor term and the critic warm-up."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)  # type: ignore[operator]
        if self.clip_range_vf is not None:
            clip_range_vf = self.clip_range_vf(self._current_progress_remaining)  # type: ignore[operator]

        warmup = self.warmup_done < self.critic_warmup_updates
        anchored = self.kl_anchor_coef > 0 and not warmup
        if anchored and self.anchor_policy is None:
            self.anchor_policy = self.build_anchor()
        critic_params: list[th.nn.Parameter] | None = None

        entropy_losses = []
        pg_losses, value_losses = [], []
        clip_fractions = []
        anchor_kls = []

        continue_training = True
        for epoch in range(self.n_epochs):
            approx_kl_divs = []
            for rollout_data in self.rollout_buffer.get(self.batch_size):
                actions = rollout_data.actions
                if isinstance(self.action_space, spaces.Discrete):
                    actions = rollout_data.actions.long().flatten()

                if warmup and critic_params is None:
                    critic_params = self._critic_only_parameters(rollout_data.observations)
                values, log_prob, entropy, logits = self._evaluate(
                    rollout_data.observations, actions
                )
                values = values.flatten()
                advantages = rollout_data.advantages
                if self.normalize_advantage and len(advantages) > 1:
                    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)

                ratio = th.exp(log_prob - rollout_data.old_log_prob)
                policy_loss_1 = advantages * ratio
                policy_loss_2 = advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)
                policy_loss = -th.min(policy_loss_1, policy_loss_2).mean()

                pg_losses.append(policy_loss.item())
                clip_fraction = th.mean((th.abs(ratio - 1) > clip_range).float()).item()
                clip_fractions.append(clip_fraction)

                if self.clip_range_vf is None:
                    values_pred = values
                else:
                    values_pred = rollout_data.old_values + th.clamp(
                        values - rollout_data.old_values, -clip_range_vf, clip_range_vf
                    )
                value_loss = F.mse_loss(rollout_data.returns, values_pred)
                value_losses.append(value_loss.item())

                if entropy is None:
                    entropy_loss = -th.mean(-log_prob)
                else:
                    entropy_loss = -th.mean(entropy)
                entropy_losses.append(entropy_loss.item())

                if warmup:
                    loss = self.vf_coef * value_loss
                else:
                    loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss
                if anchored:
                    with th.no_grad():
                        anchor_logits = self._actor_logits(
                            self.anchor_policy, rollout_data.observations
                        )
                    kl = categorical_kl(anchor_logits, logits).mean()
                    anchor_kls.append(kl.item())
                    loss = loss + self.kl_anchor_coef * kl

                with th.no_grad():
                    log_ratio = log_prob - rollout_data.old_log_prob
                    approx_kl_div = th.mean((th.exp(log_ratio) - 1) - log_ratio).cpu().numpy()
                    approx_kl_divs.append(approx_kl_div)

                if self.target_kl is not None and approx_kl_div > 1.5 * self.target_kl:
                    continue_training = False
                    if self.verbose >= 1:
                        print(
                            f"Early stopping at step {epoch} due to reaching max kl: "
                            f"{approx_kl_div:.2f}"
                        )
                    break

                self.policy.optimizer.zero_grad()
                loss.backward()
                if warmup:
                    # Adam skips a parameter without a gradient (no moment-driven step).
                    keep = {id(p) for p in critic_params or ()}
                    for parameter in self.policy.parameters():
                        if id(parameter) not in keep:
                            parameter.grad = None
                th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()

            self._n_updates += 1
            if not continue_training:
                break

        if warmup:
            self.warmup_done += 1

        explained_var = explained_variance(
            self.rollout_buffer.values.flatten(), self.rollout_buffer.returns.flatten()
        )

        self.logger.record("train/entropy_loss", np.mean(entropy_losses))
        self.logger.record("train/policy_gradient_loss", np.mean(pg_losses))
        self.logger.record("train/value_loss", np.mean(value_losses))
        self.logger.record("train/approx_kl", np.mean(approx_kl_divs))
        self.logger.record("train/clip_fraction", np.mean(clip_fractions))
        self.logger.record("train/loss", loss.item())
        self.logger.record("train/explained_variance", explained_var)
        if anchor_kls:
            self.logger.record("train/anchor_kl", np.mean(anchor_kls))
        self.logger.record("train/critic_warmup", int(warmup))
        if hasattr(self.policy, "log_std"):
            self.logger.record("train/std", th.exp(self.policy.log_std).mean().item())

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_range)
        if self.clip_range_vf is not None:
            self.logger.record("train/clip_range_vf", clip_range_vf)


#: The anchor's options: keyword-only, after PPO's own.
ANCHOR_OPTIONS = {"kl_anchor_coef": 0.0, "critic_warmup_updates": 0, "anchor_path": None}


def _signature() -> inspect.Signature:
    """PPO's constructor signature plus the anchor's options (for ``satgraph-train``'s
    check of ``-params`` keys, which reads the signature)."""
    base = [
        p for p in inspect.signature(PPO.__init__).parameters.values() if p.kind != p.VAR_KEYWORD
    ]
    extra = [
        inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default)
        for name, default in ANCHOR_OPTIONS.items()
    ]
    return inspect.Signature([*base, *extra])


AnchoredPPO.__init__.__signature__ = _signature()  # type: ignore[attr-defined]

__all__ = ["ANCHOR_OPTIONS", "AnchoredPPO", "categorical_kl"]
