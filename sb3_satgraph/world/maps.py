"""Occupancy grids: generated maps and user maps (MODEL.md 1).

An occupancy grid is a square boolean array indexed ``[row, col]``, true = occupied, with
row 0 the southernmost row (north is +row). Text and image files are drawn north up, so
their first line is the *highest* row and is flipped on load.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

from sb3_satgraph.world.limits import MAX_GRID_SIZE, check_grid_size

_FOUR_CONNECTED = ndimage.generate_binary_structure(2, 1)
_IMAGE_SUFFIXES = (".png", ".bmp", ".gif", ".pgm", ".ppm", ".tif", ".tiff", ".jpg", ".jpeg")


def largest_free_component(occupied: np.ndarray, blocked: np.ndarray | None = None) -> np.ndarray:
    """Mark every free cell outside the largest 4-connected free component as occupied.

    Ties between equally large components go to the one containing the lowest row-major
    cell, so the result is deterministic. ``blocked`` ``(G, G, 4)`` marks edges between
    free cells that do not connect them (a ROS map's thin walls).
    """
    if blocked is not None and blocked.any():
        return _largest_component_with_cuts(occupied, blocked)
    labels, count = ndimage.label(~occupied, structure=_FOUR_CONNECTED)
    if count == 0:
        return occupied.copy()
    sizes = np.bincount(labels.ravel())[1:]
    keep = 1 + int(np.argmax(sizes))
    return labels != keep


def _largest_component_with_cuts(occupied: np.ndarray, blocked: np.ndarray) -> np.ndarray:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    free = ~occupied
    node = np.full(occupied.shape, -1, dtype=np.int64)
    node[free] = np.arange(int(free.sum()))
    sources, targets = [], []
    # North (+row) and east (+col) edges; each is stored once, the graph is undirected.
    for direction, (d_row, d_col) in ((0, (1, 0)), (1, (0, 1))):
        a = node[: node.shape[0] - d_row, : node.shape[1] - d_col]
        b = node[d_row:, d_col:]
        open_ = (a >= 0) & (b >= 0) & ~blocked[: a.shape[0], : a.shape[1], direction]
        sources.append(a[open_])
        targets.append(b[open_])
    n = int(free.sum())
    src, dst = np.concatenate(sources), np.concatenate(targets)
    graph = coo_matrix((np.ones(len(src)), (src, dst)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    keep = int(np.argmax(np.bincount(labels)))  # components are numbered in node order
    result = np.ones(occupied.shape, dtype=bool)
    result[free] = labels != keep
    return result


def empty_map(grid_size: int) -> np.ndarray:
    """An obstacle-free ``grid_size`` x ``grid_size`` grid."""
    return np.zeros((grid_size, grid_size), dtype=bool)


def cluttered_map(grid_size: int, density: float, rng: np.random.Generator) -> np.ndarray:
    """Random rectangular obstacles covering at least ``density`` of the lattice points.

    Rectangles have sides of 1 to ``max(1, grid_size // 5)`` points and are dropped until
    the occupied fraction reaches ``density``; then only the largest free component is kept
    (which can add a little more occupancy). A draw whose free component has fewer than two
    nodes is redrawn, so the robot always has somewhere to go.
    """
    if density <= 0.0:
        return empty_map(grid_size)
    max_side = max(1, grid_size // 5)
    target = density * grid_size * grid_size
    for _ in range(100):
        occupied = np.zeros((grid_size, grid_size), dtype=bool)
        while occupied.sum() < target:
            h, w = rng.integers(1, max_side + 1, size=2)
            r, c = rng.integers(0, grid_size, size=2)
            occupied[r : r + h, c : c + w] = True
        occupied = largest_free_component(occupied)
        if (~occupied).sum() >= 2:
            return occupied
    raise ValueError(
        f"obstacle_density={density} leaves no connected free space on a {grid_size}x"
        f"{grid_size} lattice; use a lower density"
    )


def _read_text_map(path: Path) -> np.ndarray:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise ValueError(
            f"obstacles: cannot read map file {path} as text of '.'/'#' ({error})"
        ) from None
    lines = [line.rstrip("\n\r") for line in text.splitlines()]
    lines = [line for line in lines if line.strip()]
    if not lines:
        raise ValueError(f"obstacles: map file {path} is empty")
    bad = sorted({ch for line in lines for ch in line} - {".", "#"})
    if bad:
        raise ValueError(
            f"obstacles: map file {path} may only contain '.' (free) and '#' (occupied), "
            f"found {''.join(bad)!r}"
        )
    widths = {len(line) for line in lines}
    if len(widths) != 1:
        raise ValueError(f"obstacles: map file {path} has lines of different lengths {widths}")
    check_grid_size(f"obstacles: map file {path}", max(len(lines), *widths))
    grid = np.array([[ch == "#" for ch in line] for line in lines], dtype=bool)
    return grid[::-1]


def _read_image_map(path: Path) -> np.ndarray:
    from PIL import Image

    try:
        with Image.open(path) as image:
            size = max(image.size)  # from the header: a huge image is refused undecoded
            if size <= MAX_GRID_SIZE:
                gray = np.asarray(image.convert("L"), dtype=np.uint8)
                transparent = np.zeros(gray.shape, dtype=bool)
                if "A" in image.getbands() or "transparency" in image.info:
                    transparent = np.asarray(image.convert("RGBA"))[..., 3] == 0
    except (OSError, SyntaxError, ValueError, Image.DecompressionBombError) as error:
        # PIL's UnidentifiedImageError is an OSError; a truncated file can raise others.
        raise ValueError(f"obstacles: cannot read map image {path} ({error})") from None
    check_grid_size(f"obstacles: map image {path}", size)
    # Dark pixels are obstacles: the convention of occupancy-grid images (ROS map_server).
    # Fully transparent pixels are free whatever their colour: an RGBA map drawn on a
    # transparent background (stored as black, alpha 0) would otherwise be all obstacle.
    return ((gray < 128) & ~transparent)[::-1]


def load_user_map(obstacles: Any) -> np.ndarray:
    """Read a user map into a validated square occupancy grid (true = occupied).

    Parameters
    ----------
    obstacles : array_like or path
        A boolean array indexed ``[row, col]`` (row 0 = south), or the path of a ``.txt``
        file (UTF-8) of ``.``/``#`` or of a black-and-white image, both drawn north up.
        In an image, pixels darker than 128 (of 255, in grey) are obstacles, except fully
        transparent pixels (alpha 0), which are free.

    Raises
    ------
    ValueError
        Naming ``obstacles`` (and the path): if the file is missing or cannot be read as
        a map, the grid is not square, smaller than 2x2 or larger than 316x316, or it has
        no free cell.
    """
    if isinstance(obstacles, (str, os.PathLike)):
        path = Path(obstacles)
        if not path.is_file():
            raise ValueError(
                f"obstacles: {str(obstacles)!r} is neither 'empty', 'cluttered' nor an "
                "existing map file (.txt of '.'/'#', or an image)"
            )
        if path.suffix.lower() in _IMAGE_SUFFIXES:
            grid = _read_image_map(path)
        else:
            grid = _read_text_map(path)
    else:
        grid = np.asarray(obstacles)
        if grid.dtype != bool:
            if grid.dtype.kind not in "iuf" or not np.isin(grid, (0, 1)).all():
                raise ValueError("obstacles: an array map must be boolean (or 0/1)")
            grid = grid.astype(bool)
    if grid.ndim != 2 or grid.shape[0] != grid.shape[1]:
        raise ValueError(f"obstacles: a user map must be a square 2-D grid, got shape {grid.shape}")
    if grid.shape[0] < 2:
        raise ValueError(f"obstacles: a user map must be at least 2x2, got {grid.shape}")
    if grid.all():
        raise ValueError("obstacles: the user map has no free node")
    return np.ascontiguousarray(grid)
