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
from sb3_satgraph.policies.pooling import PlaceSegments
from sb3_satgraph.policies.sparse import gcn_adjacency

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


class GraphCache:
    """The graph half of the last decoded batch, reused while the same graphs come back.

    Acting calls the policy once per step on observations whose graphs do not change
    during an episode (batch 1, the harness's lockstep batches, a rollout's envs): only
    the node features, the robot's neighbours and the mask do. When ``node_mask``,
    ``edge_index``, ``edge_mask`` and the ``is_abstract`` column equal those of the last
    call, :func:`decode_observation` reuses its slot numbering, edge lists and normalised
    adjacency (about a third of a batch-1 decision). Any difference, or another batch
    size, decodes afresh; random minibatches of training simply miss.
    """

    def __init__(self) -> None:
        self.key: tuple[th.Tensor, ...] | None = None
        self.parts: dict[str, th.Tensor] = {}

    def lookup(self, key: tuple[th.Tensor, ...]) -> dict[str, th.Tensor] | None:
        """The cached parts if ``key`` equals the stored key, else ``None``."""
        if self.key is None or len(key) != len(self.key):
            return None
        for new, old in zip(key, self.key, strict=True):
            if new.shape != old.shape or new.device != old.device or not th.equal(new, old):
                return None
        return self.parts

    def store(self, key: tuple[th.Tensor, ...], parts: dict[str, th.Tensor]) -> None:
        # Copies: a caller may refill the same arrays in place for its next step.
        self.key = tuple(k.clone() for k in key)
        self.parts = parts


def _graph_parts(obs: dict[str, th.Tensor], abstract_mask: th.Tensor) -> dict[str, th.Tensor]:
    """What depends only on the graphs: slot numbering, edges, adjacency."""
    x = obs["x"]
    batch_size, max_nodes, _ = x.shape
    device = x.device
    node_mask = obs["node_mask"] > 0.5
    place_mask = node_mask ^ abstract_mask

    # Every padded slot of the batch gets its index among the batch's place nodes
    # (-1 for padding and abstract slots); slot (b, i) is b * max_nodes + i.
    place_slots = place_mask.view(-1).nonzero().squeeze(1)
    num_places = len(place_slots)
    place_of_slot = th.full((batch_size * max_nodes,), -1, dtype=th.long, device=device)
    place_of_slot[place_slots] = th.arange(num_places, device=device)
    offsets = th.arange(0, batch_size * max_nodes, max_nodes, device=device)

    kept = (obs["edge_mask"] > 0.5).view(-1).nonzero().squeeze(1)
    # index_select rather than [...] indexing throughout, and along dim 0 of 1-D tensors:
    # several times faster on CPU than a gather along the columns of a (2, E) tensor. The
    # method, not torch.index_select, which PyG replaces by a Python wrapper on import.
    ends = []
    for end in (0, 1):
        slots = _as_index(obs["edge_index"][:, end]) + offsets.view(-1, 1)  # (B, E)
        ends.append(place_of_slot.index_select(0, slots.view(-1).index_select(0, kept)))
    place_edges = th.stack(ends)
    place_batch = th.div(place_slots, max_nodes, rounding_mode="floor")
    return {
        "place_slots": place_slots,
        "place_of_slot": place_of_slot,
        "offsets": offsets,
        "place_edges": place_edges,
        "place_batch": place_batch,
        "place_to_abstract": th.stack([th.arange(num_places, device=device), place_batch]),
        "adjacency": gcn_adjacency(place_edges, num_places),
        "segments": PlaceSegments(place_batch, batch_size),
    }


def decode_observation(obs: dict[str, th.Tensor], cache: GraphCache | None = None) -> HeteroData:
    """Decode a batch of padded observations into one ``HeteroData``.

    Parameters
    ----------
    obs : dict of torch.Tensor
        The observation keys of :mod:`sb3_satgraph.envs.observation`, each with a leading
        batch dimension ``B``.
    cache : GraphCache, optional
        Reuse the graph half of the last call when the graphs are the same (acting).

    Returns
    -------
    torch_geometric.data.HeteroData
        Node types ``place`` (``x``, ``batch``), ``neighbor`` (``place_index``: the place
        node each one is) and ``abstract`` (``x``, one per sample); edge types
        ``place -adjacent-> place`` (with ``adjacency``, its normalised GCN operator
        ``D^-1/2 (A + I) D^-1/2`` as a CSR tensor), ``neighbor -seen_by-> abstract`` and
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
    batch_size, _, num_features = x.shape
    device = x.device
    abstract_column = x[..., IS_ABSTRACT]
    key = (obs["node_mask"], obs["edge_index"], obs["edge_mask"], abstract_column)
    parts = cache.lookup(key) if cache is not None else None
    abstract_mask = (obs["node_mask"] > 0.5) & (abstract_column > 0.5)
    if parts is None:
        if not bool((abstract_mask.sum(dim=1) == 1).all()):
            raise ValueError("every observation must hold exactly one abstract node")
        parts = _graph_parts(obs, abstract_mask)
        if cache is not None:
            cache.store(key, parts)
    place_slots, place_of_slot = parts["place_slots"], parts["place_of_slot"]
    num_places = len(place_slots)

    neighbors = _as_index(obs["neighbors"])
    has_neighbor = neighbors >= 0
    neighbor_slots = (neighbors.clamp(min=0) + parts["offsets"].view(-1, 1)).view(-1)
    neighbor_index = place_of_slot.index_select(0, neighbor_slots).view(batch_size, 4)
    neighbor_index = neighbor_index.masked_fill(~has_neighbor, 0)
    sample_of_neighbor = th.arange(batch_size, device=device).view(-1, 1).expand(-1, 4)

    data = HeteroData()
    data[PLACE].x = x.reshape(-1, num_features).index_select(0, place_slots)
    data[PLACE].batch = parts["place_batch"]
    data[ABSTRACT].x = x[abstract_mask]
    data[PLACE_TO_PLACE].edge_index = parts["place_edges"]
    data[PLACE_TO_PLACE].adjacency = parts["adjacency"]
    data[NEIGHBOR].place_index = neighbor_index[has_neighbor]
    data[NEIGHBOR].num_nodes = len(data[NEIGHBOR].place_index)
    data[NEIGHBOR_TO_ABSTRACT].edge_index = th.stack(
        [th.arange(data[NEIGHBOR].num_nodes, device=device), sample_of_neighbor[has_neighbor]]
    )
    data[PLACE_TO_ABSTRACT].edge_index = parts["place_to_abstract"]
    data[PLACE].num_nodes = num_places
    data.neighbor_index = neighbor_index
    data.neighbor_mask = has_neighbor
    data.action_mask = obs["action_mask"] > 0.5
    data.num_graphs = batch_size
    data.place_segments = parts["segments"]
    return data
