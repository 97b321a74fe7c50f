"""Padded ``Dict`` observations -> one batched PyG ``HeteroData`` graph.

Everything is done with tensor operations on the whole batch: no Python loop over
samples and no ``Batch.from_data_list``. Padded rows and edges are dropped by their masks,
edge indices are offset into one node numbering, and the abstract node's edges (the
robot's neighbours to it, every place node to it) are built here: the observation only
implies them (MODEL.md 7).
"""

from __future__ import annotations

import torch as th
from torch_geometric.data import HeteroData

from sb3_satgraph.envs.observation import IS_ABSTRACT

PLACE = "place"
ABSTRACT = "abstract"
PLACE_TO_PLACE = (PLACE, "adjacent", PLACE)
NEIGHBOR_TO_ABSTRACT = (PLACE, "neighbor_of_robot", ABSTRACT)
PLACE_TO_ABSTRACT = (PLACE, "part_of", ABSTRACT)


def _as_index(values: th.Tensor) -> th.Tensor:
    # SB3 hands Box observations over as float32; indices below 2**24 are exact there, and
    # rounding first guards against any float noise from a user-built observation.
    return th.round(values).long()


def decode_observation(obs: dict[str, th.Tensor]) -> HeteroData:
    """Decode a batch of padded observations into one ``HeteroData``.

    Parameters
    ----------
    obs : dict of torch.Tensor
        The observation keys of :mod:`sb3_satgraph.envs.observation`, each with a leading
        batch dimension ``B``.

    Returns
    -------
    torch_geometric.data.HeteroData
        Node types ``place`` (``x``, ``batch``) and ``abstract`` (``x``, one per sample);
        edge types ``place -adjacent-> place``, ``place -neighbor_of_robot-> abstract`` and
        ``place -part_of-> abstract``. Graph-level tensors: ``neighbor_index`` ``(B, 4)``,
        the place index of the robot's neighbour in each direction (0 where there is
        none), and ``action_mask`` ``(B, 4)`` bool.

    Raises
    ------
    ValueError
        If a sample does not have exactly one abstract node.
    """
    x = obs["x"]
    batch_size, max_nodes, _ = x.shape
    device = x.device
    node_mask = obs["node_mask"] > 0.5
    abstract_mask = node_mask & (x[..., IS_ABSTRACT] > 0.5)
    place_mask = node_mask & ~abstract_mask
    if not th.equal(abstract_mask.sum(dim=1), th.ones(batch_size, dtype=th.long, device=device)):
        raise ValueError("every observation must hold exactly one abstract node")

    flat_place = place_mask.reshape(-1)
    # Position of each padded slot among the batch's place nodes (-1 for other slots).
    place_of_slot = th.cumsum(flat_place.long(), 0) - 1
    place_of_slot = th.where(flat_place, place_of_slot, th.full_like(place_of_slot, -1))
    place_slots = flat_place.nonzero().squeeze(1)
    offsets = th.arange(batch_size, device=device) * max_nodes

    edge_mask = obs["edge_mask"] > 0.5
    edge_index = _as_index(obs["edge_index"]) + offsets.view(-1, 1, 1)
    src = place_of_slot[edge_index[:, 0][edge_mask]]
    dst = place_of_slot[edge_index[:, 1][edge_mask]]

    neighbors = _as_index(obs["neighbors"])
    has_neighbor = neighbors >= 0
    neighbor_slots = neighbors.clamp(min=0) + offsets.view(-1, 1)
    neighbor_index = th.where(has_neighbor, place_of_slot[neighbor_slots], 0)
    sample_of_neighbor = th.arange(batch_size, device=device).view(-1, 1).expand(-1, 4)

    data = HeteroData()
    data[PLACE].x = x.reshape(-1, x.shape[-1])[place_slots]
    data[PLACE].batch = th.div(place_slots, max_nodes, rounding_mode="floor")
    data[ABSTRACT].x = x[abstract_mask]
    data[PLACE_TO_PLACE].edge_index = th.stack([src, dst])
    data[NEIGHBOR_TO_ABSTRACT].edge_index = th.stack(
        [neighbor_index[has_neighbor], sample_of_neighbor[has_neighbor]]
    )
    data[PLACE_TO_ABSTRACT].edge_index = th.stack([th.arange(len(place_slots), device=device),
                                                   data[PLACE].batch])
    data.neighbor_index = neighbor_index
    data.action_mask = obs["action_mask"] > 0.5
    data.num_graphs = batch_size
    return data
