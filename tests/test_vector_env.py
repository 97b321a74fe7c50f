"""Issue 12 item 6: Gymnasium's own vector API runs the env (info values stack)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec_runs_episodes_of_different_target_counts(mode):
    # Short 7x7 episodes of 1 to 6 targets: several resets with different counts.
    envs = gym.make_vec(
        "SATGraph-SAT-v0", num_envs=2, vectorization_mode=mode, grid_size=7, max_steps=8
    )
    try:
        envs.action_space.seed(0)
        _, info = envs.reset(seed=3)
        counts = set(info["num_targets"].tolist())
        for _ in range(40):
            _, _, _, _, info = envs.step(envs.action_space.sample())
            counts |= set(info["num_targets"].tolist())
            assert info["targets"].shape == (2, 6, 2)
            for row, m in zip(info["targets"], info["num_targets"], strict=True):
                assert (row[:m] >= 0).all() and (row[m:] == -1).all()
        assert len(counts) > 1  # episodes with different target counts met
        assert info["robot"].shape == (2, 2) and info["step"].dtype.kind == "i"
    finally:
        envs.close()


def test_info_targets_is_padded_with_minus_one():
    env = gym.make("SATGraph-SAT-v0", grid_size=7, num_targets=(1, 4)).unwrapped
    _, info = env.reset(seed=1)
    m = env.world.num_targets
    assert info["targets"].shape == (4, 2) and info["targets"].dtype == np.int64
    assert np.array_equal(info["targets"][:m], env.world.graph.cells[env.world.targets])
    assert (info["targets"][m:] == -1).all()
