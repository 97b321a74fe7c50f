"""The graph networks of MODEL.md 8 (thesis section 4.1.2, Figure 4.3) and its ablations.

Every encoder maps a decoded batch (:func:`~sb3_satgraph.policies.decode.decode_observation`)
to what the heads read: the embeddings of the robot's neighbours, the mean of the place
embeddings and the abstract node's embedding; :class:`SATGraphNetwork` scores the
neighbours from them and builds the critic's input.

Each encoder has two paths that compute the same function from the same parameters:

* ``reference`` runs the PyG layers as designed (``HeteroConv`` over ``GCNConv`` and
  bipartite ``GATv2Conv``) and returns every place embedding;
* ``forward`` (what training and acting use) does less work for the same outputs, which is
  where a laptop's SGD time goes (``benchmarks/profile_policy.py``):

  - a GCN layer is ``(A h) W^T + b`` rather than ``A (h W^T) + b``: the product with the
    sparse ``A`` runs on the narrow input of layer 1 (6-9 columns, not 64), and the bias
    rides in the matrix product;
  - layer 1's ``A x`` reads only the observation (:meth:`SATGraphNetwork.observation_terms`):
    it is formed as ``[A x, 1]``, so the bias is a column of the weight, and a decoded
    rollout forms it once for every epoch (``GraphRolloutBuffer``);
  - the last GCN layer is linear and only its rows at the robot's neighbours and its mean
    over the places are read, so ``W`` multiplies ``4 + 1`` rows per sample instead of
    every place (``mean(A h) W^T + b = mean((A h) W^T + b)``), and those ``A h`` rows and
    that mean are formed from ``h`` directly, without ``A h`` at every place
    (:class:`~sb3_satgraph.policies.pooling.PlaceReadouts`);
  - the neighbours' attention (at most 4 keys per sample) runs on dense ``(B, 4)``
    tensors, transforming only the neighbours, instead of a scatter softmax;
  - layer 3's attention from every place (one head) and that GCN readout are one
    autograd function with a hand-written backward, and sums over a sample's places are
    CSR products (:mod:`~sb3_satgraph.policies.pooling`);
  - where the native kernels are built (:mod:`~sb3_satgraph.policies.native`), training
    runs layer 2's GCN and layer 3's readouts in C from layer 1's pre-activation
    (``NativeGCNTail``), and acting runs layer 3's readouts in C.

``tests/test_fast_path.py`` checks that both paths agree to 1e-5 on shipped models.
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
NUM_LAYERS = 3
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
    product that MKL runs 5-14x slower than ``x^T g`` for these 7-10 columns on an AMD
    EPYC (``docs/design.md``, "An AVX2 machine has other costs"). The forward is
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
    """A bipartite ``GATv2Conv`` from at most 4 keys per sample to its query, densely.

    Parameters
    ----------
    gat : GATv2Conv
        The layer (its weights; ``add_self_loops=False``, no edge features, no dropout).
    keys : torch.Tensor
        ``(B, 4, d_key)`` source embeddings (any rows where ``key_mask`` is false).
    no_key : torch.Tensor
        ``(B, 4, 1)`` bool, the keys that do not exist.
    query : torch.Tensor
        ``(B, d_query)`` destination embeddings.
    """
    heads, channels = gat.heads, gat.out_channels
    x_l = apply_linear(gat.lin_l, keys).view(*keys.shape[:2], heads, channels)
    x_r = apply_linear(gat.lin_r, query).view(-1, 1, heads, channels)
    scores = _attention_scores(gat, F.leaky_relu(x_l + x_r, gat.negative_slope))  # (B, 4, H)
    alpha = th.softmax(scores.masked_fill(no_key, _NO_KEY), dim=1).masked_fill(no_key, 0.0)
    # A product and a sum, not a (B, 1, 4) @ (B, 4, C) bmm: MKL's batched product of
    # these tiny matrices is 3x slower forward and backward (AMD EPYC, MKL 2024.2).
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


class HeteroGraphEncoder(nn.Module):
    """Place nodes with GCNConv, the abstract node with GATv2Conv (thesis Figure 4.3).

    Layers 1 and 2: ``place -> place`` GCNConv and ``robot's neighbours -> abstract``
    GATv2Conv; layer 3: ``place -> place`` GCNConv and ``every place -> abstract``
    GATv2Conv. With ``local_attention=False`` (the static-attention ablation) layers 1 and
    2 do not update the abstract node, so layer 3's attention query is always the same.

    Parameters
    ----------
    hidden_dim : int
        Width of every embedding.
    local_attention : bool
        Keep the neighbour -> abstract attention of layers 1 and 2.
    heads : int
        Attention heads of every GATv2Conv (averaged, so the width stays ``hidden_dim``).
    in_dim : int
        Node feature columns (6, plus any extra observation channels).
    abstract_dim : int, optional
        Columns of the abstract node's input row (``in_dim`` unless given): 1 for the
        constant row, whose only informative entry is ``is_abstract``.
    """

    def __init__(
        self,
        hidden_dim: int = 64,
        local_attention: bool = True,
        heads: int = 1,
        in_dim: int = NUM_NODE_FEATURES,
        abstract_dim: int | None = None,
    ):
        super().__init__()
        self.local_attention = local_attention
        self.layers = nn.ModuleList()
        place_dim = in_dim
        abstract_dim = in_dim if abstract_dim is None else abstract_dim
        for layer in range(NUM_LAYERS):
            convs: dict = {
                PLACE_TO_PLACE: SymmetricGCNConv(place_dim, hidden_dim),
            }
            attention = (place_dim, abstract_dim), hidden_dim
            gat = dict(heads=heads, concat=False, add_self_loops=False, residual=True)
            if layer < NUM_LAYERS - 1 and local_attention:
                convs[NEIGHBOR_TO_ABSTRACT] = GATv2Conv(*attention, **gat)
                abstract_dim = hidden_dim
            elif layer == NUM_LAYERS - 1:
                convs[PLACE_TO_ABSTRACT] = GATv2Conv(*attention, **gat)
                abstract_dim = hidden_dim
            with warnings.catch_warnings():
                # HeteroConv warns that `neighbor` nodes are never updated: by design,
                # they are re-gathered from the place nodes before every layer.
                warnings.filterwarnings("ignore", message=".*do not get updated.*")
                self.layers.append(HeteroConv(convs, aggr="sum"))
            place_dim = hidden_dim

    def forward(
        self, data: HeteroData, place_spread: th.Tensor | None = None
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Inputs of the heads: neighbours (B, 4, h), place mean (B, h), abstract (B, h).

        ``place_spread`` is layer 1's ``[A x, 1]`` (:meth:`SATGraphNetwork.observation_terms`)
        where it was computed already; otherwise it is computed here.
        """
        adjacency = data[PLACE_TO_PLACE].adjacency
        batch = data[PLACE].batch
        neighbors, neighbor_mask = data.neighbor_index, data.neighbor_mask
        place, abstract = data[PLACE].x, data[ABSTRACT].x
        # The neighbours' rows of the current place embeddings, the attention's keys. After
        # layer 1 they are recomputed from layer 1's input rows (4 per sample) instead of
        # gathered from its output: the gather's backward would scatter into a zero
        # place-sized gradient.
        neighbor_rows = _gather_rows(place, neighbors)
        no_key = ~neighbor_mask.unsqueeze(-1)
        last = self.layers[-1]
        gat, gcn = last.convs[PLACE_TO_ABSTRACT], last.convs[PLACE_TO_PLACE]
        segments = place_segments(data)
        tail = False  # layer 2's GCN and layer 3's readouts by the native kernels
        for layer in self.layers[:-1]:
            gcn_layer = layer.convs[PLACE_TO_PLACE]
            first = layer is self.layers[0]
            if first:
                # Layer 1's aggregation reads only the observation: [A x, 1], given or
                # computed once, and the bias rides in the weight.
                spread = (
                    place_spread if place_spread is not None else spread_with_ones(adjacency, place)
                )
                weight = _weight_with_bias(gcn_layer)
            elif not tail:
                spread = _gcn_spread(adjacency, place)
            if NEIGHBOR_TO_ABSTRACT in layer.convs:
                attention = layer.convs[NEIGHBOR_TO_ABSTRACT]
                attended = _neighbour_attention(attention, neighbor_rows, no_key, abstract)
                abstract = th.relu(attended)
            if first:
                neighbor_rows = th.relu(F.linear(_gather_rows(spread, neighbors), weight))
                place = _narrow_linear(spread, weight)  # layer 1's pre-activation
                tail = (
                    gat.heads == 1
                    and place.requires_grad
                    and native.usable(place, gat.lin_l.weight, adjacency)
                )
                if not tail:
                    place = place.relu_()
            elif tail:
                layer2_gcn = gcn_layer
            else:  # in place: addmm keeps no output
                place = F.linear(spread, gcn_layer.lin.weight, gcn_layer.bias).relu_()
        # Layer 3: the abstract node attends to every place; of the GCN only the
        # neighbours' rows and the mean are read, computed from `place` directly.
        rows = neighbors.reshape(-1)
        if tail:
            messages, rows, mean = gcn_tail_readouts(
                layer2_gcn, gat, place, abstract, adjacency, rows, segments
            )
            abstract = _attention_output(gat, messages.unsqueeze(1), abstract)
        elif gat.heads == 1 and (
            place.requires_grad or native.usable(place, gat.lin_l.weight, adjacency)
        ):
            messages, rows, mean = place_readouts(gat, place, abstract, adjacency, rows, segments)
            abstract = _attention_output(gat, messages.unsqueeze(1), abstract)
        else:
            # Acting without the native kernels (one sparse product is fewer small
            # operations at batch 1-8 than PlaceReadouts) and several heads.
            if gat.heads == 1:
                messages = place_attention_pool(gat, place, abstract, segments)
                abstract = _attention_output(gat, messages.unsqueeze(1), abstract)
            else:
                abstract = _global_attention(gat, place, batch, abstract)
            spread = _gcn_spread(adjacency, place)
            rows, mean = spread.index_select(0, rows), segments.mean(spread)
        neighbor_rows = _gcn_linear(gcn, rows).view(*neighbors.shape, -1)
        pooled = _gcn_linear(gcn, mean)
        return neighbor_rows, pooled, abstract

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
            if depth < NUM_LAYERS - 1:
                out = {key: th.relu(value) for key, value in out.items()}
            x_dict = {**x_dict, **out}
        return x_dict[PLACE], x_dict[ABSTRACT]


class HomogeneousGCNEncoder(nn.Module):
    """The GCN ablation: the abstract node is an ordinary node, three GCNConv layers.

    The abstract node is joined both ways to every place node and every edge is of one
    kind (thesis section 5.1.2, after Ravichandran et al.).
    """

    def __init__(self, hidden_dim: int = 64, in_dim: int = NUM_NODE_FEATURES):
        super().__init__()
        dims = [in_dim] + [hidden_dim] * NUM_LAYERS
        self.layers = nn.ModuleList(
            SymmetricGCNConv(dims[i], dims[i + 1]) for i in range(NUM_LAYERS)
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
        """Inputs of the heads: neighbours (B, 4, h), place mean (B, h), abstract (B, h).

        ``place_spread`` is accepted for a uniform signature and ignored: this encoder's
        adjacency also joins the abstract nodes.
        """
        adjacency, h = self._adjacency(data)
        num_places = data[PLACE].num_nodes
        for depth, layer in enumerate(self.layers):
            spread = _gcn_spread(adjacency, h)
            if depth == 0:
                h = th.relu(_narrow_linear(spread, layer.lin.weight, layer.bias))
            elif depth < NUM_LAYERS - 1:
                h = th.relu(_gcn_linear(layer, spread))
        places = spread[:num_places]
        pooled = _mean_per_sample(places, data[PLACE].batch, data.num_graphs)
        return (
            _gcn_linear(layer, _gather_rows(places, data.neighbor_index)),
            _gcn_linear(layer, pooled),
            _gcn_linear(layer, spread[num_places:]),
        )

    def reference(self, data: HeteroData) -> tuple[th.Tensor, th.Tensor]:
        """Every place embedding and the abstract ones, by PyG's ``GCNConv`` as designed."""
        adjacency, h = self._adjacency(data)
        for depth, layer in enumerate(self.layers):
            h = layer(h, adjacency)
            if depth < NUM_LAYERS - 1:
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
    """

    def __init__(
        self,
        gnn: str = "hetero",
        hidden_dim: int = 64,
        heads: int = 1,
        in_dim: int = NUM_NODE_FEATURES,
        abstract_input: str = "constant",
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
        if not isinstance(heads, int) or heads < 1:
            raise ValueError(f"heads must be a positive integer, got {heads!r}")
        self.gnn = gnn
        self.hidden_dim = hidden_dim
        self.abstract_input = abstract_input
        if gnn == "gcn":
            self.encoder: nn.Module = HomogeneousGCNEncoder(hidden_dim, in_dim)
        else:
            self.encoder = HeteroGraphEncoder(
                hidden_dim, gnn == "hetero", heads, in_dim, 1 if self._narrow_query else None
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
        """Masked action logits ``(B, 4)`` and the critic's latent ``(B, hidden_dim)``."""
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
