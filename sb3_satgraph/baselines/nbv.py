"""Next-best-view planning on the robot's egocentric subgraph (thesis 5.1.1, MODEL.md 9)."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from sb3_satgraph.baselines.base import Agent
from sb3_satgraph.world import model


class NBVAgent(Agent):
    """NBV(m, m_p): score every move sequence of length ``horizon`` inside ``hops`` hops.

    The score of a sequence is the expected entropy it removes over its steps, computed
    with the world model's own maths restricted to the egocentric subgraph of the nodes
    within ``hops`` hops of the robot:

    * search: the search map on the subgraph, zeroed in each view and diffused on target
      ticks with the subgraph's own mean adjacency (:func:`model.diffuse_search_map`);
    * tracking: each discovered target's belief, predicted on target ticks
      (:func:`model.predict_beliefs`) and conditioned on not being seen
      (:func:`model.miss_update`); a detection leaves entropy 0, so the expected entropy
      at the end is ``P(never detected) * H(belief given no detection)`` (a target once
      detected is taken to stay sharp for the rest of the short horizon).

    The first move of the best sequence is taken; ties are broken uniformly at random
    with the agent's generator. Only targets whose belief can be seen within the
    horizon are simulated: the others contribute the same to every sequence.

    In a team (MODEL.md 11) robots plan in robot order, and robot i scores its sequences
    with the sequences already chosen by robots ``0 .. i-1`` applied: at each step of the
    horizon the simulated sensing is the union of robot i's view and the views of the
    earlier robots' planned nodes at that step, as the team senses. One robot is the case
    with no earlier sequences.

    Parameters
    ----------
    hops : int
        Radius m of the egocentric subgraph (>= 1).
    horizon : int
        Sequence length m_p (1 <= horizon <= hops).
    search_weight, track_weight : float
        Weights of the two terms (the thesis's "search prioritized" variant raises the
        search weight).
    """

    def __init__(
        self, hops: int = 3, horizon: int = 1, search_weight: float = 1.0, track_weight: float = 1.0
    ) -> None:
        if not isinstance(hops, int) or hops < 1:
            raise ValueError(f"hops must be an integer >= 1, got {hops!r}")
        if not isinstance(horizon, int) or not 1 <= horizon <= hops:
            raise ValueError(f"horizon must be an integer in [1, hops={hops}], got {horizon!r}")
        for label, weight in (("search_weight", search_weight), ("track_weight", track_weight)):
            if not np.isfinite(weight) or weight < 0:
                raise ValueError(f"{label} must be finite and >= 0, got {weight!r}")
        self.hops, self.horizon = hops, horizon
        self.search_weight, self.track_weight = float(search_weight), float(track_weight)
        self.name = f"nbv{horizon}"

    def reset(self, env: Any, seed: int | None = None) -> None:
        super().reset(env, seed)
        self._subgraphs: dict[int, tuple[np.ndarray, sp.csr_matrix, np.ndarray]] = {}

    def _subgraph(self, robot: int) -> tuple[np.ndarray, sp.csr_matrix, np.ndarray]:
        """Nodes within ``hops`` of ``robot``, their mean adjacency and local index map."""
        if robot not in self._subgraphs:
            graph = self.world.graph
            nodes = np.flatnonzero(
                (graph.hop_distances[robot] >= 0) & (graph.hop_distances[robot] <= self.hops)
            )
            local = np.full(graph.num_nodes, -1, dtype=np.int64)
            local[nodes] = np.arange(len(nodes))
            sub = graph.adjacency[nodes][:, nodes]
            degree = np.asarray(sub.sum(axis=1)).ravel()
            inv = np.divide(1.0, degree, out=np.zeros_like(degree), where=degree > 0)
            self._subgraphs[robot] = (nodes, sp.csr_matrix(sp.diags(inv) @ sub), local)
        return self._subgraphs[robot]

    def act(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        world, cfg = self.world, self.world.config
        graph = world.graph
        nodes, mean_adjacency, local = self._subgraph(world.robot)
        in_sub = local >= 0
        fov = world.fov_dense
        searching = cfg.has_search and self.search_weight > 0
        tracking = cfg.has_track and self.track_weight > 0

        # Targets whose belief can reach a view of this plan: mass within the subgraph,
        # dilated by one hop per target tick the horizon contains.
        ticks = sum((world.t + d) % cfg.n_vel == 0 for d in range(1, self.horizon + 1))
        region = in_sub.copy()
        for _ in range(ticks):
            region[graph.neighbors[region][graph.neighbors[region] >= 0]] = True
        relevant = np.flatnonzero(world.known & (world.beliefs[:, region].sum(axis=1) > 0))
        if not tracking:
            relevant = relevant[:0]

        team_views = self._team_views(fov)

        # One row per move sequence prefix; grown one move per level.
        first = np.empty(0, dtype=np.int64)
        position = np.array([world.robot])
        path = np.empty((1, 0), dtype=np.int64)  # the nodes of each prefix
        search_map = world.search_entropy[nodes][:, None]  # (|S|, K)
        beliefs = world.beliefs[relevant][None]  # (K, M', N)
        undetected = np.ones((1, len(relevant)))
        for depth in range(1, self.horizon + 1):
            nxt = graph.neighbors[position]  # (prefixes, move slots)
            parent, action = np.nonzero(nxt >= 0)
            position = nxt[parent, action]
            position_ok = in_sub[position]
            parent, action, position = (
                parent[position_ok],
                action[position_ok],
                position[position_ok],
            )
            if not len(position):
                break
            first = action if depth == 1 else first[parent]
            path = np.column_stack([path[parent], position])
            search_map = search_map[:, parent]
            beliefs, undetected = beliefs[parent], undetected[parent]
            if (world.t + depth) % cfg.n_vel == 0:
                if searching:
                    search_map = model.diffuse_search_map(
                        search_map, mean_adjacency, cfg.diffusion_coef
                    )
                if len(relevant):
                    flat = model.predict_beliefs(
                        beliefs.reshape(-1, graph.num_nodes), graph.transition_t
                    )
                    beliefs = flat.reshape(beliefs.shape)
            view = fov[position]  # (K, N)
            if depth <= len(team_views) and team_views[depth - 1] is not None:
                view = view | team_views[depth - 1]
            if searching:
                search_map = np.where(view[:, nodes].T, 0.0, search_map)
            if len(relevant):
                beliefs, detected = model.miss_update(beliefs, view[:, None, :], cfg.p_detect)
                undetected = undetected * (1.0 - detected)
        if not len(first):
            self._commit(None)
            return self._random_valid_move()

        score = np.zeros(len(first))
        if searching:
            score -= self.search_weight * search_map.sum(axis=0)
        if len(relevant):
            expected = undetected * model.belief_entropy(beliefs)
            score -= self.track_weight * expected.sum(axis=1)
        best = self._random_best(score, np.arange(len(first)))
        self._commit(path[best])
        return int(first[best])

    def _team_views(self, fov: np.ndarray) -> list[np.ndarray | None]:
        """Per step of the horizon, the ``(N,)`` union of the views of the earlier robots'
        planned nodes at that step (``None`` where none plans that far); empty for the
        first robot."""
        paths = [path for path in self._earlier_plans() if path is not None]
        views: list[np.ndarray | None] = []
        for depth in range(self.horizon):
            nodes = [int(path[depth]) for path in paths if len(path) > depth]
            views.append(fov[nodes].any(axis=0) if nodes else None)
        return views if paths else []
