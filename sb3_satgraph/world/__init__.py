"""The world model: maps, world graphs, sensing and the maths of MODEL.md, with no Gymnasium."""

from sb3_satgraph.world.config import WORLD_OPTIONS, WorldConfig, default_max_steps
from sb3_satgraph.world.graph import (
    DIRECTIONS,
    MAX_DEGREE,
    Action,
    LatticeGraph,
    OccupancyGrid,
    WorldGraph,
)
from sb3_satgraph.world.sources import load_user_graph, prm_graph
from sb3_satgraph.world.world import SearchTrackWorld, StepResult

__all__ = [
    "DIRECTIONS",
    "MAX_DEGREE",
    "WORLD_OPTIONS",
    "Action",
    "LatticeGraph",
    "OccupancyGrid",
    "SearchTrackWorld",
    "StepResult",
    "WorldConfig",
    "WorldGraph",
    "default_max_steps",
    "load_user_graph",
    "prm_graph",
]
