"""Raster rendering of the world into an RGB array (``render_mode="rgb_array"``).

Drawn with numpy alone (a matplotlib figure per frame would cost ~50 ms): the map with
north up (obstacles dark grey), the search-entropy heat map on free cells (pale = 0 bits,
red = 1 bit), the belief mass as a blue overlay, the field of view outlined in black (a
team's: the union of its robots'), every robot as a disc (the first white, the others in
:data:`ROBOT_COLORS`; recent trails as grey dots) and the true targets as green
(discovered) or magenta (undiscovered) diamonds. One renderer serves the single-robot env
and the team env.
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
