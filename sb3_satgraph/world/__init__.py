"""The world model: maps, lattice graph, sensing and the maths of MODEL.md, with no Gymnasium."""

from sb3_satgraph.world.config import WORLD_OPTIONS, WorldConfig, default_max_steps
from sb3_satgraph.world.graph import DIRECTIONS, Action, LatticeGraph
from sb3_satgraph.world.world import SearchTrackWorld, StepResult

__all__ = [
    "DIRECTIONS",
    "WORLD_OPTIONS",
    "Action",
    "LatticeGraph",
    "SearchTrackWorld",
    "StepResult",
    "WorldConfig",
    "default_max_steps",
]
