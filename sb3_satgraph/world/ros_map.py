"""ROS ``map_server`` maps (``map.yaml`` + its image) as a lattice (MODEL.md 12).

The lattice is laid over the map's extent at the env's own ``resolution`` (metres between
lattice points, not the map's metres per pixel). A lattice cell is occupied when more than
half of the map pixels whose centres fall in it are; two free 4-neighbours are joined only
when the straight segment between their centres crosses no occupied pixel, so a wall
thinner than a cell still cuts the edge across it. A map that is not square is padded with
occupied cells to a square lattice (the free graph is the same).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sb3_satgraph.world.graph import DIRECTIONS, OccupancyGrid
from sb3_satgraph.world.limits import check_grid_size

UNKNOWN_AS = ("occupied", "free")
#: The ROS map of a building floor that ships with the package (24 m x 18 m, rooms, a
#: corridor, thin interior walls and an unmapped yard; ``scripts/draw_building_map.py``).
BUILDING_MAP = Path(__file__).resolve().parents[1] / "maps" / "building.yaml"
#: Map images above this many pixels are refused before they are decoded.
MAX_MAP_PIXELS = 64_000_000
_REQUIRED_KEYS = ("image", "resolution", "origin", "occupied_thresh", "free_thresh")


@dataclass(frozen=True)
class LatticeMap:
    """An occupancy lattice with the edges that a map's walls cut.

    Attributes
    ----------
    occupied : numpy.ndarray
        ``(G, G)`` bool ``[row, col]``, row 0 the southernmost.
    blocked : numpy.ndarray
        ``(G, G, 4)`` bool: the edge from a cell in each :class:`~sb3_satgraph.world.graph.Action`
        direction is cut (set on both of its ends).
    pixels : OccupancyGrid
        The blocked pixels (occupied, and unknown ones with ``unknown_as="occupied"``),
        placed so that lattice point (r, c) lies at (c, r) * resolution metres.
    """

    occupied: np.ndarray
    blocked: np.ndarray
    #: The map's own pixels in the world's frame (for line of sight and PRMs on it).
    pixels: OccupancyGrid | None = None


def is_ros_map(path: Path) -> bool:
    """Whether ``path`` names a ROS map description (``.yaml`` / ``.yml``)."""
    return path.suffix.lower() in (".yaml", ".yml")


def _number(path: Path, key: str, value, low: float, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"obstacles: ROS map {path}: {key} must be a number, got {value!r}")
    if not low <= value <= high:
        raise ValueError(
            f"obstacles: ROS map {path}: {key} must be in [{low}, {high}], got {value}"
        )
    return float(value)


def _read_description(path: Path) -> dict:
    import yaml

    try:
        description = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as error:
        reason = str(error).splitlines()[0]
        raise ValueError(f"obstacles: cannot read ROS map {path} ({reason})") from None
    if not isinstance(description, dict):
        raise ValueError(f"obstacles: ROS map {path} is not a YAML mapping of map_server keys")
    missing = [key for key in _REQUIRED_KEYS if key not in description]
    if missing:
        raise ValueError(f"obstacles: ROS map {path} lacks the keys {', '.join(missing)}")
    mode = description.get("mode", "trinary")
    if mode != "trinary":
        raise ValueError(
            f"obstacles: ROS map {path}: mode {mode!r} is not supported, only 'trinary'"
        )
    origin = description["origin"]
    if not isinstance(origin, (list, tuple)) or len(origin) != 3:
        raise ValueError(f"obstacles: ROS map {path}: origin must be [x, y, yaw], got {origin!r}")
    if _number(path, "origin yaw", origin[2], -math.inf, math.inf) != 0.0:
        raise ValueError(
            f"obstacles: ROS map {path}: a rotated map (origin yaw {origin[2]}) is not "
            "supported; yaw must be 0"
        )
    negate = description.get("negate", 0)
    if negate not in (0, 1) or isinstance(negate, float):
        raise ValueError(f"obstacles: ROS map {path}: negate must be 0 or 1, got {negate!r}")
    return description


def _read_pixels(path: Path, image_path: Path) -> np.ndarray:
    """The map image's grey values, row 0 the image's top row (north)."""
    from PIL import Image

    if not image_path.is_file():
        raise ValueError(f"obstacles: ROS map {path}: its image {image_path} does not exist")
    try:
        with Image.open(image_path) as image:
            width, height = image.size
            if width * height > MAX_MAP_PIXELS:
                raise ValueError(
                    f"obstacles: ROS map image {image_path} has {width}x{height} pixels; at "
                    f"most {MAX_MAP_PIXELS:.0e}"
                )
            return np.asarray(image.convert("L"), dtype=np.float64)
    except (OSError, SyntaxError, Image.DecompressionBombError) as error:
        raise ValueError(f"obstacles: cannot read ROS map image {image_path} ({error})") from None


def load_ros_map(path: str | Path, resolution: float, unknown_as: str = "occupied") -> LatticeMap:
    """Read a ROS ``map_server`` map into a lattice of spacing ``resolution`` metres.

    Parameters
    ----------
    path : str or path
        The map's ``.yaml`` (keys ``image``, relative to the yaml, ``resolution``
        (metres per pixel), ``origin`` ``[x, y, yaw]`` with yaw 0, ``negate``,
        ``occupied_thresh``, ``free_thresh``, optional ``mode: trinary``).
    resolution : float
        The lattice spacing in metres (the env's ``resolution``).
    unknown_as : str
        What a pixel neither free nor occupied counts as: ``"occupied"`` or ``"free"``.

    Raises
    ------
    ValueError
        Naming ``obstacles`` and the path: a file that is not such a map, a missing
        image, thresholds outside [0, 1], a rotated origin, a lattice larger than
        316x316 at this ``resolution``, or no free cell.
    """
    path = Path(path)
    if unknown_as not in UNKNOWN_AS:
        raise ValueError(f"unknown_as must be one of {UNKNOWN_AS}, got {unknown_as!r}")
    description = _read_description(path)
    pixel = _number(path, "resolution", description["resolution"], 1e-9, math.inf)
    occupied_thresh = _number(path, "occupied_thresh", description["occupied_thresh"], 0, 1)
    free_thresh = _number(path, "free_thresh", description["free_thresh"], 0, 1)
    if free_thresh > occupied_thresh:
        raise ValueError(
            f"obstacles: ROS map {path}: free_thresh {free_thresh} is above occupied_thresh "
            f"{occupied_thresh}"
        )
    grey = _read_pixels(path, path.parent / str(description["image"]))
    # map_server's trinary reading: p = (255 - v) / 255, or v / 255 with negate.
    p = grey / 255.0 if description.get("negate", 0) else (255.0 - grey) / 255.0
    blocked_pixel = p > occupied_thresh
    if unknown_as == "occupied":
        blocked_pixel |= p >= free_thresh
    blocked_pixel = blocked_pixel[::-1]  # row 0 = south, as the lattice
    height, width = blocked_pixel.shape
    rows = max(1, math.ceil(height * pixel / resolution - 1e-9))
    cols = max(1, math.ceil(width * pixel / resolution - 1e-9))
    size = max(rows, cols)
    check_grid_size(f"obstacles: ROS map {path} at resolution={resolution:g} m", size)
    # Each pixel's centre falls in one lattice cell: a cell is occupied when more than
    # half of its pixels are (a cell with none, padding, is occupied).
    pixel_rows = np.minimum(((np.arange(height) + 0.5) * pixel / resolution).astype(int), size - 1)
    pixel_cols = np.minimum(((np.arange(width) + 0.5) * pixel / resolution).astype(int), size - 1)
    cell = pixel_rows[:, None] * size + pixel_cols[None, :]
    counts = np.bincount(cell.ravel(), minlength=size * size)
    hits = np.bincount(cell.ravel(), weights=blocked_pixel.ravel(), minlength=size * size)
    occupied = (counts == 0) | (hits > counts / 2)
    occupied = occupied.reshape(size, size)
    if occupied.all():
        raise ValueError(
            f"obstacles: ROS map {path} has no free cell at resolution={resolution:g} m"
        )
    blocked = _cut_edges(occupied, blocked_pixel, pixel, resolution)
    # Lattice cell j covers [j, j + 1) * resolution from the map's south-west corner and
    # its point sits at j * resolution: the corner is at -resolution / 2.
    half = -0.5 * resolution
    return LatticeMap(occupied, blocked, OccupancyGrid(blocked_pixel, pixel, (half, half)))


def _cut_edges(
    occupied: np.ndarray, blocked_pixel: np.ndarray, pixel: float, resolution: float
) -> np.ndarray:
    """``(G, G, 4)``: the edges between free 4-neighbours whose segment crosses a
    blocked pixel (sampled at a quarter pixel along the segment)."""
    size = occupied.shape[0]
    height, width = blocked_pixel.shape
    samples = max(2, int(math.ceil(4 * resolution / pixel)) + 1)
    fraction = np.linspace(0.0, 1.0, samples)
    blocked = np.zeros((size, size, 4), dtype=bool)
    cells = np.argwhere(~occupied)
    for direction in (0, 1):  # north and east; south and west are their reverse
        step = DIRECTIONS[direction]
        ends = cells + step
        inside = (ends < size).all(axis=1)
        start, end = cells[inside], ends[inside]
        free = ~occupied[end[:, 0], end[:, 1]]
        start, end = start[free], end[free]
        # Points along the segment between the cells' centres, in metres from the map's
        # south-west corner, then the pixel under each (outside the map: not blocked).
        centre = (start[:, None, :] + 0.5 + fraction[None, :, None] * step) * resolution
        pixel_index = np.floor(centre / pixel).astype(np.int64)
        row, col = pixel_index[..., 0], pixel_index[..., 1]
        on_map = (row >= 0) & (row < height) & (col >= 0) & (col < width)
        hit = np.zeros(row.shape, dtype=bool)
        hit[on_map] = blocked_pixel[row[on_map], col[on_map]]
        cut = hit.any(axis=1)
        blocked[start[cut, 0], start[cut, 1], direction] = True
        blocked[end[cut, 0], end[cut, 1], direction + 2] = True
    return blocked
