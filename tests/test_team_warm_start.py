"""A team model warm-started from a single-robot model plays as independent play does."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from sb3_satgraph.envs import SATGraphTeamEnv
from sb3_satgraph.envs.observation import NUM_NODE_FEATURES
from sb3_satgraph.pretrained import load_pretrained
from sb3_satgraph.training.team import team_model_from_single, widen_state_dict


def test_the_warm_started_team_model_acts_as_the_single_model_on_each_robot():
    single = load_pretrained("hetero-sat")
    team = team_model_from_single(single, num_robots=2, env_kwargs={"reward_scale": 0.1})
    assert team.policy.features_extractor.team_column
    channels = list(single.policy.features_extractor_kwargs["observation_channels"])
    env = SATGraphTeamEnv(num_robots=3, grid_size=11, num_targets=4, observation_channels=channels)
    observations, _ = env.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(15):
        for obs in observations.values():
            assert obs["x"].shape[-1] == NUM_NODE_FEATURES + 1 + len(channels)
            own_view = dict(obs, x=np.delete(obs["x"], NUM_NODE_FEATURES, axis=-1))
            with th.no_grad():
                team_logits = team.policy.features_extractor(_batch(obs))[:, :4]
                single_logits = single.policy.features_extractor(_batch(own_view))[:, :4]
            th.testing.assert_close(team_logits, single_logits, atol=1e-5, rtol=1e-5)
        actions = {
            a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in observations.items()
        }
        observations, *_ = env.step(actions)


def _batch(obs: dict) -> dict:
    return {k: th.as_tensor(np.asarray(v, dtype=np.float32))[None] for k, v in obs.items()}


def test_widening_refuses_other_networks():
    single = {"w": th.zeros(4, 6)}
    with pytest.raises(ValueError, match="cannot become"):
        widen_state_dict(single, {"w": th.zeros(4, 8)})
    with pytest.raises(ValueError, match="different parameters"):
        widen_state_dict(single, {"v": th.zeros(4, 7)})
    widened = widen_state_dict({"w": th.arange(6.0).view(1, 6)}, {"w": th.zeros(1, 7)})["w"]
    assert widened[0, NUM_NODE_FEATURES] == 0 and widened[0, :NUM_NODE_FEATURES].tolist() == [
        0.0,
        1.0,
        2.0,
        3.0,
        4.0,
        5.0,
    ]
