"""Upper bounds of the world options that size an allocation.

Generous for the thesis's maps (at most 21x21, 20 targets), small enough that a typo
fails at once with a ``ValueError`` naming the option instead of a ``MemoryError``
seconds later. Both :mod:`~sb3_satgraph.world.config` and :mod:`~sb3_satgraph.world.maps`
read them; neither imports the other's bounds.
"""

from __future__ import annotations

#: The bounds:
#:
#: ``MAX_LATTICE_POINTS``  ``grid_size**2`` (every lattice point may be a node): 10^5,
#:                         i.e. ``grid_size <= 316``.
#: ``MAX_TARGETS``         the largest ``num_targets``: beliefs are a dense (M, N) array.
#: ``MAX_FOV_NODES``       nodes in one field of view, ``sensor_range / resolution``
#:                         lattice steps in radius, clipped to the map.
#: ``MAX_FOV_ENTRIES``     lattice points x field-of-view nodes: the entries of the
#:                         field-of-view matrix (about 16 bytes each while it is built).
#: ``MAX_STEPS``           ``max_steps`` (every step is recorded) and ``n_vel``.
MAX_LATTICE_POINTS = 100_000
MAX_GRID_SIZE = 316
MAX_TARGETS = 10_000
#: The largest beliefs array, targets x lattice points (float64: 400 MB).
MAX_BELIEF_ENTRIES = 50_000_000
MAX_FOV_NODES = 4096
MAX_FOV_ENTRIES = 25_000_000
MAX_STEPS = 1_000_000
#: The largest team (``num_robots``, MODEL.md 11): every robot adds one sensing and, in the
#: team env, one observation per step.
MAX_ROBOTS = 64


def check_grid_size(name: str, grid_size: int) -> None:
    """Raise a ``ValueError`` naming ``name`` if ``grid_size`` exceeds :data:`MAX_GRID_SIZE`."""
    if grid_size > MAX_GRID_SIZE:
        raise ValueError(
            f"{name}: a {grid_size}x{grid_size} lattice is too large; at most "
            f"{MAX_GRID_SIZE}x{MAX_GRID_SIZE} ({MAX_LATTICE_POINTS} lattice points)"
        )
