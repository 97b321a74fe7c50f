"""Shared helpers for the tests."""

from __future__ import annotations

import numpy as np
import pytest

import sb3_satgraph  # noqa: F401  (registers the envs)
from sb3_satgraph.world import SearchTrackWorld, WorldConfig


def make_world(seed: int = 0, **options) -> SearchTrackWorld:
    """A world reset with ``seed``."""
    world = SearchTrackWorld(WorldConfig(**options))
    world.reset(seed)
    return world


def random_valid_action(mask: np.ndarray, rng: np.random.Generator) -> int:
    valid = np.flatnonzero(mask)
    return int(valid[rng.integers(len(valid))])


def random_walk_observations(n: int, seed: int = 0, **options):
    """A ``SATGraphEnv(**options)`` and ``n`` observations of a random walk on it (reset
    with ``seed``, then again whenever an episode ends)."""
    from sb3_satgraph import SATGraphEnv

    env = SATGraphEnv(**options)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    out = []
    for _ in range(n):
        out.append(obs)
        obs, _, terminated, truncated, _ = env.step(random_valid_action(obs["action_mask"], rng))
        if terminated or truncated:
            obs, _ = env.reset()
    return env, out


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
