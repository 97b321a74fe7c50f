"""Validated configuration of the search-and-track world (MODEL.md sections 1-6).

Every option of the environment that changes the world lives here, checked once, so that a
bad value fails at construction with a ``ValueError`` naming the option and what is
allowed, never later inside numpy.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from numbers import Integral, Real
from pathlib import Path
from typing import Any

import numpy as np

# The bounds live in limits.py, which maps.py reads too: importing them from there keeps
# config -> maps one way (maps needs the bounds, config needs the map loaders).
from sb3_satgraph.world.limits import (  # also imported from here by other modules
    MAX_BELIEF_ENTRIES,
    MAX_FOV_ENTRIES,
    MAX_FOV_NODES,
    MAX_ROBOTS,
    MAX_STEPS,
    MAX_TARGETS,
    check_grid_size,
)
from sb3_satgraph.world.limits import MAX_GRID_SIZE as MAX_GRID_SIZE
from sb3_satgraph.world.limits import MAX_LATTICE_POINTS as MAX_LATTICE_POINTS
from sb3_satgraph.world.maps import largest_free_component, load_user_map
from sb3_satgraph.world.motion import TARGET_MOTIONS
from sb3_satgraph.world.ros_map import UNKNOWN_AS, is_ros_map, load_ros_map

TASKS = ("search", "track", "sat")
SEARCH_INITS = ("dense", "sparse", "mixed")
GENERATED_MAPS = ("empty", "cluttered")

DEFAULT_GRID_SIZE = 15

# Thesis section 4.2.2 / MODEL.md 6: episode length of `search` and `sat` per lattice size.
_MAX_STEPS_ANCHORS = {11: 200, 15: 800, 21: 2000}
_TRACK_MAX_STEPS = 250


def default_max_steps(task: str, grid_size: int) -> int:
    """Default episode length of ``task`` on a ``grid_size`` lattice.

    The thesis fixes 200 / 800 / 2000 steps for ``search`` and ``sat`` on 11x11 / 15x15 /
    21x21 maps and 250 for ``track``. Other sizes interpolate linearly in the number of
    lattice points between those anchors (and extrapolate along the nearest segment), with
    at least 10 steps.
    """
    if task == "track":
        return _TRACK_MAX_STEPS
    if grid_size in _MAX_STEPS_ANCHORS:
        return _MAX_STEPS_ANCHORS[grid_size]
    sizes = sorted(_MAX_STEPS_ANCHORS)
    area = np.array([s * s for s in sizes], dtype=float)
    steps = np.array([_MAX_STEPS_ANCHORS[s] for s in sizes], dtype=float)
    a = float(grid_size * grid_size)
    if a < area[0]:
        value = steps[0] + (a - area[0]) * (steps[1] - steps[0]) / (area[1] - area[0])
    elif a > area[-1]:
        value = steps[-1] + (a - area[-1]) * (steps[-1] - steps[-2]) / (area[-1] - area[-2])
    else:
        value = float(np.interp(a, area, steps))
    return max(10, int(round(value)))


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


def _integer(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    return int(value)


def _choice(name: str, value: Any, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, allowed))}, got {value!r}")
    return value


def parse_target_range(value: Any) -> tuple[int, int]:
    """Normalise ``num_targets`` (an int, or an inclusive ``(low, high)`` range)."""
    if isinstance(value, (tuple, list)):
        if len(value) != 2:
            raise ValueError(f"num_targets as a range must be (low, high), got {value!r}")
        low, high = (_integer("num_targets", v) for v in value)
    else:
        low = high = _integer("num_targets", value)
    if low < 0:
        raise ValueError(f"num_targets must be >= 0, got {value!r}")
    if high < low:
        raise ValueError(f"num_targets range must have low <= high, got {value!r}")
    return low, high


@dataclass(frozen=True)
class WorldConfig:
    """Every option of the search-and-track world, validated on construction.

    Parameters
    ----------
    task : str
        ``"search"``, ``"track"`` or ``"sat"`` (MODEL.md 6).
    grid_size : int or None
        Side of the square lattice, in [2, 316] (at most 10^5 lattice points). ``None``:
        15 for generated maps, the map's own size for a user map.
    resolution : float
        Lattice spacing in metres (> 0).
    obstacles : str, numpy.ndarray or os.PathLike
        ``"empty"``, ``"cluttered"``, a boolean occupancy array indexed ``[row, col]``
        (true = occupied), the path of a ``.txt`` (``.``/``#``) or image file (dark
        pixels are obstacles, fully transparent ones free; see
        :func:`~sb3_satgraph.world.maps.load_user_map`), or of a ROS ``map_server``
        ``.yaml`` (laid out at ``resolution``, walls cutting edges; see
        :func:`~sb3_satgraph.world.ros_map.load_ros_map`). Any file that cannot be read
        as a map is a ``ValueError`` naming ``obstacles`` and the path.
    obstacle_density : float
        Fraction of the area covered by random obstacles on ``"cluttered"`` maps, in [0, 1).
    num_targets : int or (int, int)
        Number of targets, or an inclusive range drawn per episode; at most 100.
    sensor_range : float
        Field-of-view radius in metres (> 0). The field of view, ``sensor_range /
        resolution`` lattice steps in radius clipped to the map, may hold at most 4096
        nodes, and lattice points x field-of-view nodes may be at most 2.5 * 10^7 (the
        entries of the precomputed field-of-view matrix).
    line_of_sight : bool
        Drop field-of-view nodes hidden behind obstacles.
    p_detect : float
        Probability that a target in the field of view is detected, in (0, 1].
    n_vel : int
        Robot steps per target move, in [1, 10^6].
    diffusion_coef : float
        Search-map diffusion coefficient C, in [0, 1].
    search_init : str
        ``"dense"`` (H = 1 everywhere), ``"sparse"`` (H = 1 with probability
        ``sparse_density``) or ``"mixed"`` (one of the two, drawn per episode).
    sparse_density : float
        rho of the sparse search map, in [0, 1].
    w_search, w_track : float
        Reward weights (>= 0).
    reward_scale : float
        Multiplies the reward (> 0); 1 leaves the entropy removed per step unchanged.
    h_term : float
        ``search`` terminates when every node's entropy is below this, in (0, 1].
    max_steps : int or None
        Episode length, in [1, 10^6]; ``None`` picks :func:`default_max_steps`.
    position_scale : float
        Metres that the ``dx``, ``dy`` features are divided by (> 0).
    num_robots : int
        Robots of the team R, in [1, 64] (MODEL.md 11); 1 is the single robot of the
        thesis. A map with fewer free nodes than R is refused at reset.
    target_motion : str
        How the true targets move (MODEL.md 13): ``"random_walk"`` (MODEL.md 3, what the
        beliefs predict), ``"persistent"`` or ``"evasive"``.
    p_keep : float
        ``"persistent"``: probability that a target tick keeps the heading, in [0, 1].
    evade_range : float or None
        ``"evasive"``: metres from the nearest robot within which a target flees (> 0);
        ``None``: twice ``sensor_range``.
    unknown_as : str
        A ROS map's unknown pixels count as ``"occupied"`` or ``"free"``.
    graph : None, str, networkx.Graph or os.PathLike
        The world graph (MODEL.md 12). ``None``: the square lattice of the map (MODEL.md
        1). ``"prm"``: a probabilistic roadmap on the map (``obstacles``), drawn per
        episode from the map's stream (:func:`~sb3_satgraph.world.sources.prm_graph`). A
        ``networkx.Graph`` whose nodes carry positions (``x``, ``y`` or ``pos``, metres),
        or the path of a ``.graphml`` / node-link ``.json`` file of one
        (:func:`~sb3_satgraph.world.sources.load_user_graph`): the same graph every
        episode; a user map given as ``obstacles`` (array, file, ROS yaml) is its map for
        ``line_of_sight``, in the lattice's frame (lattice point (r, c) at (c, r) x
        ``resolution``, so the map's south-west corner is at -``resolution`` / 2 on both
        axes, whatever a ROS map's ``origin``); a generated one (``"cluttered"``,
        ``"empty"``) is ignored, and ``grid_size`` must be left ``None`` (it becomes the
        side of the smallest square lattice with as many points, which sets the default
        ``max_steps``).
    max_degree : int or None
        K, the move slots (the action space ``Discrete(K)``), in [1, 16]. ``None``: 4 on
        the lattice, the graph's largest degree on a user graph, ``min(2 prm_k, 16)`` on a
        PRM. On the lattice it may be raised above 4 (slots 4 .. K-1 always masked); a user
        graph with a node of larger degree is refused; a PRM drops each node's longest
        edges beyond K.
    prm_nodes : int or None
        ``"prm"``: points drawn, in [2, 10^5]; ``None``: 2/3 of the map's lattice points
        (150 on 15x15).
    prm_k : int or None
        ``"prm"``: nearest neighbours each point is joined to, in [1, 16]; ``None``: 6.
    prm_radius : float or None
        ``"prm"``: metres within which points are joined (> 0); ``None``: 3 x
        ``resolution``.
    """

    task: str = "sat"
    grid_size: int | None = None
    resolution: float = 5.5
    obstacles: Any = "cluttered"
    obstacle_density: float = 0.15
    num_targets: Any = (1, 6)
    sensor_range: float = 8.0
    line_of_sight: bool = False
    p_detect: float = 1.0
    n_vel: int = 8
    diffusion_coef: float = 0.7
    search_init: str = "dense"
    sparse_density: float = 0.05
    w_search: float = 1.0
    w_track: float = 1.0
    reward_scale: float = 1.0
    h_term: float = 0.1
    max_steps: int | None = None
    position_scale: float = 77.0
    num_robots: int = 1
    target_motion: str = "random_walk"
    p_keep: float = 0.8
    evade_range: float | None = None
    unknown_as: str = "occupied"
    graph: Any = None
    max_degree: int | None = None
    prm_nodes: int | None = None
    prm_k: int | None = None
    prm_radius: float | None = None
    user_map: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)
    # Derived in __post_init__, not options (and not dataclass fields, so that the
    # fields other than user_map are exactly WORLD_OPTIONS); excluded from ==.
    #: ``(G, G, 4)`` edges a ROS map's walls cut between free cells (else None).
    user_blocked = None
    #: The user graph (a :class:`~sb3_satgraph.world.graph.WorldGraph`), loaded once.
    user_graph = None
    #: A user or ROS map as an :class:`~sb3_satgraph.world.graph.OccupancyGrid` in the
    #: world's frame (PRMs and a user graph's line of sight), else None.
    map_occupancy = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        given_grid_size = self.grid_size
        ros_pixels = None
        _choice("task", self.task, TASKS)
        _choice("search_init", self.search_init, SEARCH_INITS)
        set_(self, "resolution", _number("resolution", self.resolution))
        if self.resolution <= 0:
            raise ValueError(f"resolution must be > 0 metres, got {self.resolution}")

        _choice("unknown_as", self.unknown_as, UNKNOWN_AS)
        if isinstance(self.obstacles, str) and self.obstacles in GENERATED_MAPS:
            grid_size = DEFAULT_GRID_SIZE if self.grid_size is None else self.grid_size
        elif isinstance(self.obstacles, (str, os.PathLike)) and is_ros_map(Path(self.obstacles)):
            lattice = load_ros_map(self.obstacles, self.resolution, self.unknown_as)
            user_map = lattice.occupied
            if self.grid_size is not None and user_map.shape[0] != self.grid_size:
                raise ValueError(
                    f"obstacles: the ROS map gives a {user_map.shape[0]}x{user_map.shape[0]} "
                    f"lattice at resolution={self.resolution:g} m but grid_size="
                    f"{self.grid_size}; pass grid_size=None to use the map's size"
                )
            grid_size = user_map.shape[0]
            set_(self, "user_map", user_map)
            set_(self, "user_blocked", lattice.blocked)
            ros_pixels = lattice.pixels
        elif isinstance(self.obstacles, (str, os.PathLike, np.ndarray, list)):
            user_map = load_user_map(self.obstacles)
            if self.grid_size is not None and user_map.shape[0] != self.grid_size:
                raise ValueError(
                    f"obstacles: the user map is {user_map.shape[0]}x{user_map.shape[1]} but "
                    f"grid_size={self.grid_size}; pass grid_size=None to use the map's size"
                )
            grid_size = user_map.shape[0]
            set_(self, "user_map", user_map)
        else:
            raise ValueError(
                "obstacles must be 'empty', 'cluttered', a boolean array or a path to a "
                f".txt or image file, got {self.obstacles!r}"
            )
        grid_size = _integer("grid_size", grid_size)
        if grid_size < 2:
            raise ValueError(f"grid_size must be >= 2, got {grid_size}")
        check_grid_size("grid_size", grid_size)
        set_(self, "grid_size", grid_size)
        self._check_graph(given_grid_size, ros_pixels)
        grid_size = self.grid_size

        density = _number("obstacle_density", self.obstacle_density)
        if not 0.0 <= density < 1.0:
            raise ValueError(f"obstacle_density must be in [0, 1), got {density}")
        set_(self, "obstacle_density", density)
        set_(self, "num_targets", parse_target_range(self.num_targets))
        if self.num_targets[1] > MAX_TARGETS:
            raise ValueError(f"num_targets must be <= {MAX_TARGETS}, got {self.num_targets[1]}")
        nodes = grid_size * grid_size if self.graph is None else self.max_free_nodes
        if self.num_targets[1] * nodes > MAX_BELIEF_ENTRIES:
            raise ValueError(
                f"num_targets={self.num_targets[1]} on a map of up to {nodes} nodes needs "
                f"beliefs of more than {MAX_BELIEF_ENTRIES:.0e} entries; allowed: num_targets "
                f"<= {MAX_BELIEF_ENTRIES // nodes} on this map"
            )

        sensor_range = _number("sensor_range", self.sensor_range)
        if sensor_range <= 0:
            raise ValueError(f"sensor_range must be > 0 metres, got {sensor_range}")
        set_(self, "sensor_range", sensor_range)
        if self.graph is None:
            self._check_field_of_view(grid_size)
        if not isinstance(self.line_of_sight, (bool, np.bool_)):
            raise ValueError(f"line_of_sight must be True or False, got {self.line_of_sight!r}")
        set_(self, "line_of_sight", bool(self.line_of_sight))
        if self.line_of_sight and self.user_graph is not None and self.map_occupancy is None:
            raise ValueError(
                "line_of_sight: a user graph without a map has nothing to block the view; "
                "pass its map as obstacles (an array, a map file or a ROS map.yaml)"
            )

        p_detect = _number("p_detect", self.p_detect)
        if not 0.0 < p_detect <= 1.0:
            raise ValueError(f"p_detect must be in (0, 1], got {p_detect}")
        set_(self, "p_detect", p_detect)
        n_vel = _integer("n_vel", self.n_vel)
        if not 1 <= n_vel <= MAX_STEPS:
            raise ValueError(f"n_vel must be in [1, {MAX_STEPS}], got {n_vel}")
        set_(self, "n_vel", n_vel)
        coef = _number("diffusion_coef", self.diffusion_coef)
        if not 0.0 <= coef <= 1.0:
            raise ValueError(f"diffusion_coef must be in [0, 1], got {coef}")
        set_(self, "diffusion_coef", coef)
        rho = _number("sparse_density", self.sparse_density)
        if not 0.0 <= rho <= 1.0:
            raise ValueError(f"sparse_density must be in [0, 1], got {rho}")
        set_(self, "sparse_density", rho)
        for name in ("w_search", "w_track"):
            w = _number(name, getattr(self, name))
            if w < 0:
                raise ValueError(f"{name} must be >= 0, got {w}")
            set_(self, name, w)
        scale = _number("reward_scale", self.reward_scale)
        if scale <= 0:
            raise ValueError(f"reward_scale must be > 0, got {scale}")
        set_(self, "reward_scale", scale)
        h_term = _number("h_term", self.h_term)
        if not 0.0 < h_term <= 1.0:
            raise ValueError(f"h_term must be in (0, 1], got {h_term}")
        set_(self, "h_term", h_term)
        pos_scale = _number("position_scale", self.position_scale)
        if pos_scale <= 0:
            raise ValueError(f"position_scale must be > 0 metres, got {pos_scale}")
        set_(self, "position_scale", pos_scale)
        num_robots = _integer("num_robots", self.num_robots)
        if not 1 <= num_robots <= MAX_ROBOTS:
            raise ValueError(f"num_robots must be in [1, {MAX_ROBOTS}], got {num_robots}")
        set_(self, "num_robots", num_robots)
        _choice("target_motion", self.target_motion, TARGET_MOTIONS)
        p_keep = _number("p_keep", self.p_keep)
        if not 0.0 <= p_keep <= 1.0:
            raise ValueError(f"p_keep must be in [0, 1], got {p_keep}")
        set_(self, "p_keep", p_keep)
        if self.evade_range is None:
            set_(self, "evade_range", 2.0 * sensor_range)
        else:
            evade_range = _number("evade_range", self.evade_range)
            if evade_range <= 0:
                raise ValueError(f"evade_range must be > 0 metres or None, got {evade_range}")
            set_(self, "evade_range", evade_range)
        if self.max_steps is None:
            set_(self, "max_steps", default_max_steps(self.task, grid_size))
        else:
            max_steps = _integer("max_steps", self.max_steps)
            if not 1 <= max_steps <= MAX_STEPS:
                raise ValueError(f"max_steps must be in [1, {MAX_STEPS}], got {max_steps}")
            set_(self, "max_steps", max_steps)

    def _check_graph(self, given_grid_size: Any, ros_pixels: Any) -> None:
        """Validate ``graph``, ``max_degree`` and the ``prm_*`` options (MODEL.md 12)."""
        from sb3_satgraph.world.graph import MAX_DEGREE, OccupancyGrid
        from sb3_satgraph.world.sources import MAX_GRAPH_NODES, load_user_graph

        set_ = object.__setattr__
        graph = self.graph
        prm = isinstance(graph, str) and graph == "prm"
        if not prm:
            for name in ("prm_nodes", "prm_k", "prm_radius"):
                if getattr(self, name) is not None:
                    raise ValueError(f"{name} is an option of graph='prm', got graph={graph!r}")
        max_degree = self.max_degree
        if max_degree is not None:
            max_degree = _integer("max_degree", max_degree)
            low = 4 if graph is None else 1
            if not low <= max_degree <= MAX_DEGREE:
                raise ValueError(
                    f"max_degree must be in [{low}, {MAX_DEGREE}] (move slots) on "
                    f"{'the lattice' if graph is None else 'this graph'}, got {max_degree}"
                )
        if graph is None:
            set_(self, "max_degree", 4 if max_degree is None else max_degree)
            return
        if isinstance(graph, bool):
            raise ValueError(
                f"graph must be None, 'prm', a networkx.Graph or a path, got {graph!r}"
            )
        g, res = self.grid_size, self.resolution
        occupancy = ros_pixels
        if occupancy is None and self.user_map is not None:
            occupied = largest_free_component(self.user_map, self.user_blocked)
            occupancy = OccupancyGrid(occupied, res, (-0.5 * res, -0.5 * res))
        set_(self, "map_occupancy", occupancy)
        if prm:
            nodes = 2 * g * g // 3 if self.prm_nodes is None else self.prm_nodes
            nodes = _integer("prm_nodes", nodes)
            if not 2 <= nodes <= MAX_GRAPH_NODES:
                raise ValueError(f"prm_nodes must be in [2, {MAX_GRAPH_NODES}], got {nodes}")
            k = _integer("prm_k", 6 if self.prm_k is None else self.prm_k)
            if not 1 <= k <= MAX_DEGREE:
                raise ValueError(f"prm_k must be in [1, {MAX_DEGREE}], got {k}")
            radius = _number(
                "prm_radius", 3.0 * res if self.prm_radius is None else self.prm_radius
            )
            if radius <= 0:
                raise ValueError(f"prm_radius must be > 0 metres, got {radius}")
            if max_degree is None:
                max_degree = min(2 * k, MAX_DEGREE)
            if nodes * max_degree > 4 * MAX_LATTICE_POINTS:
                raise ValueError(
                    f"prm_nodes={nodes} with max_degree={max_degree} could need "
                    f"{nodes * max_degree} directed edges; at most {4 * MAX_LATTICE_POINTS}"
                )
            set_(self, "prm_nodes", nodes)
            set_(self, "prm_k", k)
            set_(self, "prm_radius", radius)
            set_(self, "max_degree", max_degree)
            return
        if isinstance(graph, str) and not graph.lower().endswith((".graphml", ".json")):
            raise ValueError(
                f"graph must be None (the lattice), 'prm', a networkx.Graph or the path of a "
                f".graphml / .json file, got {graph!r}"
            )
        if given_grid_size is not None and self.user_map is None:
            raise ValueError(
                "grid_size: a user graph has no lattice; leave grid_size=None (it follows "
                "the graph's number of nodes)"
            )
        user_graph = load_user_graph(graph, max_degree, occupancy)
        set_(self, "user_graph", user_graph)
        set_(self, "max_degree", user_graph.num_slots)
        if self.user_map is None:
            set_(self, "grid_size", max(2, math.isqrt(user_graph.num_nodes - 1) + 1))

    @property
    def is_lattice(self) -> bool:
        """Whether the world graph is the square lattice (``graph=None``)."""
        return self.graph is None

    @property
    def num_slots(self) -> int:
        """K, the move slots of every episode's graph (the env's ``Discrete(K)``)."""
        return int(self.max_degree)

    @property
    def position_extent(self) -> float:
        """The largest offset (metres) along x or y between two nodes of any episode."""
        if self.user_graph is not None:
            return float(np.ptp(self.user_graph.positions, axis=0).max())
        if self.graph is None:
            return (self.grid_size - 1) * self.resolution
        if self.map_occupancy is not None:
            x0, y0, x1, y1 = self.map_occupancy.extent
            return max(x1 - x0, y1 - y0)
        return self.grid_size * self.resolution

    def _check_field_of_view(self, grid_size: int) -> None:
        # Before any map exists: the field-of-view matrix has up to one entry per lattice
        # point and stencil offset, so bound both (resolution=1e-9 or sensor_range=1e9 on
        # a large map would otherwise ask for terabytes).
        from sb3_satgraph.world.sensing import stencil_size

        nodes = stencil_size(self.sensor_range, self.resolution, grid_size)
        entries = nodes * grid_size * grid_size
        if nodes > MAX_FOV_NODES or entries > MAX_FOV_ENTRIES:
            raise ValueError(
                f"sensor_range={self.sensor_range:g} m at resolution={self.resolution:g} m "
                f"gives a field of view of {nodes} nodes on a {grid_size}x{grid_size} map "
                f"({entries:.3g} field-of-view entries); at most {MAX_FOV_NODES} nodes and "
                f"{MAX_FOV_ENTRIES:.3g} entries: use a smaller sensor_range or a larger "
                "resolution"
            )

    @property
    def has_search(self) -> bool:
        """Whether the task searches (``search``, ``sat``).

        Without search (``track``) every target is known at reset and the search map is
        zero; the search term is absent from the reward.
        """
        return self.task != "track"

    @property
    def has_track(self) -> bool:
        """Whether tracking enters the reward (``track``, ``sat``).

        Without it (``search``) the episode also ends once the search map is cleared.
        """
        return self.task != "search"

    @property
    def max_targets(self) -> int:
        """Largest number of targets an episode can have."""
        return self.num_targets[1]

    @property
    def max_free_nodes(self) -> int:
        """Upper bound on the free nodes of any episode's map."""
        if self.user_graph is not None:
            return self.user_graph.num_nodes
        if self.graph is not None:
            return int(self.prm_nodes)
        if self.user_map is not None:
            return int((~largest_free_component(self.user_map, self.user_blocked)).sum())
        return self.grid_size * self.grid_size

    def user_lattice(self):
        """The :class:`~sb3_satgraph.world.graph.LatticeGraph` of a user map (its largest
        free component), or None for generated maps."""
        from sb3_satgraph.world.graph import LatticeGraph

        if self.user_map is None or self.graph is not None:
            return None
        occupied = largest_free_component(self.user_map, self.user_blocked)
        return LatticeGraph(occupied, self.resolution, self.user_blocked, self.max_degree)


#: Names of every world option (the keyword arguments of :class:`WorldConfig`). The env,
#: ``satgraph-eval --set`` and the harness all take their option names from here and
#: from :data:`sb3_satgraph.envs.satgraph_env.ENV_OPTIONS`.
WORLD_OPTIONS: tuple[str, ...] = tuple(
    name for name, spec in WorldConfig.__dataclass_fields__.items() if spec.init
)
