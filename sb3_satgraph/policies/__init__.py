"""The learned policy: observation decoding, graph networks and the SB3 policy classes."""

from sb3_satgraph.policies.decode import decode_observation
from sb3_satgraph.policies.networks import GNN_TYPES, SATGraphNetwork
from sb3_satgraph.policies.policy import (
    MaskableSATGraphPolicy,
    SATGraphExtractor,
    SATGraphPolicy,
)

__all__ = [
    "GNN_TYPES",
    "MaskableSATGraphPolicy",
    "SATGraphExtractor",
    "SATGraphNetwork",
    "SATGraphPolicy",
    "decode_observation",
]
