"""Raster rendering of the world into an RGB array (``render_mode="rgb_array"``).

Drawn with numpy alone (a matplotlib figure per frame would cost ~50 ms): the map with
north up (obstacles dark grey), the search-entropy heat map on free cells (pale = 0 bits,
red = 1 bit), the belief mass as a blue overlay, the field of view outlined in black (a
team's: the union of its robots'), every robot as a disc (the first white, the others in
:data:`ROBOT_COLORS`; recent trails as grey dots) and the true targets as green
(discovered) or magenta (undiscovered) diamonds. One renderer serves the single-robot env
and the team env.

On a world graph other than the lattice (MODEL.md 12) the same colours are drawn at the
nodes' positions: the map (if the graph has one) as the background, every edge as a grey
line, every node as a disc of its heat and belief colour, ringed in black when it is in
the field of view. One ``render_cell_pixels`` spans the graph's ``spacing`` metres (the
env's ``resolution`` on a PRM, the median edge length on a user graph).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sb3_satgraph.world.world import SearchTrackWorld

_OBSTACLE = np.array([40, 40, 46], dtype=np.float64)
_BELIEF = np.array([30, 144, 255], dtype=np.float64)
_FOV = np.array([0, 0, 0], dtype=np.uint8)
#: Fill of robot i's disc: ``ROBOT_COLORS[i % len(ROBOT_COLORS)]``. The first is white
#: (a single robot looks as it always did); the others are light colours apart from the
#: heat map's yellow-red, the belief blue and the targets' green and magenta.
ROBOT_COLORS = np.array(
    [[255, 255, 255], [0, 229, 255], [190, 150, 255], [170, 170, 170], [255, 180, 220]],
    dtype=np.uint8,
)
_ROBOT_EDGE = np.array([0, 0, 0], dtype=np.uint8)
_TARGET_KNOWN = np.array([0, 190, 60], dtype=np.uint8)
_TARGET_UNKNOWN = np.array([230, 0, 230], dtype=np.uint8)
_TRAIL = np.array([60, 60, 60], dtype=np.uint8)
_BACKGROUND = np.array([236, 236, 236], dtype=np.uint8)
_EDGE = np.array([150, 150, 156], dtype=np.uint8)
#: Largest side of a frame of a graph in pixels: a graph that would be drawn wider is
#: drawn at a smaller scale (on the lattice the env refuses such a render_cell_pixels).
_MAX_SIDE = 8192


def _heat_lut() -> np.ndarray:
    # Matplotlib's 'YlOrRd' sampled once (its darkest tail left out, to stay apart from
    # the obstacles); imported lazily so the env imports fast.
    from matplotlib import colormaps

    return (colormaps["YlOrRd"](np.linspace(0.0, 0.85, 256))[:, :3] * 255.0).astype(np.float64)


class Renderer:
    """Draws a :class:`SearchTrackWorld` as an ``(H, W, 3)`` uint8 image.

    Parameters
    ----------
    cell_pixels : int
        Side of one lattice cell in pixels.
    """

    def __init__(self, cell_pixels: int = 24) -> None:
        self.cell = int(cell_pixels)
        self._lut = _heat_lut()
        c = self.cell
        yy, xx = np.mgrid[0:c, 0:c] + 0.5 - c / 2
        radius = np.hypot(yy, xx)
        self._disc = radius <= c * 0.32
        self._disc_edge = (radius <= c * 0.4) & ~self._disc
        self._diamond = (np.abs(yy) + np.abs(xx)) <= c * 0.3
        self._dot = radius <= max(1.0, c * 0.12)
        self._node = radius <= c * 0.22
        self._fov_ring = (radius <= c * 0.3) & ~self._node

    def _cell_slice(self, grid_size: int, row: int, col: int) -> tuple[slice, slice]:
        top = (grid_size - 1 - row) * self.cell
        return slice(top, top + self.cell), slice(col * self.cell, (col + 1) * self.cell)

    def render(
        self, world: SearchTrackWorld, trails: Sequence[Sequence[int]] | None = None
    ) -> np.ndarray:
        """The current frame.

        Parameters
        ----------
        world : SearchTrackWorld
            The world to draw, with all its robots.
        trails : sequence of sequences of int, optional
            Per robot (in robot order, possibly fewer), its recent nodes, oldest first and
            the current node last; all but the last are drawn as dots.
        """
        graph = world.graph
        if not graph.is_lattice:
            return self._render_graph(world, trails)
        g, c = graph.grid_size, self.cell
        colors = np.tile(_OBSTACLE, (g, g, 1))
        rows, cols = graph.cells[:, 0], graph.cells[:, 1]
        heat = self._lut[np.clip((world.search_entropy * 255).astype(int), 0, 255)]
        mass = np.clip(world.beliefs.sum(axis=0), 0.0, 1.0) ** 0.5 if world.num_targets else 0.0
        alpha = 0.75 * np.asarray(mass)[..., None] if world.num_targets else 0.0
        colors[rows, cols] = (1 - alpha) * heat + alpha * _BELIEF
        image = np.repeat(np.repeat(colors[::-1], c, axis=0), c, axis=1).astype(np.uint8)
        image[::c, :] = image[::c, :] // 2 + 20  # faint lattice lines
        image[:, ::c] = image[:, ::c] // 2 + 20

        if graph.blocked is not None:
            # Walls thinner than a cell (a ROS map's) on the cut edges: north and east sides.
            for row, col, direction in np.argwhere(graph.blocked[..., :2]):
                rs, cs = self._cell_slice(g, row, col)
                block = image[rs, cs]
                if direction == 0:
                    block[:2, :] = _OBSTACLE
                else:
                    block[:, -2:] = _OBSTACLE

        for node in world.fov_nodes:
            rs, cs = self._cell_slice(g, rows[node], cols[node])
            block = image[rs, cs]
            block[:2, :] = block[-2:, :] = block[:, :2] = block[:, -2:] = _FOV

        for j, node in enumerate(world.targets):
            rs, cs = self._cell_slice(g, rows[node], cols[node])
            color = _TARGET_KNOWN if world.known[j] else _TARGET_UNKNOWN
            image[rs, cs][self._diamond] = color

        for trail in trails or ():
            for node in list(trail)[:-1]:
                rs, cs = self._cell_slice(g, rows[node], cols[node])
                image[rs, cs][self._dot] = _TRAIL

        # Robots sharing a node: the last in robot order is drawn on top.
        for i, node in enumerate(world.robots):
            rs, cs = self._cell_slice(g, rows[node], cols[node])
            image[rs, cs][self._disc_edge] = _ROBOT_EDGE
            image[rs, cs][self._disc] = ROBOT_COLORS[i % len(ROBOT_COLORS)]
        return image

    def _colors(self, world: SearchTrackWorld) -> np.ndarray:
        """``(N, 3)`` float colour of every node: the heat map under the belief overlay."""
        heat = self._lut[np.clip((world.search_entropy * 255).astype(int), 0, 255)]
        if not world.num_targets:
            return heat
        alpha = 0.75 * (np.clip(world.beliefs.sum(axis=0), 0.0, 1.0) ** 0.5)[:, None]
        return (1 - alpha) * heat + alpha * _BELIEF

    def _render_graph(
        self, world: SearchTrackWorld, trails: Sequence[Sequence[int]] | None
    ) -> np.ndarray:
        """A frame of a graph that is not a lattice: nodes at their positions, edges as lines."""
        graph, c = world.graph, self.cell
        positions = graph.positions
        low = positions.min(axis=0) - graph.spacing
        high = positions.max(axis=0) + graph.spacing
        if graph.occupancy is not None:
            x0, y0, x1, y1 = graph.occupancy.extent
            low, high = np.minimum(low, (x0, y0)), np.maximum(high, (x1, y1))
        scale = c / graph.spacing  # pixels per metre
        scale = min(scale, (_MAX_SIDE - 2 * c) / max(float((high - low).max()), 1e-9))
        width, height = (int(np.ceil(v)) for v in (high - low) * scale)
        width, height = max(width, 1), max(height, 1)
        if graph.occupancy is not None:
            x = low[0] + (np.arange(width) + 0.5) / scale
            y = high[1] - (np.arange(height) + 0.5) / scale
            points = np.stack(np.broadcast_arrays(x[None, :], y[:, None]), axis=-1)
            blocked = graph.occupancy.is_occupied(points)
            inner = np.where(blocked[..., None], _OBSTACLE.astype(np.uint8), _BACKGROUND)
        else:
            inner = np.broadcast_to(_BACKGROUND, (height, width, 3))
        # A margin of one cell on every side, so that stamps need no clipping.
        image = np.zeros((height + 2 * c, width + 2 * c, 3), dtype=np.uint8)
        image[c : c + height, c : c + width] = inner
        # Pixel (row, col) of every node in the padded image, north up.
        cols = c + (positions[:, 0] - low[0]) * scale
        rows = c + (high[1] - positions[:, 1]) * scale

        src, dst = graph.edge_index
        once = src < dst
        for a, b in zip(src[once], dst[once], strict=True):
            length = int(np.ceil(np.hypot(rows[b] - rows[a], cols[b] - cols[a]))) + 1
            t = np.linspace(0.0, 1.0, max(length, 2))
            image[
                np.rint(rows[a] + t * (rows[b] - rows[a])).astype(int),
                np.rint(cols[a] + t * (cols[b] - cols[a])).astype(int),
            ] = _EDGE

        def stamp(node: int, mask: np.ndarray, color: np.ndarray) -> None:
            top = int(np.rint(rows[node])) - c // 2
            left = int(np.rint(cols[node])) - c // 2
            image[top : top + c, left : left + c][mask] = color

        colors = self._colors(world).astype(np.uint8)
        for node in range(graph.num_nodes):
            stamp(node, self._node, colors[node])
        for node in world.fov_nodes:
            stamp(int(node), self._fov_ring, _FOV)
        for j, node in enumerate(world.targets):
            stamp(int(node), self._diamond, _TARGET_KNOWN if world.known[j] else _TARGET_UNKNOWN)
        for trail in trails or ():
            for node in list(trail)[:-1]:
                stamp(int(node), self._dot, _TRAIL)
        for i, node in enumerate(world.robots):
            stamp(int(node), self._disc_edge, _ROBOT_EDGE)
            stamp(int(node), self._disc, ROBOT_COLORS[i % len(ROBOT_COLORS)])
        return image
