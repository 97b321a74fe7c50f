"""A team policy that starts as independent play of a single-robot model (MODEL.md 11).

A team model reads one more node column than a single-robot model, ``other_robots``
(the other robots on each node, right after the thesis's six). :func:`team_model_from_single`
builds a team PPO model whose network is the single-robot model's, with a zero weight on
that column: until training moves it, every robot acts exactly as the single-robot model
would on its own view ("independent" play, the baseline a team policy must beat), and PPO
fine-tuning on the team env (``satgraph-train --conf-file ppo_finetune -i``) starts from
there rather than from scratch. This is the learned-policy recipe carried over to teams:
the single-robot model was itself cloned from the greedy planner.
"""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

from sb3_satgraph.envs.observation import NUM_NODE_FEATURES
from sb3_satgraph.envs.vec_env import TeamVecEnv
from sb3_satgraph.training.buffers import GraphRolloutBuffer

#: Where the team column sits in ``x``: right after the thesis's six columns.
TEAM_COLUMN = NUM_NODE_FEATURES


def widen_state_dict(single: dict[str, th.Tensor], team: dict[str, th.Tensor]) -> dict:
    """``single``'s tensors in ``team``'s shapes: a zero input column at :data:`TEAM_COLUMN`.

    Parameters
    ----------
    single, team : dict of torch.Tensor
        State dicts of a single-robot and a team policy of the same network.

    Raises
    ------
    ValueError
        If the two differ in anything but the one extra input column.
    """
    if single.keys() != team.keys():
        raise ValueError(
            "the single-robot and team policies have different parameters: "
            f"{sorted(single.keys() ^ team.keys())[:4]} ..."
        )
    widened = {}
    for name, value in single.items():
        target = team[name].shape
        if value.shape == target:
            widened[name] = value.clone()
        elif value.dim() == 2 and target == (value.shape[0], value.shape[1] + 1):
            zero = value.new_zeros(value.shape[0], 1)
            widened[name] = th.cat([value[:, :TEAM_COLUMN], zero, value[:, TEAM_COLUMN:]], 1)
        else:
            raise ValueError(
                f"{name}: shape {tuple(value.shape)} cannot become {tuple(target)} by one "
                "extra input column"
            )
    return widened


def team_model_from_single(
    single: PPO, num_robots: int, seed: int = 0, env_kwargs: dict[str, Any] | None = None
) -> PPO:
    """A team PPO model (``team_column=True``) acting as ``single`` does on each robot.

    Parameters
    ----------
    single : stable_baselines3.PPO
        A single-robot model of :class:`~sb3_satgraph.policies.SATGraphPolicy`.
    num_robots : int
        Team size of the env the model is built on (any size plays it afterwards).
    seed : int
        Seed of the PPO model and its env.
    env_kwargs : dict, optional
        Options of ``SATGraph-Team-v0`` besides ``num_robots`` and the model's own
        ``observation_channels`` (e.g. ``reward_scale``). With ``team_aware_channels=True``
        the team model records it (its extractor's ``team_aware_channels``), so that
        evaluations build those channels.
    """
    extractor_kwargs = dict(single.policy.features_extractor_kwargs)
    if extractor_kwargs.get("team_column"):
        raise ValueError("single is a team model already (team_column=True)")
    channels = list(extractor_kwargs.get("observation_channels", ()))
    kwargs = {**(env_kwargs or {}), "num_robots": num_robots, "observation_channels": channels}
    venv = make_vec_env(
        "SATGraph-Team-v0", n_envs=1, seed=seed, env_kwargs=kwargs, vec_env_cls=TeamVecEnv
    )
    policy_kwargs = {
        **extractor_kwargs,
        "team_column": True,
        "team_aware_channels": bool(kwargs.get("team_aware_channels", False)),
    }
    model = PPO(
        type(single.policy),
        venv,
        rollout_buffer_class=GraphRolloutBuffer,
        gamma=single.gamma,
        policy_kwargs=policy_kwargs,
        seed=seed,
        device="cpu",
    )
    model.policy.load_state_dict(
        widen_state_dict(single.policy.state_dict(), model.policy.state_dict())
    )
    return model
