"""The graph networks of MODEL.md 8 (thesis section 4.1.2, Figure 4.3) and its ablations.

Every encoder maps a decoded batch (:func:`~sb3_satgraph.policies.decode.decode_observation`)
to what the heads read: the embeddings of the robot's neighbours, the mean of the place
embeddings and the abstract node's embedding; :class:`SATGraphNetwork` scores the
neighbours from them and builds the critic's input.

The network is defined once, by its PyG layers: ``num_layers`` ``HeteroConv`` layers of a
``GCNConv`` between places and a bipartite ``GATv2Conv`` into the abstract node (from the
robot's neighbours in every layer but the last, from every place in the last). Each
encoder's ``reference`` runs those layers as PyG designed them. Its ``forward`` (what
training and acting use) is one loop over the same layers that computes the same function
with less work, through a few named steps, each an identity of the layers' maths:

* :func:`_gcn_pre_activation`: a GCN layer as ``(A h) W^T + b``, the sparse product on
  the layer's input; in the first layer ``[A x, 1]`` depends on the observation alone, so
  it is formed once per rollout (:meth:`SATGraphNetwork.observation_terms`) and the bias
  rides in the weight (:func:`_first_gcn_layer`);
* :func:`_neighbour_attention`: the attention from the robot's ``K`` neighbours as dense
  ``(B, K)`` tensors;
* :func:`_last_layer_readouts`: the last layer's GCN output is read only at the
  neighbours and as its mean over the places, so only those rows of ``A h`` are formed,
  and its attention from every place is fused with them
  (:class:`~sb3_satgraph.policies.pooling.PlaceReadouts`);
* where the native kernels take the arguments (``kernels``, :mod:`~sb3_satgraph.policies.native`),
  the last hidden GCN layer and those readouts run as one fused operator.

``tests/test_fast_path.py`` holds ``forward`` to ``reference`` (outputs and gradients) for
depths, widths and heads, and on every shipped model.
"""

from __future__ import annotations

import warnings

import torch as th
import torch.nn.functional as F
from torch import nn
from torch_geometric.data import HeteroData
from torch_geometric.nn import GATv2Conv, GCNConv, HeteroConv
from torch_geometric.utils import softmax

from sb3_satgraph.envs.observation import IS_ABSTRACT, NUM_NODE_FEATURES
from sb3_satgraph.policies import native
from sb3_satgraph.policies.decode import (
    ABSTRACT,
    NEIGHBOR,
    NEIGHBOR_TO_ABSTRACT,
    PLACE,
    PLACE_TO_ABSTRACT,
    PLACE_TO_PLACE,
)
from sb3_satgraph.policies.pooling import (
    PlaceSegments,
    apply_linear,
    gcn_tail_readouts,
    place_attention_pool,
    place_readouts,
)
from sb3_satgraph.policies.sparse import (
    SymmetricGCNConv,
    gcn_adjacency,
    spread_with_ones,
    symmetric_spmm,
)

GNN_TYPES = ("hetero", "gcn", "static_attention")
#: What the abstract node starts from: ``"constant"`` is the observation's row
#: ``[0, 0, 0, 1, 0, 0]`` (the thesis); ``"pooled"`` is the mean of the place nodes' input
#: rows (with ``is_abstract`` 1). A constant row carries one value, its ``is_abstract`` 1:
#: the first attention whose query it is (layer 1's, or layer 3's for static attention)
#: reads that one column, since weights on its zero entries could never get a gradient
#: (:data:`CONSTANT_QUERY_COLUMNS`).
ABSTRACT_INPUTS = ("constant", "pooled")
#: The columns of the constant abstract row that the attention reads: ``is_abstract``.
CONSTANT_QUERY_COLUMNS = slice(IS_ABSTRACT, IS_ABSTRACT + 1)
#: The thesis's depth, the default of ``num_layers``; :data:`MAX_LAYERS` bounds it.
NUM_LAYERS = 3
MAX_LAYERS = 8
#: Where the last layers run: ``"auto"`` (the native kernels where they take the
#: arguments, PyTorch elsewhere), ``"native"`` (refuse, with the reason, where they do not)
#: or ``"torch"`` (never). Both compute the same function.
KERNELS = ("auto", "native", "torch")
#: Logit of a masked direction: -inf would make 0 * log(0) = NaN in the entropy term.
MASKED_LOGIT = -1e8


def _gcn_spread(adjacency: th.Tensor, h: th.Tensor) -> th.Tensor:
    """``A h``: the aggregation half of a GCN layer (the linear half comes after)."""
    return symmetric_spmm(adjacency, h)


def _gcn_linear(conv: GCNConv, spread: th.Tensor) -> th.Tensor:
    """``spread W^T + b`` with a ``GCNConv``'s weights: ``conv`` applied to ``A h``."""
    return F.linear(spread, conv.lin.weight, conv.bias)


def _weight_with_bias(conv: GCNConv) -> th.Tensor:
    """``[W, b]``: a ``GCNConv``'s weight with its bias as the last column, the weight for
    ``[A h, 1]`` (:func:`spread_with_ones`). The forward then has no bias copy and the
    backward no bias sum."""
    weight = conv.lin.weight
    if conv.bias is None:
        return F.pad(weight, (0, 1))
    return th.cat([weight, conv.bias.view(-1, 1)], dim=1)


class _ConstantInputLinear(th.autograd.Function):
    """``x W^T + b`` for an ``x`` that takes no gradient (a first layer's ``A x``), whose
    weight gradient is formed as ``(x^T g)^T``.

    Autograd's own backward of ``F.linear`` forms it as ``g^T x``: a ``(64, N) @ (N, 7)``
    product, which MKL's AVX2 kernels run several times slower than ``x^T g`` for so few
    columns (``docs/design.md``, "Narrow first-layer products"). The forward is
    ``F.linear`` itself, so the outputs are bit for bit those of the plain layer.
    """

    @staticmethod
    def forward(ctx, x, weight, bias):
        ctx.save_for_backward(x)
        ctx.has_bias = bias is not None
        return F.linear(x, weight, bias)

    @staticmethod
    def backward(ctx, grad):
        (x,) = ctx.saved_tensors
        grad_weight = (x.t() @ grad).t().contiguous()
        grad_bias = grad.sum(0) if ctx.has_bias else None
        return None, grad_weight, grad_bias


def _narrow_linear(x: th.Tensor, weight: th.Tensor, bias: th.Tensor | None = None) -> th.Tensor:
    """``F.linear(x, weight, bias)`` with :class:`_ConstantInputLinear`'s weight gradient
    where only the parameters take gradients."""
    if x.requires_grad or not (weight.requires_grad and th.is_grad_enabled()):
        return F.linear(x, weight, bias)
    return _ConstantInputLinear.apply(x, weight, bias)


def _attention_output(gat: GATv2Conv, messages: th.Tensor, query: th.Tensor) -> th.Tensor:
    """Head merge, residual and bias of a ``GATv2Conv`` (``messages`` ``(B, H, C)``)."""
    if gat.concat:
        out = messages.flatten(-2)
    else:  # the mean over one head is that head
        out = messages.squeeze(-2) if gat.heads == 1 else messages.mean(dim=-2)
    if gat.res is not None and gat.res.bias is None:
        # PyG's residual has no bias of its own: the layer's bias rides in its product.
        return out + F.linear(query, gat.res.weight, gat.bias)
    if gat.res is not None:
        out = out + apply_linear(gat.res, query)
    return out if gat.bias is None else out + gat.bias


#: Score of a masked key: finite, so a query with no keys at all gets zero weights (not
#: NaN) after the softmax, and exp() of it is exactly 0 next to any real key.
_NO_KEY = -1e30


def _neighbour_attention(
    gat: GATv2Conv, keys: th.Tensor, no_key: th.Tensor, query: th.Tensor
) -> th.Tensor:
    """A bipartite ``GATv2Conv`` from at most ``K`` keys per sample to its query, densely.

    Parameters
    ----------
    gat : GATv2Conv
        The layer (its weights; ``add_self_loops=False``, no edge features, no dropout).
    keys : torch.Tensor
        ``(B, K, d_key)`` source embeddings (any rows where ``no_key`` is true).
    no_key : torch.Tensor
        ``(B, K, 1)`` bool, the keys that do not exist.
    query : torch.Tensor
        ``(B, d_query)`` destination embeddings.
    """
    heads, channels = gat.heads, gat.out_channels
    x_l = apply_linear(gat.lin_l, keys).view(*keys.shape[:2], heads, channels)
    x_r = apply_linear(gat.lin_r, query).view(-1, 1, heads, channels)
    scores = _attention_scores(gat, F.leaky_relu(x_l + x_r, gat.negative_slope))  # (B, K, H)
    alpha = th.softmax(scores.masked_fill(no_key, _NO_KEY), dim=1).masked_fill(no_key, 0.0)
    # A product and a sum, not a (B, 1, K) @ (B, K, C) bmm: MKL's batched product of
    # such tiny matrices is slower than both, forward and backward.
    messages = (alpha.unsqueeze(-1) * x_l).sum(dim=1)
    return _attention_output(gat, messages, query)


def _global_attention(
    gat: GATv2Conv, keys: th.Tensor, batch: th.Tensor, query: th.Tensor
) -> th.Tensor:
    """A bipartite ``GATv2Conv`` from every place of a sample to its query.

    ``keys`` ``(N, d_key)`` are the places, ``batch`` ``(N,)`` their sample, ``query``
    ``(B, d_query)`` the abstract nodes.
    """
    heads, channels = gat.heads, gat.out_channels
    num_graphs = len(query)
    x_l = apply_linear(gat.lin_l, keys).view(-1, heads, channels)
    x_r = apply_linear(gat.lin_r, query).view(-1, heads, channels)
    pairs = x_l + x_r.index_select(0, batch)
    scores = _attention_scores(gat, F.leaky_relu(pairs, gat.negative_slope, inplace=True))
    alpha = softmax(scores, batch, num_nodes=num_graphs)  # per sample
    messages = x_l.new_zeros(num_graphs, heads, channels)
    messages.index_add_(0, batch, alpha.unsqueeze(-1) * x_l)
    return _attention_output(gat, messages, query)


def _native_reason(h: th.Tensor, gat: GATv2Conv, adjacency: th.Tensor) -> str | None:
    """Why the native kernels cannot run the last layers on these arguments (None: they
    can)."""
    return native.unusable_reason(h, gat.lin_l.weight, adjacency, gat.heads)


def _require_native(gat: GATv2Conv, hidden_dim: int) -> None:
    """Refuse ``kernels="native"`` up front where this build or these widths cannot."""
    probe = th.zeros(1, hidden_dim)
    adjacency = gcn_adjacency(th.zeros(2, 0, dtype=th.long), 1)
    reason = _native_reason(probe, gat, adjacency)
    if reason is not None:
        raise ValueError(f"kernels='native': {reason}")


def _attention_scores(gat: GATv2Conv, activated: th.Tensor) -> th.Tensor:
    """``att . activated`` per head: one matrix-vector product when there is one head."""
    if gat.heads == 1:
        return (activated.flatten(0, -2) @ gat.att.view(-1, 1)).view(activated.shape[:-1])
    return (activated * gat.att).sum(-1)


def _gather_rows(table: th.Tensor, index: th.Tensor) -> th.Tensor:
    """``table[index]`` for an index of any shape; ``index_select`` (and its ``index_add``
    backward) is several times faster on CPU than advanced indexing."""
    return table.index_select(0, index.reshape(-1)).view(*index.shape, *table.shape[1:])


def place_segments(data: HeteroData) -> PlaceSegments:
    """The decoder's :class:`PlaceSegments` of ``data`` (built here for other graphs)."""
    segments = getattr(data, "place_segments", None)
    if segments is None:
        segments = PlaceSegments(data[PLACE].batch, data.num_graphs)
    return segments


def _mean_per_sample(rows: th.Tensor, batch: th.Tensor, num_graphs: int) -> th.Tensor:
    sums = rows.new_zeros(num_graphs, *rows.shape[1:]).index_add_(0, batch, rows)
    counts = th.bincount(batch, minlength=num_graphs).clamp(min=1).to(rows.dtype)
    return sums / counts.view(-1, *[1] * (rows.dim() - 1))


def _gcn_pre_activation(conv: GCNConv, adjacency: th.Tensor, h: th.Tensor) -> th.Tensor:
    """A GCN layer before its ReLU, ``(A h) W^T + b``: the sparse product runs on the
    layer's input, which is at most as wide as its output in this network."""
    return _gcn_linear(conv, _gcn_spread(adjacency, h))


def _first_gcn_layer(
    conv: GCNConv, spread: th.Tensor, neighbors: th.Tensor
) -> tuple[th.Tensor, th.Tensor]:
    """The first GCN layer from ``[A x, 1]`` (:func:`spread_with_ones`), which reads only
    the observation: its pre-activation at every place, and its output at the robot's
    neighbours ``(B, K, d)``, the next attention's keys.

    The keys are formed from the neighbours' rows of ``[A x, 1]`` rather than gathered
    from the output: the gather's backward would scatter into a place-sized gradient.
    """
    weight = _weight_with_bias(conv)
    keys = th.relu(F.linear(_gather_rows(spread, neighbors), weight))
    return _narrow_linear(spread, weight), keys


class _Graph:
    """What every layer of the fast path reads of a decoded batch."""

    def __init__(self, data: HeteroData) -> None:
        self.adjacency = data[PLACE_TO_PLACE].adjacency
        self.batch = data[PLACE].batch
        self.neighbors = data.neighbor_index
        self.no_key = ~data.neighbor_mask.unsqueeze(-1)
        self.segments = place_segments(data)


def _last_layer_readouts(
    layer: HeteroConv, h: th.Tensor, abstract: th.Tensor, graph: _Graph, use_native: bool
) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """The last layer, read where the heads read it: its GCN output at the neighbours
    ``(B, K, d)`` and as the mean over each sample's places ``(B, d)``, and the abstract
    node after its attention from every place ``(B, d)``.

    ``mean_i ((A h) W^T + b)_i = (mean_i (A h)_i) W^T + b``, so ``W`` multiplies ``K + 1``
    rows per sample, and those rows of ``A h`` are formed from ``h`` directly. One
    attention head is fused with them (:func:`place_readouts`); several heads run PyG's
    scatter softmax densely (:func:`_global_attention`).
    """
    gat, gcn = layer.convs[PLACE_TO_ABSTRACT], layer.convs[PLACE_TO_PLACE]
    rows, segments = graph.neighbors.reshape(-1), graph.segments
    if gat.heads == 1 and (h.requires_grad or use_native):
        messages, rows, mean = place_readouts(gat, h, abstract, graph.adjacency, rows, segments)
        abstract = _attention_output(gat, messages.unsqueeze(1), abstract)
    else:
        # Acting without the native kernels (one sparse product is fewer small operations
        # at batch 1-8 than PlaceReadouts), and several heads.
        if gat.heads == 1:
            messages = place_attention_pool(gat, h, abstract, segments)
            abstract = _attention_output(gat, messages.unsqueeze(1), abstract)
        else:
            abstract = _global_attention(gat, h, graph.batch, abstract)
        spread = _gcn_spread(graph.adjacency, h)
        rows, mean = spread.index_select(0, rows), segments.mean(spread)
    neighbor_rows = _gcn_linear(gcn, rows).view(*graph.neighbors.shape, -1)
    return neighbor_rows, _gcn_linear(gcn, mean), abstract


def _fused_tail_readouts(
    hidden: HeteroConv, last: HeteroConv, z: th.Tensor, abstract: th.Tensor, graph: _Graph
) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """:func:`_last_layer_readouts` of ``relu(gcn(relu(z)))``, ``hidden``'s GCN applied to
    the pre-activation ``z`` of its input, by one native operator
    (:func:`~sb3_satgraph.policies.pooling.gcn_tail_readouts`): it applies both ReLUs
    inside passes it makes anyway and keeps neither activation."""
    gat, gcn = last.convs[PLACE_TO_ABSTRACT], last.convs[PLACE_TO_PLACE]
    messages, rows, mean = gcn_tail_readouts(
        hidden.convs[PLACE_TO_PLACE],
        gat,
        z,
        abstract,
        graph.adjacency,
        graph.neighbors.reshape(-1),
        graph.segments,
    )
    abstract = _attention_output(gat, messages.unsqueeze(1), abstract)
    neighbor_rows = _gcn_linear(gcn, rows).view(*graph.neighbors.shape, -1)
    return neighbor_rows, _gcn_linear(gcn, mean), abstract


class HeteroGraphEncoder(nn.Module):
    """Place nodes with GCNConv, the abstract node with GATv2Conv (thesis Figure 4.3).

    Every layer but the last: ``place -> place`` GCNConv and ``robot's neighbours ->
    abstract`` GATv2Conv; the last layer: ``place -> place`` GCNConv and ``every place ->
    abstract`` GATv2Conv; a ReLU after every layer but the last. With
    ``local_attention=False`` (the static-attention ablation) the layers before the last
    do not update the abstract node, so the last attention's query is its input row.

    Parameters
    ----------
    hidden_dim : int
        Width of every embedding.
    local_attention : bool
        Keep the neighbour -> abstract attention of the layers before the last.
    heads : int
        Attention heads of every GATv2Conv (averaged, so the width stays ``hidden_dim``).
    in_dim : int
        Node feature columns (6, plus any extra observation channels).
    abstract_dim : int, optional
        Columns of the abstract node's input row (``in_dim`` unless given): 1 for the
        constant row, whose only informative entry is ``is_abstract``.
    num_layers : int
        Number of ``HeteroConv`` layers (3 in the thesis).
    kernels : str
        ``"auto"``, ``"native"`` or ``"torch"``: see :data:`KERNELS`.
    """

    def __init__(
        self,
        hidden_dim: int = 64,
        local_attention: bool = True,
        heads: int = 1,
        in_dim: int = NUM_NODE_FEATURES,
        abstract_dim: int | None = None,
        num_layers: int = NUM_LAYERS,
        kernels: str = "auto",
    ):
        super().__init__()
        self.local_attention = local_attention
        self.kernels = kernels
        self.layers = nn.ModuleList()
        place_dim = in_dim
        abstract_dim = in_dim if abstract_dim is None else abstract_dim
        for depth in range(num_layers):
            convs: dict = {PLACE_TO_PLACE: SymmetricGCNConv(place_dim, hidden_dim)}
            attention = (place_dim, abstract_dim), hidden_dim
            gat = dict(heads=heads, concat=False, add_self_loops=False, residual=True)
            if depth == num_layers - 1:
                convs[PLACE_TO_ABSTRACT] = GATv2Conv(*attention, **gat)
                abstract_dim = hidden_dim
            elif local_attention:
                convs[NEIGHBOR_TO_ABSTRACT] = GATv2Conv(*attention, **gat)
                abstract_dim = hidden_dim
            with warnings.catch_warnings():
                # HeteroConv warns that `neighbor` nodes are never updated: by design,
                # they are re-gathered from the place nodes before every layer.
                warnings.filterwarnings("ignore", message=".*do not get updated.*")
                self.layers.append(HeteroConv(convs, aggr="sum"))
            place_dim = hidden_dim
        if kernels == "native":
            _require_native(self.layers[-1].convs[PLACE_TO_ABSTRACT], hidden_dim)

    def _native(self, h: th.Tensor, graph: _Graph) -> bool:
        """Whether the native kernels run the last layers for ``h`` (``kernels``)."""
        if self.kernels == "torch":
            return False
        gat = self.layers[-1].convs[PLACE_TO_ABSTRACT]
        reason = _native_reason(h, gat, graph.adjacency)
        if reason is not None and self.kernels == "native":
            raise ValueError(f"kernels='native': {reason}")
        return reason is None

    def forward(
        self, data: HeteroData, place_spread: th.Tensor | None = None
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Inputs of the heads: neighbours (B, K, h), place mean (B, h), abstract (B, h).

        ``place_spread`` is the first layer's ``[A x, 1]``
        (:meth:`SATGraphNetwork.observation_terms`) where it was computed already;
        otherwise it is computed here.
        """
        graph = _Graph(data)
        x, abstract = data[PLACE].x, data[ABSTRACT].x
        keys = None  # the next attention's keys, gathered where first needed
        hidden, last = self.layers[:-1], self.layers[-1]
        h = x
        fuse = False  # the last hidden GCN and the readouts by the native operator
        for depth, layer in enumerate(hidden):
            attention = layer.convs[NEIGHBOR_TO_ABSTRACT] if self.local_attention else None
            if attention is not None:
                if keys is None:  # this layer's input rows at the neighbours
                    keys = _gather_rows(h, graph.neighbors)
                abstract = th.relu(_neighbour_attention(attention, keys, graph.no_key, abstract))
            gcn = layer.convs[PLACE_TO_PLACE]
            if depth == 0:
                if place_spread is None:
                    place_spread = spread_with_ones(graph.adjacency, x)
                z, keys = _first_gcn_layer(gcn, place_spread, graph.neighbors)
                # Training at depth >= 3 fuses the last hidden layer with the readouts.
                fuse = len(hidden) >= 2 and z.requires_grad and self._native(z, graph)
            elif fuse and depth == len(hidden) - 1:
                return _fused_tail_readouts(layer, last, z, abstract, graph)
            else:
                z, keys = _gcn_pre_activation(gcn, graph.adjacency, h), None
            if fuse and depth == len(hidden) - 2:
                # The fused operator applies this ReLU itself: only the next attention's
                # keys (the neighbours' rows) are needed of the activation.
                if keys is None and self.local_attention:
                    keys = _gather_rows(z, graph.neighbors).relu()
                h = None
            else:
                h = z.relu_()  # in place: addmm keeps no output for its backward
        use_native = not h.requires_grad and self._native(h, graph)
        return _last_layer_readouts(last, h, abstract, graph, use_native)

    def reference(self, data: HeteroData) -> tuple[th.Tensor, th.Tensor]:
        """Every place embedding and the abstract ones, by PyG's layers as designed."""
        adjacency = data[PLACE_TO_PLACE].adjacency
        neighbors = data[NEIGHBOR].place_index
        x_dict = {PLACE: data[PLACE].x, ABSTRACT: data[ABSTRACT].x}
        edge_index_dict = {
            PLACE_TO_PLACE: adjacency,
            NEIGHBOR_TO_ABSTRACT: data[NEIGHBOR_TO_ABSTRACT].edge_index,
            PLACE_TO_ABSTRACT: data[PLACE_TO_ABSTRACT].edge_index,
        }
        for depth, layer in enumerate(self.layers):
            # GATv2 transforms every source node: giving it only the robot's neighbours
            # (not all place nodes) saves two place-sized matrix products per pass.
            x_dict[NEIGHBOR] = x_dict[PLACE][neighbors]
            out = layer(x_dict, edge_index_dict)
            if depth < len(self.layers) - 1:
                out = {key: th.relu(value) for key, value in out.items()}
            x_dict = {**x_dict, **out}
        return x_dict[PLACE], x_dict[ABSTRACT]


class HomogeneousGCNEncoder(nn.Module):
    """The GCN ablation: the abstract node is an ordinary node, ``num_layers`` GCNConv layers.

    The abstract node is joined both ways to every place node and every edge is of one
    kind (thesis section 5.1.2, after Ravichandran et al.).
    """

    def __init__(
        self, hidden_dim: int = 64, in_dim: int = NUM_NODE_FEATURES, num_layers: int = NUM_LAYERS
    ):
        super().__init__()
        dims = [in_dim] + [hidden_dim] * num_layers
        self.layers = nn.ModuleList(
            SymmetricGCNConv(dims[i], dims[i + 1]) for i in range(num_layers)
        )

    def _adjacency(self, data: HeteroData) -> tuple[th.Tensor, th.Tensor]:
        num_places = data[PLACE].num_nodes
        to_abstract = data[PLACE_TO_ABSTRACT].edge_index.clone()
        to_abstract[1] += num_places  # abstract nodes follow the place nodes
        edge_index = th.cat(
            [data[PLACE_TO_PLACE].edge_index, to_abstract, to_abstract.flip(0)], dim=1
        )
        num_nodes = num_places + data[ABSTRACT].num_nodes
        x = th.cat([data[PLACE].x, data[ABSTRACT].x])
        return gcn_adjacency(edge_index, num_nodes, x.dtype), x

    def forward(
        self, data: HeteroData, place_spread: th.Tensor | None = None
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Inputs of the heads: neighbours (B, K, h), place mean (B, h), abstract (B, h).

        ``place_spread`` is accepted for a uniform signature and ignored: this encoder's
        adjacency also joins the abstract nodes.
        """
        adjacency, h = self._adjacency(data)
        num_places = data[PLACE].num_nodes
        hidden, last = self.layers[:-1], self.layers[-1]
        for depth, layer in enumerate(hidden):
            spread = _gcn_spread(adjacency, h)
            linear = _narrow_linear if depth == 0 else F.linear
            h = th.relu(linear(spread, layer.lin.weight, layer.bias))
        # The last layer is linear: its rows are read at the neighbours, the mean and the
        # abstract nodes only.
        spread = _gcn_spread(adjacency, h)
        places = spread[:num_places]
        pooled = _mean_per_sample(places, data[PLACE].batch, data.num_graphs)
        return (
            _gcn_linear(last, _gather_rows(places, data.neighbor_index)),
            _gcn_linear(last, pooled),
            _gcn_linear(last, spread[num_places:]),
        )

    def reference(self, data: HeteroData) -> tuple[th.Tensor, th.Tensor]:
        """Every place embedding and the abstract ones, by PyG's ``GCNConv`` as designed."""
        adjacency, h = self._adjacency(data)
        for depth, layer in enumerate(self.layers):
            h = layer(h, adjacency)
            if depth < len(self.layers) - 1:
                h = th.relu(h)
        num_places = data[PLACE].num_nodes
        return h[:num_places], h[num_places:]


class SATGraphNetwork(nn.Module):
    """Encoder, shared neighbour-scoring MLP and critic input.

    Each of the robot's neighbours is scored from its embedding concatenated with the
    abstract node's; masked directions get :data:`MASKED_LOGIT`. The critic reads the
    abstract embedding and the mean of the place embeddings.

    Parameters
    ----------
    gnn : str
        ``"hetero"`` (ours), ``"gcn"`` or ``"static_attention"``.
    hidden_dim : int
        Width of every embedding.
    heads : int
        Attention heads of the GATv2Conv layers.
    in_dim : int
        Node feature columns of the observation.
    abstract_input : str
        ``"constant"`` (thesis) or ``"pooled"``, see :data:`ABSTRACT_INPUTS`. With
        ``"constant"`` the attention encoders read only the row's ``is_abstract`` column
        (:data:`CONSTANT_QUERY_COLUMNS`), so that every parameter can train; models saved
        with the full-width weights load by keeping those weights' ``is_abstract`` column,
        which computes the same function.
    num_layers : int
        Graph layers, 1 to :data:`MAX_LAYERS` (3 in the thesis).
    kernels : str
        ``"auto"``, ``"native"`` or ``"torch"`` (:data:`KERNELS`): whether the native
        kernels may run the last layers. Not saved with the weights: a loaded model takes
        this build's default.
    """

    def __init__(
        self,
        gnn: str = "hetero",
        hidden_dim: int = 64,
        heads: int = 1,
        in_dim: int = NUM_NODE_FEATURES,
        abstract_input: str = "constant",
        num_layers: int = NUM_LAYERS,
        kernels: str = "auto",
    ):
        super().__init__()
        if gnn not in GNN_TYPES:
            raise ValueError(f"gnn must be one of {GNN_TYPES}, got {gnn!r}")
        if abstract_input not in ABSTRACT_INPUTS:
            raise ValueError(
                f"abstract_input must be one of {ABSTRACT_INPUTS}, got {abstract_input!r}"
            )
        if not isinstance(hidden_dim, int) or hidden_dim < 1:
            raise ValueError(f"hidden_dim must be a positive integer, got {hidden_dim!r}")
        if not isinstance(heads, int) or isinstance(heads, bool) or heads < 1:
            raise ValueError(f"heads must be a positive integer, got {heads!r}")
        if (
            not isinstance(num_layers, int)
            or isinstance(num_layers, bool)
            or not 1 <= num_layers <= MAX_LAYERS
        ):
            raise ValueError(
                f"num_layers must be an integer in [1, {MAX_LAYERS}], got {num_layers!r}"
            )
        if kernels not in KERNELS:
            raise ValueError(f"kernels must be one of {KERNELS}, got {kernels!r}")
        if gnn == "gcn" and heads != 1:
            raise ValueError(f"heads must be 1 for gnn='gcn' (it has no attention), got {heads}")
        self.gnn = gnn
        self.hidden_dim = hidden_dim
        self.num_layers = num_layers
        self.abstract_input = abstract_input
        if gnn == "gcn":
            self.encoder: nn.Module = HomogeneousGCNEncoder(hidden_dim, in_dim, num_layers)
        else:
            self.encoder = HeteroGraphEncoder(
                hidden_dim,
                gnn == "hetero",
                heads,
                in_dim,
                1 if self._narrow_query else None,
                num_layers,
                kernels,
            )
        # The output layer has no bias: it would add one number to every neighbour's
        # score, which the softmax over them ignores, so it could never get a gradient.
        self.score = nn.Sequential(
            nn.Linear(2 * hidden_dim, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, 1, bias=False)
        )
        self.register_load_state_dict_pre_hook(SATGraphNetwork._upgrade_saved_state)
        self.critic = nn.Sequential(nn.Linear(2 * hidden_dim, hidden_dim), nn.ReLU())

    @property
    def _narrow_query(self) -> bool:
        """Whether the abstract node's input is the constant row's ``is_abstract`` column:
        the attention encoders with ``abstract_input="constant"``. (In the GCN ablation the
        abstract node is an ordinary node, whose row is aggregated with its neighbours'.)"""
        return self.gnn != "gcn" and self.abstract_input == "constant"

    def _query_attention(self) -> GATv2Conv:
        """The first GATv2Conv whose query is the abstract node's input row."""
        for layer in self.encoder.layers:
            for edge in (NEIGHBOR_TO_ABSTRACT, PLACE_TO_ABSTRACT):
                if edge in layer.convs:
                    return layer.convs[edge]
        raise AssertionError("an attention encoder has an attention into the abstract node")

    def _upgrade_saved_state(self, state_dict: dict, prefix: str, *args) -> None:
        """Load a state dict saved with parameters this network no longer creates.

        * The scoring MLP's output bias: one number added to every neighbour's score,
          which no softmax, action or gradient ever saw (it is dropped).
        * A full-width query on the constant row: such a model's ``lin_r`` and residual
          multiply ``[0, .., 1 (is_abstract), .., 0]``, so only their ``is_abstract``
          column ever acted (or trained); keeping it alone gives the same outputs to the
          last bit (the other products were exact zeros).
        """
        state_dict.pop(f"{prefix}score.2.bias", None)
        if not self._narrow_query:
            return
        gat = self._query_attention()
        name = next(name for name, module in self.named_modules() if module is gat)
        for part in ("lin_r", "res"):
            key = f"{prefix}{name}.{part}.weight"
            saved = state_dict.get(key)
            if saved is not None and saved.dim() == 2 and saved.shape[1] > 1:
                state_dict[key] = saved[:, CONSTANT_QUERY_COLUMNS].clone()

    def _pooled_abstract_input(self, data: HeteroData) -> th.Tensor:
        """The pooled abstract row of each sample: its places' mean input, ``is_abstract`` 1."""
        pooled_input = _mean_per_sample(data[PLACE].x, data[PLACE].batch, data.num_graphs)
        pooled_input[:, IS_ABSTRACT] = 1.0
        return pooled_input

    def observation_terms(
        self, data: HeteroData
    ) -> tuple[dict[str, th.Tensor], dict[str, th.Tensor]]:
        """What :meth:`forward` derives from the observation alone, per place and per sample.

        None of it depends on the parameters, so
        :class:`~sb3_satgraph.training.buffers.GraphRolloutBuffer` computes it once per
        rollout (:meth:`~sb3_satgraph.policies.decode.DecodedRollout.terms`) instead of in
        every epoch; ``forward`` reads it from ``data.observation_terms`` when it is there.

        Returns
        -------
        tuple of dict
            Per place: ``place_spread``, layer 1's ``[A x, 1]`` (not for the GCN ablation,
            whose adjacency also joins the abstract nodes). Per sample: ``abstract_input``,
            the pooled abstract row (with ``abstract_input="pooled"``) or the constant
            row's ``is_abstract`` column (with ``"constant"``, the attention encoders).
        """
        places, samples = {}, {}
        if self.gnn != "gcn":
            places["place_spread"] = spread_with_ones(data[PLACE_TO_PLACE].adjacency, data[PLACE].x)
        if self.abstract_input == "pooled":
            samples["abstract_input"] = self._pooled_abstract_input(data)
        elif self._narrow_query:
            samples["abstract_input"] = data[ABSTRACT].x[:, CONSTANT_QUERY_COLUMNS].contiguous()
        return places, samples

    def _heads(
        self, neighbors: th.Tensor, pooled: th.Tensor, abstract: th.Tensor, data: HeteroData
    ) -> tuple[th.Tensor, th.Tensor]:
        pairs = th.cat([neighbors, abstract.unsqueeze(1).expand_as(neighbors)], dim=-1)
        hidden, output = self.score[0], self.score[2]  # Linear, ReLU, Linear
        logits = apply_linear(output, apply_linear(hidden, pairs).relu_()).squeeze(-1)
        logits = logits.masked_fill(~data.action_mask, MASKED_LOGIT)
        critic = apply_linear(self.critic[0], th.cat([abstract, pooled], dim=-1)).relu_()
        return logits, critic

    def forward(self, data: HeteroData) -> tuple[th.Tensor, th.Tensor]:
        """Masked action logits ``(B, K)`` and the critic's latent ``(B, hidden_dim)``."""
        terms = getattr(data, "observation_terms", None)
        if terms is None:
            places, samples = self.observation_terms(data)
            terms = {**places, **samples}
        if "abstract_input" in terms:
            data[ABSTRACT].x = terms["abstract_input"]
        return self._heads(*self.encoder(data, terms.get("place_spread")), data)

    def reference(self, data: HeteroData) -> tuple[th.Tensor, th.Tensor]:
        """:meth:`forward` through the encoder's PyG-layer path (same outputs, slower)."""
        _, samples = self.observation_terms(data)
        if "abstract_input" in samples:
            data[ABSTRACT].x = samples["abstract_input"]
        place, abstract = self.encoder.reference(data)
        pooled = _mean_per_sample(place, data[PLACE].batch, data.num_graphs)
        return self._heads(place[data.neighbor_index], pooled, abstract, data)
