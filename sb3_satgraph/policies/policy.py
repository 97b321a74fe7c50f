"""The SB3 policies: ``SATGraphPolicy`` (PPO, A2C) and ``MaskableSATGraphPolicy`` (MaskablePPO).

SB3's actor-critic runs ``features_extractor -> mlp_extractor -> action_net / value_net``.
Here the features extractor is the whole graph network (decode, encode, score the robot's
neighbours) and returns ``[masked logits (K) | critic latent (hidden_dim)]``, ``K`` the
move slots of the env (4 on the lattice); the
``mlp_extractor`` only splits that vector, ``action_net`` is the identity (the logits are
already the scores of the neighbours), and ``value_net`` is SB3's linear value head.
Masking sits inside the network, so it holds in ``predict``, ``evaluate_policy``,
rl-zoo's ``enjoy`` and PPO's updates alike.
"""

from __future__ import annotations

import contextlib
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import Schedule
from torch import nn
from torch_geometric.data import HeteroData

from sb3_satgraph.envs.observation import (
    IS_ABSTRACT,
    OBSERVATION_KEYS,
    TARGET_XI,
    feature_columns,
    parse_channels,
)
from sb3_satgraph.policies.checks import check_graph_observation
from sb3_satgraph.policies.decode import (
    ROLLOUT_SAMPLES,
    GraphCache,
    RolloutSamples,
    TermDicts,
    decode_observation,
)
from sb3_satgraph.policies.networks import NUM_LAYERS, SATGraphNetwork
from sb3_satgraph.world.graph import Action

#: Move slots of the lattice (one logit per move, in Action order); other graphs have up to
#: :data:`MAX_SLOTS`, their ``Discrete(K)``.
NUM_ACTIONS = len(Action)
MAX_SLOTS = 16


class SATGraphExtractor(BaseFeaturesExtractor):
    """Padded observation -> ``[masked action logits | critic latent]``.

    Parameters
    ----------
    observation_space : gymnasium.spaces.Dict
        The env's padded graph observation space.
    gnn, hidden_dim, heads, abstract_input, num_layers, kernels
        See :class:`~sb3_satgraph.policies.networks.SATGraphNetwork`.
    observation_channels : sequence of str
        The env's extra observation channels (its ``observation_channels``); their count
        must match the width of ``x``. Saved with the model, so an evaluation builds the
        env this model needs.
    team_column : bool
        Whether ``x`` carries the team column (other robots on the node, MODEL.md 11):
        true for the observations of a team env with ``num_robots > 1``. Saved with the
        model like ``observation_channels``.
    team_aware_channels : bool
        Whether the ``view_gain`` / ``reach_gain`` channels were built with the team env's
        ``team_aware_channels=True`` (each robot's gains with the other robots' views
        counted as seen). It does not change the network; it is saved with the model so
        that an evaluation builds the channels the model was trained on. Needs
        ``team_column=True``.
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        gnn: str = "hetero",
        hidden_dim: int = 64,
        heads: int = 1,
        abstract_input: str = "constant",
        observation_channels: Any = (),
        team_column: bool = False,
        max_target_xi: float | None = None,
        num_layers: int = NUM_LAYERS,
        kernels: str = "auto",
        team_aware_channels: bool = False,
    ) -> None:
        num_slots = int(observation_space["neighbors"].shape[0])
        super().__init__(observation_space, features_dim=num_slots + hidden_dim)
        self.num_slots = num_slots
        if max_target_xi is not None:
            if isinstance(max_target_xi, bool) or not isinstance(max_target_xi, (int, float)):
                raise ValueError(f"max_target_xi must be a number or None, got {max_target_xi!r}")
            if not (np.isfinite(max_target_xi) and max_target_xi > 0):
                raise ValueError(f"max_target_xi must be finite and > 0, got {max_target_xi!r}")
            max_target_xi = float(max_target_xi)
        self.max_target_xi = max_target_xi
        self.observation_channels = parse_channels(observation_channels)
        if not isinstance(team_column, (bool, np.bool_)):
            raise ValueError(f"team_column must be True or False, got {team_column!r}")
        self.team_column = bool(team_column)
        if not isinstance(team_aware_channels, (bool, np.bool_)):
            raise ValueError(
                f"team_aware_channels must be True or False, got {team_aware_channels!r}"
            )
        if team_aware_channels and not self.team_column:
            raise ValueError(
                "team_aware_channels=True describes a team model's gain channels: it needs "
                "team_column=True"
            )
        self.team_aware_channels = bool(team_aware_channels)
        in_dim = observation_space["x"].shape[-1]
        columns = feature_columns(self.observation_channels, self.team_column)
        if in_dim != len(columns):
            raise ValueError(
                f"observation_channels={self.observation_channels} and "
                f"team_column={self.team_column} do not match the observation: x has "
                f"{in_dim} columns, expected {len(columns)} {columns}; pass the env's "
                "observation_channels, and team_column=True for a team env with "
                "num_robots > 1, in policy_kwargs"
            )
        self.network = SATGraphNetwork(
            gnn, hidden_dim, heads, in_dim, abstract_input, num_layers, kernels
        )
        #: Acting reuses the decoded graphs while they repeat; training's random
        #: minibatches would only miss, so it decodes without.
        self.graph_cache = GraphCache()

    def forward(self, observations: dict[str, Any]) -> th.Tensor:
        """``observations``: padded observation tensors, or ``{ROLLOUT_SAMPLES: samples}``
        (:class:`~sb3_satgraph.policies.decode.RolloutSamples`, from
        :class:`~sb3_satgraph.training.buffers.GraphRolloutBuffer`)."""
        samples = observations.get(ROLLOUT_SAMPLES)
        if samples is not None:
            # The network's observation-only terms (layer 1's aggregation, the pooled
            # abstract row) come once per rollout, not once per epoch and minibatch.
            terms = samples.rollout.terms((id(self), self.max_target_xi), self._observation_terms)
            data = samples.graph(edges=self.network.gnn == "gcn", terms=terms)
            self._clamp_rows(data)
        else:
            if self.max_target_xi is not None:
                x = observations["x"].clone()  # the caller's tensors stay as they are
                x[..., TARGET_XI].clamp_(max=self.max_target_xi)
                observations = {**observations, "x": x}
            # Only acting reuses decoded graphs: parts built in inference mode must never
            # be saved for a backward pass.
            acting = not (self.training or th.is_grad_enabled())
            data = decode_observation(observations, self.graph_cache if acting else None)
        logits, critic = self.network(data)
        return th.cat([logits, critic], dim=1)

    def _clamp_rows(self, data: HeteroData) -> None:
        if self.max_target_xi is not None:  # assembled rows are fresh copies
            for rows in (data["place"].x, data["abstract"].x):
                rows[:, TARGET_XI].clamp_(max=self.max_target_xi)

    def _observation_terms(self, data: HeteroData) -> TermDicts:
        self._clamp_rows(data)
        return self.network.observation_terms(data)


class LatentSplit(nn.Module):
    """The ``mlp_extractor``: splits the extractor's output into actor and critic latents.

    Parameters
    ----------
    critic_dim : int
        Width of the critic latent (``hidden_dim``).
    num_slots : int
        Move slots ``K``: the first ``K`` features are the logits.
    """

    def __init__(self, critic_dim: int, num_slots: int = NUM_ACTIONS) -> None:
        super().__init__()
        self.latent_dim_pi = num_slots
        self.latent_dim_vf = critic_dim

    def forward(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features: th.Tensor) -> th.Tensor:
        return features[:, : self.latent_dim_pi]

    def forward_critic(self, features: th.Tensor) -> th.Tensor:
        return features[:, self.latent_dim_pi :]


def _check_spaces(observation_space: spaces.Space, action_space: spaces.Space) -> None:
    if not isinstance(observation_space, spaces.Dict) or set(observation_space.spaces) != set(
        OBSERVATION_KEYS
    ):
        raise ValueError(
            "observation_space must be the padded graph Dict of a SATGraph env with keys "
            f"{OBSERVATION_KEYS}, got {observation_space}"
        )
    if len(observation_space["x"].shape) != 2:
        raise ValueError(
            "observation_space: x must be (max_nodes, features), one robot's graph, got "
            f"{observation_space['x'].shape}; a team env's joint observation (a leading "
            "robot axis) is split into one slot per robot by sb3_satgraph.envs.TeamVecEnv"
        )
    slots = observation_space["neighbors"].shape
    if len(slots) != 1 or not 1 <= slots[0] <= MAX_SLOTS:
        raise ValueError(
            f"observation_space: neighbors must be (K,) with K in [1, {MAX_SLOTS}] move "
            f"slots, got {slots}"
        )
    if not isinstance(action_space, spaces.Discrete) or action_space.n != slots[0]:
        raise ValueError(
            f"action_space must be Discrete({slots[0]}), one action per move slot of the "
            f"observation's neighbors, got {action_space}"
        )


def _acting_mode() -> contextlib.AbstractContextManager:
    """Inference mode where gradients are off anyway (acting): it also skips autograd's
    version counters and view tracking, a few per cent of a decision."""
    if th.is_grad_enabled() or th.is_inference_mode_enabled():
        return contextlib.nullcontext()
    return th.inference_mode()


def _optimizer_state_upgrade(named: list[tuple[str, tuple[int, ...]]]) -> Any:
    """A load hook giving an older save's optimizer state this policy's parameter layout.

    Models saved before the network stopped creating parameters that could never train
    hold optimizer state for them: one more entry (the scoring MLP's output bias, right
    after its weight) and, with the constant abstract row, ``lin_r`` / residual moments
    over every input column rather than its ``is_abstract`` one (``networks.py``,
    ``SATGraphNetwork._upgrade_saved_state``, does the same for the weights). Without
    this, continuing to train such a model (``satgraph-train -i``) would fail to load the
    optimizer, or fail at its first step on the moments' shapes.

    Parameters
    ----------
    named : list of (str, tuple of int)
        This policy's parameters in optimizer order: name and shape.
    """
    names = [name for name, _ in named]
    shapes = [shape for _, shape in named]
    dropped_bias = "network.score.2.bias"

    def hook(optimizer: th.optim.Optimizer, state_dict: dict[str, Any]) -> dict | None:
        groups = state_dict.get("param_groups", [])
        if len(groups) != 1:
            return None  # not a layout this policy ever saved: torch's own checks apply
        ids = list(groups[0]["params"])
        old_names = names
        if len(ids) == len(names) + 1:
            old_names = []
            for name in names:
                old_names.append(name)
                if name.endswith("network.score.2.weight"):
                    old_names.append(name.removesuffix("weight") + "bias")
        if len(ids) != len(old_names):
            return None
        keep = [i for i, name in enumerate(old_names) if not name.endswith(dropped_bias)]
        if len(keep) != len(names):
            return None
        state: dict = {}
        for new_id, old_index in enumerate(keep):
            entry = state_dict.get("state", {}).get(ids[old_index])
            if entry is None:
                continue
            shape = shapes[new_id]
            state[new_id] = {
                key: (
                    value[:, IS_ABSTRACT : IS_ABSTRACT + 1].clone()
                    if th.is_tensor(value)
                    and value.dim() == 2
                    and len(shape) == 2
                    and shape[1] == 1
                    and value.shape[0] == shape[0]
                    and value.shape[1] > IS_ABSTRACT
                    else value
                )
                for key, value in entry.items()
            }
        return {"state": state, "param_groups": [{**groups[0], "params": list(range(len(keep)))}]}

    return hook


class _GraphPolicyMixin:
    """What both policies share: construction, the split latents and raw-graph prediction."""

    def _init_graph_policy(
        self, observation_space, action_space, gnn, hidden_dim, heads, kwargs
    ) -> dict[str, Any]:
        extra = {
            key: kwargs.pop(key)
            for key in (
                "abstract_input",
                "observation_channels",
                "team_column",
                "team_aware_channels",
                "max_target_xi",
                "num_layers",
                "kernels",
            )
            if key in kwargs
        }
        _check_spaces(observation_space, action_space)
        if kwargs.get("net_arch"):
            raise ValueError(
                "net_arch is not used by SATGraphPolicy (the graph network replaces the MLP); "
                "set hidden_dim instead"
            )
        kwargs["net_arch"] = []
        if not kwargs.get("share_features_extractor", True):
            # Separate actor and critic extractors would each build the whole network,
            # and the actor's critic head and the critic's scoring MLP would never train.
            raise ValueError(
                "share_features_extractor must be True for SATGraphPolicy (the actor and "
                "the critic read one graph network), got False"
            )
        features_kwargs = dict(gnn=gnn, hidden_dim=hidden_dim, heads=heads, **extra)
        # A policy re-created by BasePolicy.load passes the saved extractor kwargs back.
        features_kwargs.update(kwargs.pop("features_extractor_kwargs", None) or {})
        kwargs["features_extractor_class"] = SATGraphExtractor
        kwargs["features_extractor_kwargs"] = features_kwargs
        return kwargs

    def extract_features(self, obs: Any, features_extractor: Any = None) -> Any:
        # A minibatch of GraphRolloutBuffer is already decoded: SB3's preprocess_obs (which
        # expects one tensor per observation key) is skipped for it.
        if not (isinstance(obs, dict) and isinstance(obs.get(ROLLOUT_SAMPLES), RolloutSamples)):
            return super().extract_features(obs, features_extractor)
        if self.share_features_extractor:
            return (features_extractor or self.features_extractor)(obs)
        return self.pi_features_extractor(obs), self.vf_features_extractor(obs)

    def forward(self, *args: Any, **kwargs: Any) -> Any:
        with _acting_mode():  # SB3's rollouts act under no_grad
            return super().forward(*args, **kwargs)

    def _build_mlp_extractor(self) -> None:
        extractor = self.features_extractor
        self.mlp_extractor = LatentSplit(extractor.network.hidden_dim, extractor.num_slots)

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        # The extractor already returns the neighbours' scores: SB3's Linear action_net
        # would mix directions, so it becomes the identity ...
        self.action_net = nn.Identity()
        for extractor in {self.pi_features_extractor, self.vf_features_extractor}:
            output = extractor.network.score[-1]
            nn.init.orthogonal_(output.weight, gain=0.01)  # near-uniform initial policy
        # ... and the optimizer is rebuilt so that it holds exactly the parameters in use.
        options = dict(self.optimizer_kwargs)
        if self.optimizer_class in (th.optim.Adam, th.optim.AdamW) and not (
            {"fused", "foreach"} & set(options)
        ):
            # One fused kernel over every parameter instead of a Python loop over ~40
            # tensors: a few per cent of an SGD update.
            options["fused"] = True
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **options)
        named = [(name, tuple(p.shape)) for name, p in self.named_parameters()]
        self.optimizer.register_load_state_dict_pre_hook(_optimizer_state_upgrade(named))

    def set_training_mode(self, mode: bool) -> None:
        # SB3 calls this on every predict(); walking ~40 submodules costs about a tenth
        # of a decision. Nothing here sets submodule modes separately, so skip no-ops.
        if self.training != mode:
            super().set_training_mode(mode)

    def check_observation(self, observation: dict[str, Any]) -> None:
        """Refuse an observation this policy cannot read, naming its layout.

        See :func:`~sb3_satgraph.policies.checks.check_graph_observation`: the number of
        node columns must be the model's (its ``observation_channels`` and
        ``team_column``), every value finite and every index inside the padding.

        Raises
        ------
        ValueError
            Naming the model's ``observation_channels`` and how to make its env.
        """
        extractor = self.features_extractor
        check_graph_observation(observation, extractor.observation_channels, extractor.team_column)

    def obs_to_tensor(self, observation: Any) -> tuple[Any, bool]:
        # SB3's predict() calls this first; its own shape check would answer a wrong
        # layout with "Unexpected observation shape", which does not say which env the
        # model needs, so ours runs before it.
        if isinstance(observation, dict):
            self.check_observation(observation)
            nodes = np.shape(observation["x"])[-2]
            expected = self.observation_space["x"].shape[0]
            if nodes != expected:
                raise ValueError(
                    f"observation: x is padded to {nodes} nodes, this model's observation "
                    f"space to {expected}; act with model.policy.predict_graph(obs), which "
                    "takes any padding, or pad the env like the model (max_nodes="
                    f"{expected}, max_edges={self.observation_space['edge_mask'].shape[0]})"
                )
        return super().obs_to_tensor(observation)

    def predict_graph(
        self, observation: dict[str, np.ndarray], deterministic: bool = True
    ) -> np.ndarray:
        """Act on a graph observation of *any* padding (one sample or a batch).

        SB3's ``predict`` refuses observations whose shapes differ from the space the
        model was trained with; the graph network itself is size-agnostic, so this
        method feeds it directly. It returns an int array of actions, ``()`` for a single
        observation or ``(B,)`` for a batch. The observation may also have another number
        of move slots ``K`` than the model's (a lattice model on a PRM graph, MODEL.md 12):
        the network scores whatever neighbours it is given.

        Raises
        ------
        ValueError
            If the observation has another node-column layout than the model's, holds
            NaN, or an index outside its padding (:meth:`check_observation`).
        """
        self.check_observation(observation)
        single = np.ndim(observation["x"]) == 2
        # SB3's device property walks every module for a parameter (~25 us): read once.
        device = self.device
        tensors = {
            key: th.as_tensor(np.asarray(observation[key], dtype=np.float32), device=device)
            for key in OBSERVATION_KEYS
        }
        if single:
            tensors = {key: value.unsqueeze(0) for key, value in tensors.items()}
        self.set_training_mode(False)
        slots = tensors["neighbors"].shape[-1]
        with th.no_grad():
            if slots == self.features_extractor.num_slots:
                actions = self._predict(tensors, deterministic=deterministic)
            else:
                with _acting_mode():
                    logits = self.features_extractor(tensors)[:, :slots]
                    # The probabilities' argmax, as _predict_action's (same ties).
                    distribution = th.distributions.Categorical(logits=logits, validate_args=False)
                    actions = (
                        th.argmax(distribution.probs, dim=1)
                        if deterministic
                        else distribution.sample()
                    )
        actions = actions.cpu().numpy().astype(np.int64)
        return actions[0] if single else actions


class SATGraphPolicy(_GraphPolicyMixin, ActorCriticPolicy):
    """Actor-critic policy on the padded graph observation (MODEL.md 8).

    Parameters
    ----------
    observation_space, action_space, lr_schedule
        As for :class:`stable_baselines3.common.policies.ActorCriticPolicy`.
    gnn : str
        ``"hetero"`` (the thesis's hierarchical heterogeneous network), ``"gcn"``
        (homogeneous ablation) or ``"static_attention"`` (no local attention).
    hidden_dim : int
        Width of every embedding (64 in the thesis).
    heads : int
        Attention heads of the GATv2Conv layers.
    **kwargs
        ``num_layers`` (graph layers, 3 in the thesis), ``abstract_input`` (``"constant"``,
        the thesis, or ``"pooled"``), ``observation_channels`` (the env's extra channels),
        ``team_column`` (true for a team env's observations), ``team_aware_channels``
        (the team env's option the channels were built with), ``max_target_xi`` and
        ``kernels`` (``"auto"``, ``"native"`` or ``"torch"``) go to
        :class:`SATGraphExtractor`; other ``ActorCriticPolicy`` options (``ortho_init``,
        ``optimizer_class``, ...) to SB3; ``net_arch`` is not used.
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        gnn: str = "hetero",
        hidden_dim: int = 64,
        heads: int = 1,
        **kwargs: Any,
    ) -> None:
        kwargs = self._init_graph_policy(
            observation_space, action_space, gnn, hidden_dim, heads, kwargs
        )
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)

    def _predict(self, observation: dict[str, th.Tensor], deterministic: bool = False) -> th.Tensor:
        with _acting_mode():  # SB3's predict calls this under no_grad
            return self._predict_action(observation, deterministic)

    def _predict_action(self, observation: dict[str, th.Tensor], deterministic: bool) -> th.Tensor:
        if not deterministic:
            return super()._predict(observation, deterministic)
        # SB3's path validates a Categorical's arguments to take one argmax: a tenth of a
        # decision on one observation. The same probabilities (the Categorical's own
        # normalisation), so the same action to the last tie.
        features = BasePolicy.extract_features(self, observation, self.pi_features_extractor)
        logits = self.action_net(self.mlp_extractor.forward_actor(features))
        probs = th.distributions.Categorical(logits=logits, validate_args=False).probs
        return th.argmax(probs, dim=1)


class MaskableSATGraphPolicy(_GraphPolicyMixin, MaskableActorCriticPolicy):
    """:class:`SATGraphPolicy` for sb3-contrib's ``MaskablePPO`` (same parameters)."""

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        gnn: str = "hetero",
        hidden_dim: int = 64,
        heads: int = 1,
        **kwargs: Any,
    ) -> None:
        kwargs = self._init_graph_policy(
            observation_space, action_space, gnn, hidden_dim, heads, kwargs
        )
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)
