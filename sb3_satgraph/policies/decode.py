"""Padded ``Dict`` observations -> one batched PyG ``HeteroData`` graph.

Everything is done with tensor operations on the whole batch: no Python loop over
samples and no ``Batch.from_data_list``. Padded rows and edges are dropped by their masks,
edge indices are offset into one node numbering, and the abstract node's edges (the
robot's neighbours to it, every place node to it) are built here: the observation only
implies them (MODEL.md 7).
"""

from __future__ import annotations

from collections.abc import Callable, Hashable

import torch as th
from torch_geometric.data import HeteroData

from sb3_satgraph.envs.observation import IS_ABSTRACT
from sb3_satgraph.policies import native
from sb3_satgraph.policies.pooling import PlaceSegments
from sb3_satgraph.policies.sparse import csr_tensor, gcn_adjacency

#: Per-place and per-sample tensors (:meth:`DecodedRollout.terms`).
TermDicts = tuple[dict[str, th.Tensor], dict[str, th.Tensor]]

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
        "adjacency": gcn_adjacency(place_edges, num_places, x.dtype),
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
        ``place -part_of-> abstract``. Graph-level tensors: ``neighbor_index`` ``(B, K)``,
        the place index of the robot's neighbour in each direction (0 where there is
        none), ``neighbor_mask`` ``(B, K)`` bool (there is a neighbour in that move slot)
        and ``action_mask`` ``(B, K)`` bool, ``K`` the observation's move slots (4 on the
        lattice).

    Raises
    ------
    ValueError
        If a sample does not have exactly one abstract node.
    """
    x = obs["x"]
    batch_size, _, num_features = x.shape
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
    neighbors = _as_index(obs["neighbors"])
    has_neighbor = neighbors >= 0
    neighbor_slots = (neighbors.clamp(min=0) + parts["offsets"].view(-1, 1)).view(-1)
    neighbor_index = place_of_slot.index_select(0, neighbor_slots).view(neighbors.shape)
    return _assemble(
        place_x=x.reshape(-1, num_features).index_select(0, place_slots),
        abstract_x=x[abstract_mask],
        place_batch=parts["place_batch"],
        place_edges=parts["place_edges"],
        adjacency=parts["adjacency"],
        neighbor_index=neighbor_index.masked_fill(~has_neighbor, 0),
        has_neighbor=has_neighbor,
        action_mask=obs["action_mask"] > 0.5,
        segments=parts["segments"],
        place_to_abstract=parts["place_to_abstract"],
    )


def _assemble(
    place_x: th.Tensor,
    abstract_x: th.Tensor,
    place_batch: th.Tensor,
    place_edges: th.Tensor | None,
    adjacency: th.Tensor,
    neighbor_index: th.Tensor,
    has_neighbor: th.Tensor,
    action_mask: th.Tensor,
    segments: PlaceSegments,
    place_to_abstract: th.Tensor | None = None,
) -> HeteroData:
    """The ``HeteroData`` of :func:`decode_observation` from its decoded pieces."""
    batch_size = len(neighbor_index)
    num_places = len(place_x)
    device = place_x.device
    if place_to_abstract is None:
        place_to_abstract = th.stack([th.arange(num_places, device=device), place_batch])
    sample_of_neighbor = th.arange(batch_size, device=device).view(-1, 1).expand_as(has_neighbor)
    data = HeteroData()
    data[PLACE].x = place_x
    data[PLACE].batch = place_batch
    data[ABSTRACT].x = abstract_x
    if place_edges is not None:
        data[PLACE_TO_PLACE].edge_index = place_edges
    data[PLACE_TO_PLACE].adjacency = adjacency
    data[NEIGHBOR].place_index = neighbor_index[has_neighbor]
    data[NEIGHBOR].num_nodes = len(data[NEIGHBOR].place_index)
    data[NEIGHBOR_TO_ABSTRACT].edge_index = th.stack(
        [th.arange(data[NEIGHBOR].num_nodes, device=device), sample_of_neighbor[has_neighbor]]
    )
    data[PLACE_TO_ABSTRACT].edge_index = place_to_abstract
    data[PLACE].num_nodes = num_places
    data.neighbor_index = neighbor_index
    data.neighbor_mask = has_neighbor
    data.action_mask = action_mask
    data.num_graphs = batch_size
    data.place_segments = segments
    return data


def _ranges(starts: th.Tensor, lengths: th.Tensor) -> th.Tensor:
    """``cat([arange(s, s + n) for s, n in zip(starts, lengths)])`` without the loop."""
    total = int(lengths.sum())
    first = th.cumsum(lengths, 0) - lengths  # where each range starts in the output
    shift = th.repeat_interleave(starts - first, lengths, output_size=total)
    return shift + th.arange(total, device=starts.device)


class DecodedRollout:
    """Every sample of a rollout decoded once; minibatches assembled by index arithmetic.

    PPO visits each rollout sample ``n_epochs`` times, in random minibatches. Indexing and
    decoding a minibatch of padded observations (slot numbering, edge lists, the
    normalised adjacency) costs about a sixth of an SGD update. Here decoding runs once
    per rollout, and :meth:`batch` assembles a minibatch. The result equals what
    :func:`decode_observation` gives for the same samples, field by field
    (``tests/test_rollout_decode.py``).

    A rollout holds few graphs: an env's steps share their episode's map. So the graph
    half (slot numbering, adjacency, edges) is decoded once per run of consecutive samples
    with the same graph, and each sample keeps only its own rows (place features, the
    robot's neighbours, the mask) and the index of its graph. Each graph's places,
    adjacency entries and edges are one contiguous run, so assembly is a few gathers of
    index ranges and an offset shift.

    Parameters
    ----------
    obs : dict of torch.Tensor
        The padded observation keys, each with the rollout's samples on axis 0 (CPU).
    chunk : int
        Samples per call when graphs are decoded and :meth:`terms` computed (bounds the
        temporaries).
    """

    def __init__(self, obs: dict[str, th.Tensor], chunk: int = 1024) -> None:
        if not isinstance(chunk, int) or chunk < 1:
            raise ValueError(f"chunk must be a positive integer, got {chunk!r}")
        x = obs["x"]
        num_samples, max_nodes, num_features = x.shape
        self.num_samples, self.chunk = num_samples, chunk
        self._terms: dict[Hashable, TermDicts] = {}
        self._arrays: native.RolloutArrays | None = None

        # A sample starts a new graph where any of what the graph half reads changes.
        graph_keys = (obs["node_mask"], obs["edge_index"], obs["edge_mask"], x[..., IS_ABSTRACT])
        starts_graph = th.zeros(num_samples, dtype=th.bool)
        starts_graph[:1] = True
        for key in graph_keys:
            flat = key.reshape(num_samples, -1)
            starts_graph[1:] |= (flat[1:] != flat[:-1]).any(dim=1)
        first_samples = starts_graph.nonzero().squeeze(1)
        self.graph_of = th.cumsum(starts_graph, 0) - 1  # each sample's graph

        pieces: dict[str, list[th.Tensor]] = {}
        places_before = entries_before = 0
        for start in range(0, len(first_samples), chunk):
            firsts = first_samples[start : start + chunk]
            graphs = {k: v.index_select(0, firsts) for k, v in obs.items()}
            abstract_mask = (graphs["node_mask"] > 0.5) & (graphs["x"][..., IS_ABSTRACT] > 0.5)
            if not bool((abstract_mask.sum(dim=1) == 1).all()):
                raise ValueError("every observation must hold exactly one abstract node")
            parts = _graph_parts(graphs, abstract_mask)
            adjacency, edges = parts["adjacency"], parts["place_edges"]
            graph_batch = parts["place_batch"]
            decoded = {
                # Slots within the padded sample, and the place index of every slot
                # (-1: padding or abstract), both in this rollout's place numbering.
                "place_slots": parts["place_slots"] - parts["offsets"].index_select(0, graph_batch),
                "place_of_slot": th.where(
                    parts["place_of_slot"] >= 0, parts["place_of_slot"] + places_before, -1
                ),
                "abstract_slot": abstract_mask.nonzero()[:, 1],
                "counts": parts["segments"].counts,
                "crow": adjacency.crow_indices()[:-1] + entries_before,
                "cols": adjacency.col_indices() + places_before,
                "values": adjacency.values(),
                "sources": edges[0] + places_before,
                "targets": edges[1] + places_before,
                "edge_counts": th.bincount(
                    graph_batch.index_select(0, edges[0]), minlength=len(firsts)
                ),
            }
            for key, value in decoded.items():
                pieces.setdefault(key, []).append(value)
            places_before += len(parts["place_slots"])
            entries_before += adjacency.values().numel()
        graph = {key: th.cat(value) for key, value in pieces.items()}
        # Per graph: its places (and their slots) from place_ptr, its CSR rows, its edges.
        self.graph_counts = graph["counts"]
        self.graph_place_ptr = th.cumsum(self.graph_counts, 0) - self.graph_counts
        self.place_slots = graph["place_slots"]
        self.crow = th.cat([graph["crow"], th.tensor([entries_before])])
        self.row_lengths = self.crow[1:] - self.crow[:-1]
        self.cols, self.values = graph["cols"], graph["values"]
        # Edge ends as 1-D tensors: a gather along dim 0 is several times faster on CPU
        # than along the columns of a (2, E) tensor.
        self.sources, self.targets = graph["sources"], graph["targets"]
        self.edge_counts = graph["edge_counts"]
        self.edge_ptr = th.cumsum(self.edge_counts, 0) - self.edge_counts

        # Per sample: its rows, gathered through its graph's slots.
        self.counts = self.graph_counts.index_select(0, self.graph_of)
        self.place_ptr = th.cumsum(self.counts, 0) - self.counts
        sample_starts = self.graph_place_ptr.index_select(0, self.graph_of)
        self.sample_entries = self.crow.index_select(
            0, sample_starts + self.counts
        ) - self.crow.index_select(0, sample_starts)  # adjacency entries per sample
        sample_of_place = th.repeat_interleave(
            th.arange(num_samples), self.counts, output_size=int(self.counts.sum())
        )
        graph_places = _ranges(self.graph_place_ptr.index_select(0, self.graph_of), self.counts)
        slots = self.place_slots.index_select(0, graph_places) + sample_of_place * max_nodes
        flat_x = x.reshape(-1, num_features)
        self.place_x = flat_x.index_select(0, slots)
        abstract_slots = graph["abstract_slot"].index_select(0, self.graph_of)
        self.abstract_x = flat_x.index_select(
            0, abstract_slots + th.arange(num_samples) * max_nodes
        )
        neighbors = _as_index(obs["neighbors"])
        self.has_neighbor = neighbors >= 0
        # A neighbour's place in its graph's numbering (the graph-half's place_of_slot).
        neighbor_slots = neighbors.clamp(min=0) + (self.graph_of * max_nodes).view(-1, 1)
        place_of_slot = graph["place_of_slot"]
        self.neighbors = place_of_slot.index_select(0, neighbor_slots.view(-1)).view(
            neighbors.shape
        )
        self.action_mask = obs["action_mask"] > 0.5

    def terms(self, key: Hashable, compute: Callable[[HeteroData], TermDicts]) -> TermDicts:
        """Per-place and per-sample tensors derived from the observations, computed once.

        ``compute`` maps a decoded batch to two dicts of tensors, one row per place and one
        row per sample (e.g. ``SATGraphNetwork.observation_terms``); it must not depend on
        anything that changes during training. It runs over the rollout in chunks, once per
        ``key``, and :meth:`batch` gathers the minibatch's rows into
        ``data.observation_terms``.
        """
        if key not in self._terms:
            places: dict[str, list[th.Tensor]] = {}
            samples: dict[str, list[th.Tensor]] = {}
            for start in range(0, self.num_samples, self.chunk):
                stop = min(start + self.chunk, self.num_samples)
                per_place, per_sample = compute(self.batch(th.arange(start, stop), edges=False))
                for name, value in per_place.items():
                    places.setdefault(name, []).append(value)
                for name, value in per_sample.items():
                    samples.setdefault(name, []).append(value)
            self._terms[key] = (
                {name: th.cat(value) for name, value in places.items()},
                {name: th.cat(value) for name, value in samples.items()},
            )
        return self._terms[key]

    def batch(
        self, indices: th.Tensor, edges: bool = True, terms: TermDicts | None = None
    ) -> HeteroData:
        """The ``HeteroData`` that :func:`decode_observation` gives for these samples.

        Parameters
        ----------
        indices : torch.Tensor
            Rollout sample indices, in minibatch order.
        edges : bool
            Include the place-place edge list (``edge_index``). Only the GCN ablation and
            the PyG reference paths read it; the adjacency is always there.
        terms : tuple of dict, optional
            What :meth:`terms` returned: their rows of these samples become
            ``data.observation_terms`` (one dict).
        """
        indices = th.as_tensor(indices, dtype=th.long).reshape(-1)
        if len(indices) and (int(indices.min()) < 0 or int(indices.max()) >= self.num_samples):
            raise ValueError(
                f"indices must lie in [0, {self.num_samples}), got {indices.min().item()} "
                f"to {indices.max().item()}"
            )
        batch_size = len(indices)
        counts = self.counts.index_select(0, indices)
        if not edges and native.available() and self.values.dtype == th.float32:
            return self._native_batch(indices, counts, terms)
        places = _ranges(self.place_ptr.index_select(0, indices), counts)  # rows of place_x
        graphs = self.graph_of.index_select(0, indices)
        starts = self.graph_place_ptr.index_select(0, graphs)  # in the graphs' numbering
        shift = starts - (th.cumsum(counts, 0) - counts)  # graph numbering - batch numbering
        place_batch = th.repeat_interleave(th.arange(batch_size), counts, output_size=len(places))

        entry_starts = self.crow.index_select(0, starts)
        entry_counts = self.crow.index_select(0, starts + counts) - entry_starts
        entries = _ranges(entry_starts, entry_counts)
        crow = th.zeros(len(places) + 1, dtype=th.long)
        th.cumsum(self.row_lengths.index_select(0, _ranges(starts, counts)), 0, out=crow[1:])
        cols = self.cols.index_select(0, entries) - th.repeat_interleave(
            shift, entry_counts, output_size=len(entries)
        )
        adjacency = csr_tensor(
            crow, cols, self.values.index_select(0, entries), (len(places), len(places))
        )
        place_edges = None
        if edges:
            edge_counts = self.edge_counts.index_select(0, graphs)
            edge_ids = _ranges(self.edge_ptr.index_select(0, graphs), edge_counts)
            edge_shift = th.repeat_interleave(shift, edge_counts, output_size=len(edge_ids))
            place_edges = th.stack(
                [end.index_select(0, edge_ids) - edge_shift for end in (self.sources, self.targets)]
            )
        has_neighbor = self.has_neighbor.index_select(0, indices)
        neighbor_index = self.neighbors.index_select(0, indices) - shift.view(-1, 1)
        data = _assemble(
            place_x=self.place_x.index_select(0, places),
            abstract_x=self.abstract_x.index_select(0, indices),
            place_batch=place_batch,
            place_edges=place_edges,
            adjacency=adjacency,
            neighbor_index=neighbor_index.masked_fill(~has_neighbor, 0),
            has_neighbor=has_neighbor,
            action_mask=self.action_mask.index_select(0, indices),
            segments=PlaceSegments(place_batch, batch_size, counts=counts),
        )
        if terms is not None:
            per_place, per_sample = terms
            data.observation_terms = {
                **{name: value.index_select(0, places) for name, value in per_place.items()},
                **{name: value.index_select(0, indices) for name, value in per_sample.items()},
            }
        return data

    def _native_arrays(self) -> native.RolloutArrays:
        """What :func:`~sb3_satgraph.policies.native.assemble` reads of this rollout."""
        if self._arrays is None:
            self._arrays = native.RolloutArrays(
                counts=self.counts,
                place_ptr=self.place_ptr,
                graph_of=self.graph_of,
                sample_entries=self.sample_entries,
                neighbors=self.neighbors,
                has_neighbor=self.has_neighbor,
                graph_place_ptr=self.graph_place_ptr,
                crow=self.crow,
                cols=self.cols,
                values=self.values,
            )
        return self._arrays

    def _native_batch(
        self, indices: th.Tensor, counts: th.Tensor, terms: TermDicts | None
    ) -> HeteroData:
        """:meth:`batch` without edges, its index work done in one call of the op
        ``satgraph::assemble`` (:func:`~sb3_satgraph.policies.native.assemble`), which
        gives the same tensors."""
        per_place, per_sample = terms if terms is not None else ({}, {})
        tables = [self.place_x, *per_place.values()]
        place_batch, crow, cols, values, neighbor_index, rows = native.assemble(
            self._native_arrays(), indices, tables
        )
        num_places = len(place_batch)
        data = _assemble(
            place_x=rows[0],
            abstract_x=self.abstract_x.index_select(0, indices),
            place_batch=place_batch,
            place_edges=None,
            adjacency=csr_tensor(crow, cols, values, (num_places, num_places)),
            neighbor_index=neighbor_index,
            has_neighbor=self.has_neighbor.index_select(0, indices),
            action_mask=self.action_mask.index_select(0, indices),
            segments=PlaceSegments(place_batch, len(indices), counts=counts),
        )
        if terms is not None:
            data.observation_terms = {
                **dict(zip(per_place, rows[1:], strict=True)),
                **{name: value.index_select(0, indices) for name, value in per_sample.items()},
            }
        return data


#: The observation key under which :class:`RolloutSamples` replace a padded minibatch.
ROLLOUT_SAMPLES = "rollout_samples"


class RolloutSamples:
    """A minibatch as rollout sample indices into a :class:`DecodedRollout`.

    What :class:`~sb3_satgraph.training.buffers.GraphRolloutBuffer` hands to the policy
    (``{ROLLOUT_SAMPLES: RolloutSamples(...)}``) instead of padded observation arrays;
    the policy assembles the graph it needs from it.
    """

    def __init__(self, rollout: DecodedRollout, indices: th.Tensor) -> None:
        self.rollout = rollout
        self.indices = th.as_tensor(indices, dtype=th.long).reshape(-1)

    def __len__(self) -> int:
        return len(self.indices)

    def graph(self, edges: bool = True, terms: TermDicts | None = None) -> HeteroData:
        """The decoded minibatch (see :meth:`DecodedRollout.batch`)."""
        return self.rollout.batch(self.indices, edges=edges, terms=terms)
