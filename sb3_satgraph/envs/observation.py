"""The padded graph observation of MODEL.md 7 and 11: a ``Dict`` of fixed-shape ``Box`` es.

The columns of ``x``, in this order (:func:`feature_columns`):

1. the thesis's six, :data:`NODE_FEATURES`;
2. with a team (``num_robots > 1``, MODEL.md 11) one more, :data:`TEAM_FEATURE`: the
   number of the *other* robots on the node (absent for one robot, so a single-robot
   model is never fed a column it does not know);
3. the extra channels asked for (``observation_channels``), in the order asked for.

Only ``Box`` spaces: SB3 one-hot encodes ``Discrete`` / ``MultiDiscrete`` observations,
which would wreck an edge index. Every value is float32; node indices are small integers,
so float32 holds them exactly and the policy converts them back with ``.long()``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_satgraph.world import kernels
from sb3_satgraph.world.config import MAX_LATTICE_POINTS, MAX_ROBOTS, WorldConfig, _integer
from sb3_satgraph.world.graph import MAX_HOP_NODES
from sb3_satgraph.world.world import SearchTrackWorld

#: Node feature columns, thesis eq. 4.1.
NODE_FEATURES = ("is_robot", "search_entropy", "target_xi", "is_abstract", "dx", "dy")
NUM_NODE_FEATURES = len(NODE_FEATURES)
IS_ROBOT, SEARCH_ENTROPY, TARGET_XI, IS_ABSTRACT, DX, DY = range(NUM_NODE_FEATURES)

#: The team column (MODEL.md 11): other robots on the node, from the observing robot's
#: side. Present only when ``num_robots > 1``, right after the thesis's six columns.
TEAM_FEATURE = "other_robots"
#: Index of :data:`TEAM_FEATURE` in ``x`` when it is present.
OTHER_ROBOTS = NUM_NODE_FEATURES

#: Optional extra node columns (MODEL.md 7), appended after the thesis's six (and the team
#: column, when there is one) in the order asked for. None is on by default: the thesis
#: observation stays the env's default.
#:
#: ``belief_mass``  sum_j p_jk over discovered targets: where the tracked mass is, which
#:                  ``target_xi`` (support only) does not say.
#: ``view_gain``    the expected entropy (bits, reward-weighted) one sensing from the node
#:                  would remove now: what the greedy planner and NBV read.
#: ``reach_gain``   max over nodes g of view_gain_g / (1 + hops(k, g)): the best gain per
#:                  step of travel reachable from the node. The greedy planner's move is the
#:                  neighbour with the largest value, so a 3-hop network sees a global goal.
EXTRA_CHANNELS = ("belief_mass", "view_gain", "reach_gain")
OBSERVATION_KEYS = (
    "x",
    "node_mask",
    "edge_index",
    "edge_mask",
    "robot",
    "neighbors",
    "action_mask",
)

#: Fixed bounds of the unbounded features (``dx``, ``dy`` and ``target_xi``). They do not
#: depend on the map, so that models load across map sizes; the env refuses a map whose
#: features could exceed them (10^4 position scales, 10^4 bits of belief entropy).
MAX_ABS_OFFSET = 1.0e4
MAX_TARGET_XI = 1.0e4
#: Upper bound of every extra channel (bits or target counts); checked by the env.
MAX_CHANNEL_VALUE = 1.0e4
#: Largest padding accepted (a map has at most ``MAX_LATTICE_POINTS`` nodes, 4 edges each).
MAX_PADDED_NODES = MAX_LATTICE_POINTS + 1
MAX_PADDED_EDGES = 4 * MAX_LATTICE_POINTS


def parse_channels(value) -> tuple[str, ...]:
    """Validate ``observation_channels``: names of :data:`EXTRA_CHANNELS`, no repeats.

    Accepts a sequence of names or one comma-separated string; ``None`` or ``""`` is none.
    """
    if value is None or value == "":
        return ()
    names = value.split(",") if isinstance(value, str) else value
    try:
        names = tuple(str(name).strip() for name in names)
    except TypeError:
        raise ValueError(
            f"observation_channels must be a list of names from {EXTRA_CHANNELS}, got {value!r}"
        ) from None
    unknown = [name for name in names if name not in EXTRA_CHANNELS]
    if unknown or len(set(names)) != len(names):
        raise ValueError(
            f"observation_channels must be distinct names from {EXTRA_CHANNELS}, got {value!r}"
        )
    return names


def has_team_column(config: WorldConfig) -> bool:
    """Whether observations of ``config``'s world carry :data:`TEAM_FEATURE` (R > 1)."""
    return config.num_robots > 1


def feature_columns(channels: tuple[str, ...] = (), team_column: bool = False) -> tuple[str, ...]:
    """Names of the columns of ``x``, in order: the layout of the node features.

    Parameters
    ----------
    channels : tuple of str
        Extra channels of :data:`EXTRA_CHANNELS`, in the order asked for.
    team_column : bool
        Whether :data:`TEAM_FEATURE` is present (a team of more than one robot).

    Returns
    -------
    tuple of str
        :data:`NODE_FEATURES`, then :data:`TEAM_FEATURE` if ``team_column``, then
        ``channels``.
    """
    return (*NODE_FEATURES, *((TEAM_FEATURE,) if team_column else ()), *channels)


def default_max_nodes(grid_size: int) -> int:
    """Rows for every lattice point of a ``grid_size`` map plus the abstract node."""
    return grid_size * grid_size + 1


def default_max_edges(grid_size: int) -> int:
    """Directed edges of an obstacle-free ``grid_size`` lattice."""
    return 4 * grid_size * (grid_size - 1)


def required_padding(config: WorldConfig) -> tuple[int, int]:
    """The padding a map needs: ``(nodes, edges)``, the default ``max_nodes`` / ``max_edges``.

    A user map needs its largest free component's nodes plus the abstract node; a
    generated map may use any lattice point, so it needs all of them.

    Parameters
    ----------
    config : WorldConfig
        The world's (validated) options.

    Returns
    -------
    tuple of int
        Rows of ``x`` and columns of ``edge_index`` the observation must have.
    """
    if config.user_graph is not None:
        return config.user_graph.num_nodes + 1, config.user_graph.num_edges
    if not config.is_lattice:
        # A PRM: at most prm_nodes nodes, each with at most min(K, 2 prm_k) edges.
        nodes = config.prm_nodes
        return nodes + 1, nodes * min(config.num_slots, 2 * config.prm_k)
    if config.user_map is not None:
        graph = config.user_lattice()
        return graph.num_nodes + 1, graph.num_edges
    return default_max_nodes(config.grid_size), default_max_edges(config.grid_size)


def resolve_padding(
    config: WorldConfig, max_nodes: int | None, max_edges: int | None
) -> tuple[int, int, int]:
    """Validate the ``max_nodes`` / ``max_edges`` options; ``None`` means what the map needs.

    Checked before the observation space is built, because that allocates the padded bounds.

    Parameters
    ----------
    config : WorldConfig
        The world's (validated) options.
    max_nodes, max_edges : int or None
        The env options as given.

    Returns
    -------
    tuple of int
        ``(max_nodes, max_edges, need_nodes)``: the padding, and the nodes the map needs
        (which :func:`check_observation_bounds` reads).

    Raises
    ------
    ValueError
        If a padding is not an integer, above :data:`MAX_PADDED_NODES` /
        :data:`MAX_PADDED_EDGES`, or smaller than the map needs.
    """
    need_nodes, need_edges = required_padding(config)
    max_nodes = need_nodes if max_nodes is None else _integer("max_nodes", max_nodes)
    max_edges = need_edges if max_edges is None else _integer("max_edges", max_edges)
    if max_nodes > MAX_PADDED_NODES:
        raise ValueError(f"max_nodes must be <= {MAX_PADDED_NODES}, got {max_nodes}")
    if max_edges > MAX_PADDED_EDGES:
        raise ValueError(f"max_edges must be <= {MAX_PADDED_EDGES}, got {max_edges}")
    if max_nodes < need_nodes:
        raise ValueError(
            f"max_nodes={max_nodes} is smaller than this map needs: >= {need_nodes} "
            f"({'free nodes' if config.user_map is not None else 'lattice points'}"
            " + 1 abstract node)"
        )
    if max_edges < need_edges:
        raise ValueError(f"max_edges={max_edges} is smaller than this map needs: >= {need_edges}")
    return max_nodes, max_edges, need_nodes


def check_observation_bounds(
    config: WorldConfig, need_nodes: int, channels: Any
) -> tuple[str, ...]:
    """Refuse options whose features could exceed the observation space's fixed bounds.

    The bounds do not depend on the map (models load across map sizes), so a map whose
    ``dx``/``dy``, ``target_xi`` or extra channels could leave them is refused up front
    rather than clipped silently.

    Parameters
    ----------
    config : WorldConfig
        The world's (validated) options.
    need_nodes : int
        Nodes the map needs, abstract node included (:func:`required_padding`).
    channels : sequence of str or str or None
        The ``observation_channels`` option as given; parsed here, between the feature
        checks and the channel checks, so that errors come in the env's documented order.

    Returns
    -------
    tuple of str
        The parsed channel names (:func:`parse_channels`).

    Raises
    ------
    ValueError
        If a bound could be exceeded, or the channel names are invalid.
    """
    extent = config.position_extent / config.position_scale
    if extent > MAX_ABS_OFFSET:
        raise ValueError(
            f"position_scale={config.position_scale} is too small for this map: "
            f"offsets would reach {extent:.3g} > {MAX_ABS_OFFSET:g}"
        )
    if config.max_targets * np.log2(max(need_nodes, 2)) > MAX_TARGET_XI:
        raise ValueError(
            f"num_targets up to {config.max_targets} on {need_nodes} nodes could "
            f"exceed the target_xi bound of {MAX_TARGET_XI:g} bits"
        )
    names = parse_channels(channels)
    if "reach_gain" in names and config.max_free_nodes > MAX_HOP_NODES:
        raise ValueError(
            f"observation_channels: reach_gain needs all-pairs hop distances, at most "
            f"{MAX_HOP_NODES} free nodes; this map has up to {config.max_free_nodes}"
        )
    largest_gain = abs(config.w_search) * need_nodes + abs(config.w_track) * (
        config.max_targets
    ) * (np.log2(max(need_nodes, 2)))
    if names and max(largest_gain, config.max_targets) > MAX_CHANNEL_VALUE:
        raise ValueError(
            f"observation_channels: with w_search={config.w_search}, w_track={config.w_track} "
            f"and up to {config.max_targets} targets on {need_nodes} nodes a channel could "
            f"exceed its bound of {MAX_CHANNEL_VALUE:g}"
        )
    return names


def observation_space(
    max_nodes: int,
    max_edges: int,
    channels: tuple[str, ...] = (),
    team_column: bool = False,
    num_slots: int = 4,
) -> spaces.Dict:
    """The observation space for a given padding, set of extra channels, team column and
    number of move slots K (``neighbors`` and ``action_mask`` are ``(K,)``; 4 on the
    lattice).

    Its bounds do not depend on the map (nor on the team's size), so two environments with
    the same padding and columns have equal spaces and a model trained on one loads on the
    other. The columns of ``x`` are :func:`feature_columns`.
    """
    off, xi = MAX_ABS_OFFSET, MAX_TARGET_XI
    team_low, team_high = ([0.0], [MAX_ROBOTS - 1]) if team_column else ([], [])
    low = [0, 0, 0, 0, -off, -off, *team_low, *([0.0] * len(channels))]
    high = [1, 1, xi, 1, off, off, *team_high, *([MAX_CHANNEL_VALUE] * len(channels))]
    x_low = np.tile(np.array(low, dtype=np.float32), (max_nodes, 1))
    x_high = np.tile(np.array(high, dtype=np.float32), (max_nodes, 1))
    last = float(max_nodes - 1)
    f32 = np.float32
    return spaces.Dict(
        {
            "x": spaces.Box(x_low, x_high, dtype=f32),
            "node_mask": spaces.Box(0.0, 1.0, (max_nodes,), dtype=f32),
            "edge_index": spaces.Box(0.0, last, (2, max_edges), dtype=f32),
            "edge_mask": spaces.Box(0.0, 1.0, (max_edges,), dtype=f32),
            "robot": spaces.Box(0.0, last, (1,), dtype=f32),
            "neighbors": spaces.Box(-1.0, last, (num_slots,), dtype=f32),
            "action_mask": spaces.Box(0.0, 1.0, (num_slots,), dtype=f32),
        }
    )


def check_padding(graph, max_nodes: int, max_edges: int) -> None:
    """Raise ``ValueError`` if ``graph`` does not fit the padding (its nodes + the abstract
    node, its directed edges)."""
    n, e = graph.num_nodes, graph.num_edges
    if n + 1 > max_nodes:
        raise ValueError(
            f"max_nodes={max_nodes} is too small: this map has {n} free nodes "
            f"and needs max_nodes >= {n + 1}"
        )
    if e > max_edges:
        raise ValueError(f"max_edges={max_edges} is too small: this map has {e} directed edges")


_FIRST = np.zeros(1, dtype=np.int64)


class ReachDiscount:
    """One graph's ``reach_gain`` discount ``1 / (1 + hops(k, g))``.

    The C kernel (:func:`~sb3_satgraph.world.kernels.reach_max`) scans each node's nodes
    nearest first (``order``) with their hop counts (``levels``, uint16: 2 bytes a pair,
    read front to back) until no farther gain can win, and looks the discount up; the
    numpy path multiplies by the float64 matrix, built on its first use. Both give the
    same numbers.

    Parameters
    ----------
    hop_distances : numpy.ndarray
        ``(N, N)`` hop counts of a connected graph
        (:attr:`~sb3_satgraph.world.graph.WorldGraph.hop_distances`).
    """

    def __init__(self, hop_distances: np.ndarray) -> None:
        self._hop_distances = hop_distances
        self._matrix: np.ndarray | None = None
        # MAX_HOP_NODES keeps every hop count below 2**16.
        hops = hop_distances.astype(np.uint16)
        order = np.argsort(hops, axis=1, kind="stable")
        self.order = order.astype(np.uint16)
        self.levels = np.take_along_axis(hops, order, axis=1)

    @property
    def matrix(self) -> np.ndarray:
        """``(N, N)`` float64 discounts."""
        if self._matrix is None:
            self._matrix = 1.0 / (1.0 + self._hop_distances.astype(np.float64))
        return self._matrix


def reach_gains(discount: ReachDiscount, gains: np.ndarray) -> np.ndarray:
    """The ``reach_gain`` channel: ``max_g gains_g / (1 + hops(k, g))`` for every node k."""
    if kernels.available():
        return kernels.reach_max([discount.levels], [discount.order], gains, _FIRST)
    return (discount.matrix * gains[None, :]).max(axis=1)


def segmented_reach_gains(
    discounts: list[ReachDiscount], gains: np.ndarray, segments
) -> np.ndarray:
    """:func:`reach_gains` of B graphs end to end (``segments``), each with its own
    discount."""
    if kernels.available():
        return kernels.reach_max(
            [d.levels for d in discounts], [d.order for d in discounts], gains, segments.starts
        )
    return np.concatenate(
        [
            reach_gains(discount, episode_gains)
            for discount, episode_gains in zip(discounts, segments.split(gains), strict=True)
        ]
    )


def graph_layout(
    graph, max_nodes: int, max_edges: int, num_features: int, position_scale: float, reach: bool
) -> dict[str, np.ndarray]:
    """What one graph fixes of its observations: the padded ``x`` template (the abstract
    row set), ``node_mask``, ``edge_index``, ``edge_mask``, the scaled float32
    ``positions``, float32 ``neighbors`` and, with ``reach``, the ``reach_gain``
    channel's per-map :class:`ReachDiscount`.

    Raises
    ------
    ValueError
        If the graph does not fit the padding (:func:`check_padding`).
    """
    check_padding(graph, max_nodes, max_edges)
    n, e = graph.num_nodes, graph.num_edges
    template_x = np.zeros((max_nodes, num_features), dtype=np.float32)
    template_x[n, IS_ABSTRACT] = 1.0
    node_mask = np.zeros(max_nodes, dtype=np.float32)
    node_mask[: n + 1] = 1.0
    edge_index = np.zeros((2, max_edges), dtype=np.float32)
    edge_index[:, :e] = graph.edge_index
    edge_mask = np.zeros(max_edges, dtype=np.float32)
    edge_mask[:e] = 1.0
    layout = {
        "template_x": template_x,
        "node_mask": node_mask,
        "edge_index": edge_index,
        "edge_mask": edge_mask,
        "positions": (graph.positions / position_scale).astype(np.float32),
        "neighbors": graph.neighbors.astype(np.float32),
    }
    if reach:
        # Per map, not per step: the discount of a gain g hops away.
        hops = graph.hop_distances
        if (hops < 0).any():
            raise ValueError("observation_channels: reach_gain needs a connected graph")
        layout["reach_discount"] = ReachDiscount(hops)
    return layout


class ObservationBuilder:
    """Serialises a :class:`SearchTrackWorld` into the padded observation of one robot.

    Free nodes take rows ``0 .. N-1`` in the graph's node order and the abstract node row
    ``N``; the rest is padding (all zeros, ``node_mask`` 0). Padded edges are ``(0, 0)``
    with ``edge_mask`` 0. The columns of ``x`` are :func:`feature_columns`; ``is_robot``,
    ``dx``, ``dy``, the team column, ``robot``, ``neighbors`` and ``action_mask`` are the
    observing robot's (MODEL.md 11), everything else is the team's shared knowledge.

    Parameters
    ----------
    max_nodes, max_edges : int
        The padding; :meth:`attach` raises if a map needs more.
    position_scale : float
        Metres that ``dx``, ``dy`` are divided by.
    channels : tuple of str
        Extra columns of :data:`EXTRA_CHANNELS`, in this order after the thesis's six (and
        the team column).
    team_column : bool
        Add :data:`TEAM_FEATURE` (:func:`has_team_column`: for a team of R > 1 robots).
    team_aware_channels : bool
        In a team, each robot's ``view_gain`` and ``reach_gain`` are the gains as if the
        views from the other robots' nodes had been seen with nothing detected
        (:meth:`~sb3_satgraph.world.world.SearchTrackWorld.viewpoint_gains_after`, the
        rule of the ``greedy-positions`` planner); otherwise the team's gains, the same
        for every robot.
    """

    def __init__(
        self,
        max_nodes: int,
        max_edges: int,
        position_scale: float,
        channels: tuple[str, ...] = (),
        team_column: bool = False,
        team_aware_channels: bool = False,
    ) -> None:
        self.team_aware_channels = bool(team_aware_channels)
        self.max_nodes = max_nodes
        self.max_edges = max_edges
        self.position_scale = position_scale
        self.channels = parse_channels(channels)
        self.team_column = bool(team_column)
        self.num_features = len(feature_columns(self.channels, self.team_column))
        self._first_channel = NUM_NODE_FEATURES + int(self.team_column)
        self._graph = None

    def attach(self, world: SearchTrackWorld) -> None:
        """Precompute what is fixed during an episode (call after every world reset)."""
        graph = world.graph
        if graph is self._graph:
            return
        layout = graph_layout(
            graph,
            self.max_nodes,
            self.max_edges,
            self.num_features,
            self.position_scale,
            "reach_gain" in self.channels,
        )
        self._graph = graph
        self._n = graph.num_nodes
        self._positions = layout["positions"]
        self._template_x = layout["template_x"]
        self._node_mask = layout["node_mask"]
        self._edge_index = layout["edge_index"]
        self._edge_mask = layout["edge_mask"]
        self._neighbors = layout["neighbors"]
        self._reach_discount = layout.get("reach_discount")

    def build(self, world: SearchTrackWorld, robot: int = 0) -> dict[str, np.ndarray]:
        """A fresh observation dict of robot ``robot`` (an index in robot order; no array
        is shared with an earlier one)."""
        return self._robot_view(world, self._shared_features(world), robot)

    def build_all(self, world: SearchTrackWorld) -> list[dict[str, np.ndarray]]:
        """The observation of every robot, in robot order (the shared columns, channels
        included, are computed once)."""
        shared = self._shared_features(world)
        return [self._robot_view(world, shared.copy(), i) for i in range(len(world.robots))]

    def _shared_features(self, world: SearchTrackWorld) -> np.ndarray:
        """``x`` with the columns every robot shares filled: the fused maps and channels."""
        n = self._n
        x = self._template_x.copy()
        x[:n, SEARCH_ENTROPY] = world.search_entropy
        x[:n, TARGET_XI] = world.target_xi()
        if self.channels:
            self._fill_channels(world, x[:n])
        return x

    def _robot_view(self, world: SearchTrackWorld, x: np.ndarray, index: int) -> dict:
        """Fill robot ``index``'s own columns of ``x`` (modified) and wrap the dict."""
        n, robot = self._n, int(world.robots[index])
        if self.team_aware_channels and len(world.robots) > 1:
            cfg = world.config
            others = [int(node) for node in np.delete(world.robots, index)]
            gains = world.viewpoint_gains_after(others, cfg.w_search, cfg.w_track)
            self._fill_gains(x[:n], np.maximum(gains, 0.0))
        x[robot, IS_ROBOT] = 1.0
        x[:n, DX : DY + 1] = self._positions - self._positions[robot]
        if self.team_column:
            x[:n, OTHER_ROBOTS] = np.bincount(world.robots, minlength=n)
            x[robot, OTHER_ROBOTS] -= 1.0  # the others: not the observing robot itself
        neighbors = self._neighbors[robot].copy()
        return {
            "x": x,
            "node_mask": self._node_mask.copy(),
            "edge_index": self._edge_index.copy(),
            "edge_mask": self._edge_mask.copy(),
            "robot": np.array([robot], dtype=np.float32),
            "neighbors": neighbors,
            "action_mask": (neighbors >= 0).astype(np.float32),
        }

    def _fill_channels(self, world: SearchTrackWorld, x: np.ndarray) -> None:
        cfg = world.config
        for column, name in enumerate(self.channels, start=self._first_channel):
            if name == "belief_mass":
                x[:, column] = world.beliefs.sum(axis=0)  # undiscovered rows are 0
        if {"view_gain", "reach_gain"} & set(self.channels):
            # Where a view holds none of a belief, the gain is 0 up to round-off
            # (-1e-16): clipped, so the observation stays inside its space.
            gains = world.viewpoint_gains(cfg.w_search, cfg.w_track)
            self._fill_gains(x, np.maximum(gains, 0.0))

    def _fill_gains(self, x: np.ndarray, gains: np.ndarray) -> None:
        """The ``view_gain`` and ``reach_gain`` columns of ``x`` from ``gains``."""
        for column, name in enumerate(self.channels, start=self._first_channel):
            if name == "view_gain":
                x[:, column] = gains
            elif name == "reach_gain":
                x[:, column] = reach_gains(self._reach_discount, gains)


def repad_observation(
    observation: dict[str, np.ndarray], max_nodes: int, max_edges: int
) -> dict[str, np.ndarray]:
    """The same graph observation with another padding.

    Real nodes (``node_mask`` 1) keep their order and move to rows ``0 ..``; real edges to
    columns ``0 ..``; ``robot`` and ``neighbors`` are renumbered. This lets a model trained
    with one padding act through SB3's ``predict`` on maps of another size, as long as the
    graph fits.

    Raises
    ------
    ValueError
        If the graph has more nodes than ``max_nodes`` or edges than ``max_edges``.
    """
    node_mask = np.asarray(observation["node_mask"]) > 0.5
    edge_mask = np.asarray(observation["edge_mask"]) > 0.5
    num_nodes, num_edges = int(node_mask.sum()), int(edge_mask.sum())
    if num_nodes > max_nodes:
        raise ValueError(f"max_nodes={max_nodes} is too small for a graph of {num_nodes} nodes")
    if num_edges > max_edges:
        raise ValueError(f"max_edges={max_edges} is too small for a graph of {num_edges} edges")
    new_index = np.full(len(node_mask), -1, dtype=np.int64)
    new_index[node_mask] = np.arange(num_nodes)
    x = np.zeros((max_nodes, np.shape(observation["x"])[-1]), dtype=np.float32)
    x[:num_nodes] = observation["x"][node_mask]
    nodes = np.zeros(max_nodes, dtype=np.float32)
    nodes[:num_nodes] = 1.0
    edges = np.zeros((2, max_edges), dtype=np.float32)
    old_edges = np.rint(observation["edge_index"][:, edge_mask]).astype(np.int64)
    edges[:, :num_edges] = new_index[old_edges]
    edge_flags = np.zeros(max_edges, dtype=np.float32)
    edge_flags[:num_edges] = 1.0
    robot = new_index[int(np.rint(observation["robot"][0]))]
    old_neighbors = np.rint(observation["neighbors"]).astype(np.int64)
    neighbors = np.where(old_neighbors >= 0, new_index[np.maximum(old_neighbors, 0)], -1)
    return {
        "x": x,
        "node_mask": nodes,
        "edge_index": edges,
        "edge_mask": edge_flags,
        "robot": np.array([robot], dtype=np.float32),
        "neighbors": neighbors.astype(np.float32),
        "action_mask": np.asarray(observation["action_mask"], dtype=np.float32).copy(),
    }


class BatchObservationBuilder:
    """The observations of every slot of a :class:`~sb3_satgraph.world.batch.BatchedWorld`
    at once: the arrays of :class:`ObservationBuilder`, stacked, ``(B, ...)`` each.

    Row for row the same values as :class:`ObservationBuilder` builds for each slot's
    episode (the same float32 casts of the same float64 maps): the fused maps and the
    robots' columns are written for all slots in one scatter over the node axis.

    Parameters
    ----------
    max_nodes, max_edges, position_scale, channels
        As for :class:`ObservationBuilder` (one robot: no team column).
    """

    def __init__(
        self,
        max_nodes: int,
        max_edges: int,
        position_scale: float,
        channels: tuple[str, ...] = (),
    ) -> None:
        self.max_nodes = max_nodes
        self.max_edges = max_edges
        self.position_scale = position_scale
        self.channels = parse_channels(channels)
        self.num_features = len(feature_columns(self.channels))
        self._graphs: list = []
        self._per_graph: dict[int, dict[str, np.ndarray]] = {}

    def _graph_arrays(self, graph) -> dict[str, np.ndarray]:
        """What one graph contributes, cached by graph (a fixed map is one graph)."""
        arrays = self._per_graph.get(id(graph))
        if arrays is None or arrays["graph"] is not graph:
            arrays = graph_layout(
                graph,
                self.max_nodes,
                self.max_edges,
                self.num_features,
                self.position_scale,
                "reach_gain" in self.channels,
            )
            arrays["graph"] = graph
            self._per_graph[id(graph)] = arrays
        return arrays

    def attach(self, world) -> None:
        """Precompute what is fixed until the next reset (call after every reset)."""
        b_count = world.num_episodes
        graphs = [w.graph for w in world.worlds]
        if len(self._graphs) != b_count:
            self._graphs = [None] * b_count
            self._template_x = np.zeros((b_count, self.max_nodes, self.num_features), np.float32)
            self._node_mask = np.zeros((b_count, self.max_nodes), dtype=np.float32)
            self._edge_index = np.zeros((b_count, 2, self.max_edges), dtype=np.float32)
            self._edge_mask = np.zeros((b_count, self.max_edges), dtype=np.float32)
        live = {id(graph) for graph in graphs}
        for key in [key for key in self._per_graph if key not in live]:
            del self._per_graph[key]
        per_graph = [self._graph_arrays(graph) for graph in graphs]
        for b, (graph, arrays) in enumerate(zip(graphs, per_graph, strict=True)):
            if graph is self._graphs[b]:
                continue
            self._template_x[b] = arrays["template_x"]
            self._node_mask[b] = arrays["node_mask"]
            self._edge_index[b] = arrays["edge_index"]
            self._edge_mask[b] = arrays["edge_mask"]
            self._graphs[b] = graph
        segments = world.segments
        self._slices = [
            (b, int(size), int(first), int(first + size))
            for b, (size, first) in enumerate(zip(segments.sizes, segments.starts, strict=True))
        ]
        self._positions_t = np.ascontiguousarray(
            np.concatenate([arrays["positions"] for arrays in per_graph]).T
        )
        #: Where info reports nodes: lattice cells, or positions in metres elsewhere.
        self.coordinates = np.concatenate(
            [g.cells if g.is_lattice else g.positions for g in graphs]
        )
        self._neighbors = np.concatenate([arrays["neighbors"] for arrays in per_graph])
        self._reach = [arrays.get("reach_discount") for arrays in per_graph]

    def build(self, world) -> dict[str, np.ndarray]:
        """Fresh ``(B, ...)`` observation arrays of every slot (none shared with an earlier
        call)."""
        segments = world.segments
        here = segments.starts + world.robots
        # The real nodes' rows, filled column by column, then copied slot by slot.
        nodes = np.zeros((segments.total, self.num_features), dtype=np.float32)
        nodes[here, IS_ROBOT] = 1.0
        nodes[:, SEARCH_ENTROPY] = world.search_entropy
        nodes[:, TARGET_XI] = world.target_xi()
        # Offsets from the robot, coordinate by coordinate: (2, N) rows are contiguous.
        offsets = self._positions_t - np.repeat(self._positions_t[:, here], segments.sizes, axis=1)
        nodes[:, DX] = offsets[0]
        nodes[:, DY] = offsets[1]
        if self.channels:
            self._fill_channels(world, nodes)
        x = self._template_x.copy()
        # Slot by slot: B slice copies cost less than one scatter of N_total rows.
        for b, size, first, end in self._slices:
            x[b, :size] = nodes[first:end]
        neighbors = self._neighbors[here]
        return {
            "x": x,
            "node_mask": self._node_mask.copy(),
            "edge_index": self._edge_index.copy(),
            "edge_mask": self._edge_mask.copy(),
            "robot": world.robots.astype(np.float32)[:, None],
            "neighbors": neighbors,
            "action_mask": (neighbors >= 0).astype(np.float32),
        }

    def _fill_channels(self, world, nodes: np.ndarray) -> None:
        cfg = world.config
        gains = None
        for column, name in enumerate(self.channels, start=NUM_NODE_FEATURES):
            if name == "belief_mass":
                nodes[:, column] = world.beliefs.sum(axis=0)
                continue
            if gains is None:
                gains = np.maximum(world.viewpoint_gains(cfg.w_search, cfg.w_track), 0.0)
            if name == "view_gain":
                nodes[:, column] = gains
            else:
                nodes[:, column] = segmented_reach_gains(self._reach, gains, world.segments)
