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
#: The robot's neighbours (V_n of the thesis): a subset of the place nodes, whose
#: embeddings are gathered from the place nodes' at every layer (``place_index``).
NEIGHBOR = "neighbor"
ABSTRACT = "abstract"
PLACE_TO_PLACE = (PLACE, "adjacent", PLACE)
NEIGHBOR_TO_ABSTRACT = (NEIGHBOR, "seen_by", ABSTRACT)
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
        Node types ``place`` (``x``, ``batch``), ``neighbor`` (``place_index``: the place
        node each one is) and ``abstract`` (``x``, one per sample); edge types
        ``place -adjacent-> place``, ``neighbor -seen_by-> abstract`` and
        ``place -part_of-> abstract``. Graph-level tensors: ``neighbor_index`` ``(B, 4)``,
        the place index of the robot's neighbour in each direction (0 where there is
        none), ``neighbor_mask`` ``(B, 4)`` bool (there is a neighbour in that direction)
        and ``action_mask`` ``(B, 4)`` bool.

    Raises
    ------
    ValueError
        If a sample does not have exactly one abstract node.
    """
    x = obs["x"]
    batch_size, max_nodes, num_features = x.shape
    device = x.device
    node_mask = obs["node_mask"] > 0.5
    abstract_mask = node_mask & (x[..., IS_ABSTRACT] > 0.5)
    if not bool((abstract_mask.sum(dim=1) == 1).all()):
        raise ValueError("every observation must hold exactly one abstract node")
    place_mask = node_mask ^ abstract_mask

    # Every padded slot of the batch gets its index among the batch's place nodes
    # (-1 for padding and abstract slots); slot (b, i) is b * max_nodes + i.
    place_slots = place_mask.view(-1).nonzero().squeeze(1)
    num_places = len(place_slots)
    place_of_slot = th.full((batch_size * max_nodes,), -1, dtype=th.long, device=device)
    place_of_slot[place_slots] = th.arange(num_places, device=device)
    offsets = th.arange(0, batch_size * max_nodes, max_nodes, device=device)

    edges = _as_index(obs["edge_index"]) + offsets.view(-1, 1, 1)  # (B, 2, E)
    kept = (obs["edge_mask"] > 0.5).view(-1).nonzero().squeeze(1)
    edges = th.index_select(edges.transpose(0, 1).reshape(2, -1), 1, kept)
    # index_select rather than [...] indexing throughout: several times faster on CPU.
    place_edges = th.index_select(place_of_slot, 0, edges.reshape(-1)).view(2, -1)

    neighbors = _as_index(obs["neighbors"])
    has_neighbor = neighbors >= 0
    neighbor_slots = (neighbors.clamp(min=0) + offsets.view(-1, 1)).view(-1)
    neighbor_index = th.index_select(place_of_slot, 0, neighbor_slots).view(batch_size, 4)
    neighbor_index = neighbor_index.masked_fill(~has_neighbor, 0)
    sample_of_neighbor = th.arange(batch_size, device=device).view(-1, 1).expand(-1, 4)

    data = HeteroData()
    data[PLACE].x = th.index_select(x.reshape(-1, num_features), 0, place_slots)
    data[PLACE].batch = th.div(place_slots, max_nodes, rounding_mode="floor")
    data[ABSTRACT].x = x[abstract_mask]
    data[PLACE_TO_PLACE].edge_index = place_edges
    data[NEIGHBOR].place_index = neighbor_index[has_neighbor]
    data[NEIGHBOR].num_nodes = len(data[NEIGHBOR].place_index)
    data[NEIGHBOR_TO_ABSTRACT].edge_index = th.stack(
        [th.arange(data[NEIGHBOR].num_nodes, device=device), sample_of_neighbor[has_neighbor]]
    )
    data[PLACE_TO_ABSTRACT].edge_index = th.stack(
        [th.arange(num_places, device=device), data[PLACE].batch]
    )
    data.neighbor_index = neighbor_index
    data.neighbor_mask = has_neighbor
    data.action_mask = obs["action_mask"] > 0.5
    data.num_graphs = batch_size
    return data
