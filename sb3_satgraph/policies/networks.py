"""The graph networks of MODEL.md 8 (thesis section 4.1.2, Figure 4.3) and its ablations.

Every encoder maps a decoded batch (:func:`~sb3_satgraph.policies.decode.decode_observation`)
to place-node and abstract-node embeddings; :class:`SATGraphNetwork` scores the robot's
neighbours from them and builds the critic's input.
"""

from __future__ import annotations

import warnings

import torch as th
from torch import nn
from torch_geometric.data import HeteroData
from torch_geometric.nn import GATv2Conv, HeteroConv
from torch_geometric.utils import scatter

from sb3_satgraph.envs.observation import IS_ABSTRACT, NUM_NODE_FEATURES
from sb3_satgraph.policies.decode import (
    ABSTRACT,
    NEIGHBOR,
    NEIGHBOR_TO_ABSTRACT,
    PLACE,
    PLACE_TO_ABSTRACT,
    PLACE_TO_PLACE,
)
from sb3_satgraph.policies.sparse import SymmetricGCNConv, gcn_adjacency

GNN_TYPES = ("hetero", "gcn", "static_attention")
#: What the abstract node starts from: ``"constant"`` is the observation's row
#: ``[0, 0, 0, 1, 0, 0]`` (the thesis); ``"pooled"`` is the mean of the place nodes' input
#: rows (with ``is_abstract`` 1). A constant query row leaves every weight that multiplies
#: its zero entries (layer 1's GATv2 ``lin_r`` and residual) with exactly zero gradient.
ABSTRACT_INPUTS = ("constant", "pooled")
NUM_LAYERS = 3
#: Logit of a masked direction: -inf would make 0 * log(0) = NaN in the entropy term.
MASKED_LOGIT = -1e8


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
    """

    def __init__(
        self,
        hidden_dim: int = 64,
        local_attention: bool = True,
        heads: int = 1,
        in_dim: int = NUM_NODE_FEATURES,
    ):
        super().__init__()
        self.local_attention = local_attention
        self.layers = nn.ModuleList()
        place_dim = abstract_dim = in_dim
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

    def forward(self, data: HeteroData) -> tuple[th.Tensor, th.Tensor]:
        num_places = data[PLACE].num_nodes
        adjacency = gcn_adjacency(data[PLACE_TO_PLACE].edge_index, num_places)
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

    def forward(self, data: HeteroData) -> tuple[th.Tensor, th.Tensor]:
        num_places = data[PLACE].num_nodes
        to_abstract = data[PLACE_TO_ABSTRACT].edge_index.clone()
        to_abstract[1] += num_places  # abstract nodes follow the place nodes
        edge_index = th.cat(
            [data[PLACE_TO_PLACE].edge_index, to_abstract, to_abstract.flip(0)], dim=1
        )
        num_nodes = num_places + data[ABSTRACT].num_nodes
        adjacency = gcn_adjacency(edge_index, num_nodes)
        h = th.cat([data[PLACE].x, data[ABSTRACT].x])
        for depth, layer in enumerate(self.layers):
            h = layer(h, adjacency)
            if depth < NUM_LAYERS - 1:
                h = th.relu(h)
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
        ``"constant"`` (thesis) or ``"pooled"``, see :data:`ABSTRACT_INPUTS`.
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
            self.encoder = HeteroGraphEncoder(hidden_dim, gnn == "hetero", heads, in_dim)
        self.score = nn.Sequential(
            nn.Linear(2 * hidden_dim, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, 1)
        )
        self.critic = nn.Sequential(nn.Linear(2 * hidden_dim, hidden_dim), nn.ReLU())

    def forward(self, data: HeteroData) -> tuple[th.Tensor, th.Tensor]:
        """Masked action logits ``(B, 4)`` and the critic's latent ``(B, hidden_dim)``."""
        if self.abstract_input == "pooled":
            pooled_input = scatter(
                data[PLACE].x, data[PLACE].batch, dim=0, dim_size=data.num_graphs, reduce="mean"
            )
            pooled_input[:, IS_ABSTRACT] = 1.0
            data[ABSTRACT].x = pooled_input
        place, abstract = self.encoder(data)
        neighbors = place[data.neighbor_index]  # (B, 4, h): only these need a score
        pairs = th.cat([neighbors, abstract.unsqueeze(1).expand_as(neighbors)], dim=-1)
        logits = self.score(pairs).squeeze(-1)
        logits = logits.masked_fill(~data.action_mask, MASKED_LOGIT)
        pooled = scatter(place, data[PLACE].batch, dim=0, dim_size=data.num_graphs, reduce="mean")
        return logits, self.critic(th.cat([abstract, pooled], dim=-1))
