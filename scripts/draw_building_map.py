"""Draw the shipped ROS map of a building floor (sb3_satgraph/maps/building.{pgm,yaml}).

    python scripts/draw_building_map.py

A 24 m x 18 m floor at 0.1 m per pixel, north up: outer walls 0.3 m thick, a corridor
along its length, three rooms north of it and two south, 0.1 m interior walls (thinner
than any lattice cell, so they cut lattice edges rather than cells), 1.6 m double doors
(wide enough that every lattice of spacing up to 1.5 m has an edge through each), and an
unmapped (unknown) yard in the south-east corner. map_server's conventions: 254 free,
0 occupied, 205 unknown.
"""

from pathlib import Path

import numpy as np
from PIL import Image

FREE, WALL, UNKNOWN = 254, 0, 205
PIXEL = 0.1
OUT = Path(__file__).resolve().parents[1] / "sb3_satgraph" / "maps"


def _px(metres: float) -> int:
    return int(round(metres / PIXEL))


def draw() -> np.ndarray:
    """Grey pixels indexed [y, x] with y = 0 the south edge (flipped when saved)."""
    width, height = _px(24), _px(18)
    floor = np.full((height, width), FREE, dtype=np.uint8)

    def wall(x0, y0, x1, y1):
        floor[_px(y0) : max(_px(y1), _px(y0) + 1), _px(x0) : max(_px(x1), _px(x0) + 1)] = WALL

    def door(x0, y0, x1, y1):
        floor[_px(y0) : max(_px(y1), _px(y0) + 1), _px(x0) : max(_px(x1), _px(x0) + 1)] = FREE

    wall(0, 0, 24, 0.3), wall(0, 17.7, 24, 18), wall(0, 0, 0.3, 18), wall(23.7, 0, 24, 18)
    # Corridor between y = 7 and y = 10, its walls 0.1 m thick.
    wall(0, 7, 24, 7.1), wall(0, 10, 24, 10.1)
    # Rooms north of the corridor: x = 0-8, 8-15, 15-24.
    wall(8, 10, 8.1, 18), wall(15, 10, 15.1, 18)
    for x in (3, 11, 19):
        door(x, 10, x + 1.6, 10.1)
    door(8, 14, 8.1, 15.6)  # between the first two rooms
    # Rooms south of it: x = 0-11 and 11-17; east of x = 17 the unmapped yard.
    wall(11, 0, 11.1, 7), wall(17, 0, 17.1, 7)
    for x in (5, 13):
        door(x, 7, x + 1.6, 7.1)
    floor[_px(0.3) : _px(7), _px(17.1) : _px(23.7)] = UNKNOWN
    return floor


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    Image.fromarray(draw()[::-1]).save(OUT / "building.pgm")
    (OUT / "building.yaml").write_text(
        "image: building.pgm\nresolution: 0.1\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n"
    )
    print(f"wrote {OUT / 'building.pgm'} and {OUT / 'building.yaml'}")


if __name__ == "__main__":
    main()
