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


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
