"""THE COMPARISON NETWORK of ``make bench`` (not used by the package).

Our ``hetero`` network (thesis Figure 4.3) written the plain PyTorch Geometric way, as a
user following PyG's tutorials would: one ``HeteroData`` per sample with its padding
stripped in a Python loop, ``Batch.from_data_list``, and stock ``GCNConv`` (self-loops and
normalisation on every call) and ``GATv2Conv`` inside ``HeteroConv``. Its parameters have
the same names and shapes as ``SATGraphNetwork(gnn="hetero")``, so a shipped model's
weights load into it and both give the same outputs (``bench_policy.py`` checks this):
the speed ratios of ``make bench`` compare two implementations of one function.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from torch import nn
from torch_geometric.data import Batch, HeteroData
from torch_geometric.nn import GATv2Conv, GCNConv, HeteroConv
from torch_geometric.utils import scatter

from sb3_satgraph.envs.observation import IS_ABSTRACT
from sb3_satgraph.policies import SATGraphPolicy
from sb3_satgraph.policies.networks import MASKED_LOGIT, NUM_LAYERS
from sb3_satgraph.policies.policy import SATGraphExtractor

P2P = ("place", "adjacent", "place")
N2A = ("place", "seen_by", "abstract")
P2A = ("place", "part_of", "abstract")


def to_data_list(obs: dict[str, th.Tensor]) -> list[HeteroData]:
    """One ``HeteroData`` per padded observation, padding removed sample by sample."""
    graphs = []
    for b in range(len(obs["x"])):
        nodes = int(obs["node_mask"][b].sum())
        x = obs["x"][b, :nodes]
        abstract = int(th.nonzero(x[:, IS_ABSTRACT] > 0.5)[0])
        keep = th.arange(nodes) != abstract
        new_index = th.cumsum(keep.long(), 0) - 1
        edges = obs["edge_index"][b][:, obs["edge_mask"][b] > 0.5].round().long()
        neighbors = obs["neighbors"][b].round().long()
        present = neighbors >= 0
        data = HeteroData()
        data["place"].x = x[keep]
        data["abstract"].x = x[abstract : abstract + 1]
        data[P2P].edge_index = new_index[edges]
        data[N2A].edge_index = th.stack(
            [new_index[neighbors[present]], th.zeros(int(present.sum()), dtype=th.long)]
        )
        data[P2A].edge_index = th.stack(
            [th.arange(int(keep.sum())), th.zeros(int(keep.sum()), dtype=th.long)]
        )
        # Not named *index: Batch would offset it by a node count of its own choosing.
        data.neighbor_slot = th.where(present, new_index[neighbors.clamp(min=0)], 0).view(1, 4)
        data.action_mask = (obs["action_mask"][b] > 0.5).view(1, 4)
        graphs.append(data)
    return graphs


class PlainHeteroNetwork(nn.Module):
    """``SATGraphNetwork(gnn="hetero")`` with stock PyG layers on a ``Batch`` of samples."""

    def __init__(
        self,
        hidden_dim: int = 64,
        in_dim: int = 6,
        abstract_input: str = "constant",
        num_layers: int = NUM_LAYERS,
    ):
        super().__init__()
        self.hidden_dim = hidden_dim
        self.abstract_input = abstract_input
        self.layers = nn.ModuleList()
        place_dim = in_dim
        # The constant abstract row is read by its is_abstract column alone, as ours is.
        abstract_dim = 1 if abstract_input == "constant" else in_dim
        gat = dict(heads=1, concat=False, add_self_loops=False, residual=True)
        for layer in range(num_layers):
            attention = GATv2Conv((place_dim, abstract_dim), hidden_dim, **gat)
            convs = {P2P: GCNConv(place_dim, hidden_dim)}
            convs[N2A if layer < num_layers - 1 else P2A] = attention
            self.layers.append(HeteroConv(convs, aggr="sum"))
            place_dim = abstract_dim = hidden_dim
        self.score = nn.Sequential(
            nn.Linear(2 * hidden_dim, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, 1, bias=False)
        )
        self.critic = nn.Sequential(nn.Linear(2 * hidden_dim, hidden_dim), nn.ReLU())

    def load_from(self, network: nn.Module) -> None:
        """Copy the weights of a ``SATGraphNetwork(gnn="hetero")``."""
        ours = network.state_dict()
        renamed = {
            key.replace("encoder.", "").replace(
                "neighbor___seen_by___abstract", "place___seen_by___abstract"
            ): value
            for key, value in ours.items()
        }
        self.load_state_dict(renamed)

    def forward(self, obs: dict[str, th.Tensor]) -> tuple[th.Tensor, th.Tensor]:
        batch = Batch.from_data_list(to_data_list(obs))
        x_dict = {"place": batch["place"].x, "abstract": batch["abstract"].x}
        if self.abstract_input == "pooled":
            pooled = scatter(x_dict["place"], batch["place"].batch, 0, reduce="mean")
            pooled[:, IS_ABSTRACT] = 1.0
            x_dict["abstract"] = pooled
        else:
            x_dict["abstract"] = x_dict["abstract"][:, IS_ABSTRACT : IS_ABSTRACT + 1]
        edges = {key: batch[key].edge_index for key in (P2P, N2A, P2A)}
        for depth, layer in enumerate(self.layers):
            out = layer(x_dict, edges)
            if depth < len(self.layers) - 1:
                out = {key: th.relu(value) for key, value in out.items()}
            x_dict = out
        place, abstract = x_dict["place"], x_dict["abstract"]
        offsets = batch["place"].ptr[:-1].view(-1, 1)
        neighbors = place[batch.neighbor_slot + offsets]
        pairs = th.cat([neighbors, abstract.unsqueeze(1).expand_as(neighbors)], dim=-1)
        logits = self.score(pairs).squeeze(-1).masked_fill(~batch.action_mask, MASKED_LOGIT)
        pooled = scatter(place, batch["place"].batch, 0, reduce="mean")
        return logits, self.critic(th.cat([abstract, pooled], dim=-1))


class PlainExtractor(SATGraphExtractor):
    """SB3 features extractor running :class:`PlainHeteroNetwork`."""

    def __init__(self, observation_space, **kwargs: Any) -> None:
        super().__init__(observation_space, **kwargs)
        ours = self.network
        self.network = PlainHeteroNetwork(
            ours.hidden_dim, observation_space["x"].shape[-1], ours.abstract_input, ours.num_layers
        )

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        logits, critic = self.network(observations)
        return th.cat([logits, critic], dim=1)


class PlainPyGPolicy(SATGraphPolicy):
    """``SATGraphPolicy`` whose extractor is the plain-PyG network (benchmarks only)."""

    def _init_graph_policy(self, *args: Any) -> dict[str, Any]:
        kwargs = super()._init_graph_policy(*args)
        kwargs["features_extractor_class"] = PlainExtractor
        return kwargs


def same_outputs(ours: nn.Module, plain: PlainHeteroNetwork, obs: dict[str, np.ndarray]) -> float:
    """Largest absolute difference of logits and critic latents on ``obs``."""
    from sb3_satgraph.policies.decode import decode_observation

    tensors = {k: th.as_tensor(v) for k, v in obs.items()}
    plain.load_from(ours)
    with th.no_grad():
        a = ours(decode_observation(tensors))
        b = plain(tensors)
    return max(float((x - y).abs().max()) for x, y in zip(a, b, strict=True))
