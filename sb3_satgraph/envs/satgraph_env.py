"""The Gymnasium environment that exposes :class:`SearchTrackWorld`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

# MAX_PADDED_*: the largest padding, defined with the observation layout; re-exported.
from sb3_satgraph.envs.observation import (  # noqa: F401
    MAX_PADDED_EDGES,
    MAX_PADDED_NODES,
    ObservationBuilder,
    check_observation_bounds,
    observation_space,
    resolve_padding,
)
from sb3_satgraph.world.config import WORLD_OPTIONS, WorldConfig, _integer
from sb3_satgraph.world.graph import Action
from sb3_satgraph.world.world import SearchTrackWorld

#: Options of the env on top of the world's: the observation's padding and channels.
OBSERVATION_OPTIONS = ("max_nodes", "max_edges", "observation_channels")
#: Every option that changes an episode or its observation: the world's and the
#: observation's. ``satgraph-eval --set``, the harness and the env's own check of unknown
#: keywords all read this list.
ENV_OPTIONS: tuple[str, ...] = (*WORLD_OPTIONS, *OBSERVATION_OPTIONS)
#: Options that only change rendered frames.
RENDER_OPTIONS = ("render_mode", "render_cell_pixels")
#: Largest side of a rendered frame in pixels.
MAX_FRAME_PIXELS = 8192


@dataclass(frozen=True)
class EnvOptions:
    """The validated options of a SATGraph env, single-robot or team
    (:func:`resolve_env_options`)."""

    config: WorldConfig
    max_nodes: int
    max_edges: int
    observation_channels: tuple[str, ...]
    render_cell_pixels: int


def resolve_env_options(
    world_options: dict[str, Any],
    *,
    max_nodes: int | None,
    max_edges: int | None,
    render_mode: str | None,
    render_modes: list[str],
    render_cell_pixels: Any,
    observation_channels: Any,
    team: bool,
) -> EnvOptions:
    """Check every option of an env, in the documented order, and resolve the defaults.

    Both :class:`SATGraphEnv` and :class:`~sb3_satgraph.envs.team.SATGraphTeamEnv` take
    the same options; this is their one check.

    Parameters
    ----------
    world_options : dict
        Keyword options of :class:`~sb3_satgraph.world.WorldConfig`.
    max_nodes, max_edges, render_cell_pixels, observation_channels
        The env options as given (see :class:`SATGraphEnv`).
    render_mode : str or None
        The render mode asked for; must be ``None`` or one of ``render_modes``.
    render_modes : list of str
        The render modes this env offers.
    team : bool
        Whether the env is the team env; the single-robot env refuses ``num_robots > 1``.

    Raises
    ------
    ValueError
        Naming the first option found invalid.
    """
    unknown = set(world_options) - set(WORLD_OPTIONS)
    if unknown:
        raise ValueError(
            f"unknown option(s) {sorted(unknown)}; allowed: "
            f"{sorted((*ENV_OPTIONS, *RENDER_OPTIONS))}"
        )
    config = WorldConfig(**world_options)
    if not team and config.num_robots > 1:
        raise ValueError(
            f"num_robots={config.num_robots}: SATGraphEnv is the single-robot env; a team "
            "of robots is sb3_satgraph.envs.SATGraphTeamEnv (a PettingZoo ParallelEnv)"
        )
    if render_mode is not None and render_mode not in render_modes:
        raise ValueError(f"render_mode must be None or one of {render_modes}, got {render_mode!r}")
    # The observation module owns its layout: padding, and the bounds of the features.
    max_nodes, max_edges, need_nodes = resolve_padding(config, max_nodes, max_edges)
    channels = check_observation_bounds(config, need_nodes, observation_channels)
    cell_pixels = _integer("render_cell_pixels", render_cell_pixels)
    if cell_pixels < 4:
        raise ValueError(f"render_cell_pixels must be >= 4, got {cell_pixels}")
    g = config.grid_size
    # Off the lattice the renderer shrinks a frame that would be wider to fit instead.
    if config.is_lattice and cell_pixels * g > MAX_FRAME_PIXELS:
        raise ValueError(
            f"render_cell_pixels={cell_pixels} on a {g}x{g} map gives frames wider "
            f"than {MAX_FRAME_PIXELS} pixels"
        )
    return EnvOptions(config, max_nodes, max_edges, channels, cell_pixels)


def check_action(action: Any, num_slots: int = len(Action)) -> int:
    """``action`` as a move slot ``0 .. K-1`` (on the lattice, K = 4, an
    :class:`~sb3_satgraph.world.graph.Action` direction).

    Raises
    ------
    ValueError
        If ``action`` is not an integer in 0..K-1 (integral floats and 0-d arrays pass).
    """
    last = num_slots - 1
    try:
        direction = int(action)
    except (TypeError, ValueError):
        raise ValueError(f"action must be an integer in 0..{last}, got {action!r}") from None
    if not 0 <= direction < num_slots or direction != action:
        raise ValueError(f"action must be an integer in 0..{last}, got {action!r}")
    return direction


def node_coordinates(world: SearchTrackWorld, nodes: np.ndarray) -> np.ndarray:
    """Where ``nodes`` are, as ``info`` reports them: ``(row, col)`` int64 lattice cells on
    the lattice, ``(x, y)`` float64 metres on any other graph."""
    graph = world.graph
    return graph.cells[nodes] if graph.is_lattice else graph.positions[nodes]


def world_info(world: SearchTrackWorld, invalid_action: bool, robot: int = 0) -> dict[str, Any]:
    """The ``info`` dict of MODEL.md 6 for robot ``robot`` (an index in robot order).

    ``targets`` is padded to the config's largest target count: a vector env stacks every
    info value into one array, so its shape must not change with the episode's count. On
    the lattice ``robot`` and ``targets`` are int64 ``(row, col)`` cells (padding -1); on
    any other graph float64 ``(x, y)`` node positions in metres (padding 0, not NaN, so
    that equal infos compare equal), and ``robot_node`` / ``target_nodes`` hold the node
    indices (padding -1: where the padding rows are).
    """
    config = world.config
    if config.is_lattice:
        targets = np.full((config.max_targets, 2), -1, dtype=np.int64)
    else:
        targets = np.zeros((config.max_targets, 2))
    targets[: world.num_targets] = node_coordinates(world, world.targets)
    extra = {}
    if not config.is_lattice:
        nodes = np.full(config.max_targets, -1, dtype=np.int64)
        nodes[: world.num_targets] = world.targets
        extra = {"robot_node": int(world.robots[robot]), "target_nodes": nodes}
    return {
        "search_entropy": world.search_entropy_total,
        "track_entropy": world.track_entropy_total,
        "n_discovered": world.n_discovered,
        "num_targets": world.num_targets,
        "robot": node_coordinates(world, world.robots[robot]).copy(),
        "targets": targets,
        "invalid_action": invalid_action,
        "step": world.t,
        **extra,
    }


class SATGraphEnv(gym.Env):
    """Search for and track moving targets on the graph of a map (MODEL.md 1-7, 12).

    Every option of :class:`sb3_satgraph.world.WorldConfig` is a keyword argument
    (``task``, ``grid_size``, ``obstacles``, ``num_targets``, ...), plus the ones below.

    Parameters
    ----------
    max_nodes : int or None
        Rows of the padded node features; default ``grid_size**2 + 1`` (exact for a user
        map: its free nodes + 1; a user graph: its nodes + 1; a PRM: ``prm_nodes + 1``),
        at most 100001. Pass one value, e.g. 442, to give 11x11, 15x15 and 21x21 maps the
        same observation space.
    max_edges : int or None
        Columns of the padded edge index; default the edges of an obstacle-free lattice
        (exact for a user map or a user graph; a PRM: ``prm_nodes * min(K, 2 prm_k)``),
        at most 400000.
    render_mode : str or None
        ``"rgb_array"`` or ``"human"`` (a matplotlib window).
    render_cell_pixels : int
        Pixels per lattice cell in rendered frames (>= 4; a frame is at most 8192 pixels
        wide).
    observation_channels : sequence of str
        Extra node-feature columns after the thesis's six, from
        :data:`~sb3_satgraph.envs.observation.EXTRA_CHANNELS` (``belief_mass``,
        ``view_gain``, ``reach_gain``); none by default (the thesis observation).
    **world_options
        Forwarded to :class:`~sb3_satgraph.world.WorldConfig`. ``num_robots`` must be 1:
        a team is :class:`~sb3_satgraph.envs.team.SATGraphTeamEnv`.

    Notes
    -----
    Observation: a ``Dict`` of float32 ``Box`` es (MODEL.md 7), see
    :mod:`sb3_satgraph.envs.observation`. Action: ``Discrete(K)``, K = ``max_degree``
    (MODEL.md 12). On the lattice K = 4, the :class:`~sb3_satgraph.world.graph.Action`
    values 0 north (+row), 1 east, 2 south, 3 west; on any other graph (``graph=``) slot i
    is the robot's i-th neighbour in order of bearing clockwise from north (+y), ties by
    node index. A masked action leaves the robot in place and sets
    ``info["invalid_action"]``. ``action_masks()`` serves sb3-contrib's MaskablePPO.

    Info: ``search_entropy``, ``track_entropy`` (bits, float), ``n_discovered``,
    ``num_targets``, ``step`` (int), ``invalid_action`` (bool), ``robot`` (``(2,)``) and
    ``targets`` (``(max_targets, 2)``, rows ``num_targets ..`` padded). On the lattice they
    are int64 ``(row, col)`` cells, padded with -1; on any other graph float64 ``(x, y)``
    node positions in metres, padded with 0, plus ``robot_node`` (int) and
    ``target_nodes`` (``(max_targets,)`` int64, padded with -1). Every value has the same
    type and shape in every episode of an env, so Gymnasium's vector envs
    (``gym.make_vec``) can stack them.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 8}
    #: Robot positions drawn as its trail in rendered frames.
    TRAIL_LENGTH = 40

    def __init__(
        self,
        *,
        max_nodes: int | None = None,
        max_edges: int | None = None,
        render_mode: str | None = None,
        render_cell_pixels: int = 24,
        observation_channels: Any = (),
        **world_options: Any,
    ) -> None:
        options = resolve_env_options(
            world_options,
            max_nodes=max_nodes,
            max_edges=max_edges,
            render_mode=render_mode,
            render_modes=self.metadata["render_modes"],
            render_cell_pixels=render_cell_pixels,
            observation_channels=observation_channels,
            team=False,
        )
        self.config = options.config
        self.render_mode = render_mode
        self.max_nodes, self.max_edges = options.max_nodes, options.max_edges
        self.observation_channels = options.observation_channels
        self.world = SearchTrackWorld(self.config)
        self._builder = ObservationBuilder(
            self.max_nodes, self.max_edges, self.config.position_scale, self.observation_channels
        )
        self.observation_space = observation_space(
            self.max_nodes,
            self.max_edges,
            self.observation_channels,
            num_slots=self.config.num_slots,
        )
        self.action_space = gym.spaces.Discrete(self.config.num_slots)
        self._cell_pixels = options.render_cell_pixels
        self._renderer = None
        self._figure = None
        self._started = False

    # ----------------------------------------------------------------------- gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Start an episode; the same ``seed`` gives the same map, start and targets."""
        super().reset(seed=seed)
        # One episode seed from the env's generator: the world spawns its independent
        # streams (map, scenario, targets, detection) from it.
        episode_seed = int(self.np_random.integers(2**63 - 1))
        self.world.reset(episode_seed)
        self._builder.attach(self.world)
        self._started = True
        self._invalid = False
        self._trail = [self.world.robot]
        if self.render_mode == "human":
            self.render()
        return self._builder.build(self.world), self._info()

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        """Move the robot one edge (MODEL.md 2)."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        result = self.world.step(check_action(action, self.config.num_slots))
        self._invalid = result.invalid_action
        self._trail.append(self.world.robot)
        del self._trail[: -self.TRAIL_LENGTH]
        if self.render_mode == "human":
            self.render()
        return (
            self._builder.build(self.world),
            result.reward,
            result.terminated,
            result.truncated,
            self._info(),
        )

    def action_masks(self) -> np.ndarray:
        """``(K,)`` bool mask of the valid moves (sb3-contrib's MaskablePPO)."""
        return self.world.action_mask()

    def render(self) -> np.ndarray | None:
        """An RGB frame (``rgb_array``), or draw it in a window (``human``)."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        if not self._started:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            from sb3_satgraph.envs.rendering import Renderer

            self._renderer = Renderer(self._cell_pixels)
        frame = self._renderer.render(self.world, [self._trail])
        if self.render_mode == "rgb_array":
            return frame
        self._show(frame)
        return None

    def close(self) -> None:
        if self._figure is not None:
            import matplotlib.pyplot as plt

            plt.close(self._figure)
            self._figure = None

    # -------------------------------------------------------------------- internals
    def _show(self, frame: np.ndarray) -> None:
        import matplotlib.pyplot as plt

        if self._figure is None:
            plt.ion()
            self._figure, ax = plt.subplots()
            ax.set_axis_off()
            self._image = ax.imshow(frame)
        else:
            self._image.set_data(frame)
        self._figure.canvas.draw_idle()
        plt.pause(1.0 / self.metadata["render_fps"])

    def _info(self) -> dict[str, Any]:
        return world_info(self.world, self._invalid)
