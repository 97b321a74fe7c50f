"""The one switch of the package's optional C kernels: the policy's
(:mod:`sb3_satgraph.policies.native`) and the world's (:mod:`sb3_satgraph.world.kernels`).

They are on unless ``SATGRAPH_NATIVE=0`` when the package is imported, and off inside
:func:`disabled` (for comparisons and tests). Each family computes what its Python path
computes (the world's bit for bit, the policy's up to float32 rounding), so the switch
changes speed, not results.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

__all__ = ["disabled", "enabled"]

_state = {"enabled": os.environ.get("SATGRAPH_NATIVE", "1") != "0"}


def enabled() -> bool:
    """Whether the C kernels may run (each family also needs its extension built)."""
    return _state["enabled"]


@contextlib.contextmanager
def disabled() -> Iterator[None]:
    """Run the Python paths inside the block."""
    saved, _state["enabled"] = _state["enabled"], False
    try:
        yield
    finally:
        _state["enabled"] = saved
