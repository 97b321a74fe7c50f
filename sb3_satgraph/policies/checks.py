"""Cheap checks of a graph observation before a model acts on it.

A model reads the node columns it was trained with (:func:`feature_columns` of its
``observation_channels`` and ``team_column``). An observation of another layout would
otherwise fail deep inside torch ("mat1 and mat2 shapes cannot be multiplied") or in
SB3's shape check, neither of which says which env the model needs; NaN, or a ``robot`` /
``neighbors`` / ``edge_index`` entry outside the padding, would silently give some action
(an index past the padding even reads the next sample's rows of a batch).

:func:`check_graph_observation` runs on every ``predict`` and ``predict_graph`` call, so it
is a handful of vectorised numpy reductions over arrays of a few thousand floats: about
0.1 ms for one observation of the shipped models' env, a few percent of a decision.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from sb3_satgraph.envs.observation import OBSERVATION_KEYS, feature_columns

#: How to build the env a model needs: named in every refusal.
HOW_TO_MAKE_ENV = (
    "make the env the model was made for with sb3_satgraph.make_pretrained_env(<shipped "
    "name or .zip path>), or gym.make(<env id>, observation_channels={channels})"
)


def _layout(channels: tuple[str, ...], team_column: bool) -> str:
    return (
        f"observation_channels={list(channels)}, team_column={team_column}: the columns "
        f"{list(feature_columns(channels, team_column))}"
    )


def check_graph_observation(
    observation: Mapping[str, Any], channels: tuple[str, ...], team_column: bool
) -> None:
    """Refuse an observation that the model with this layout cannot read.

    Parameters
    ----------
    observation : mapping of str to array-like
        One padded observation, or a batch stacked along a leading axis.
    channels : tuple of str
        The model's ``observation_channels``.
    team_column : bool
        Whether the model reads the team column.

    Raises
    ------
    ValueError
        If a key is missing; if ``x`` has another number of node columns than the model
        reads; if any value is NaN or infinite; or if ``robot``, ``neighbors`` or
        ``edge_index`` holds an index outside the padding (``neighbors`` may be -1: no
        neighbour that way) or, for ``robot`` and ``neighbors``, on a padded row.
    """
    missing = [key for key in OBSERVATION_KEYS if key not in observation]
    if missing:
        raise ValueError(
            f"observation lacks the keys {missing}; a SATGraph observation has "
            f"{list(OBSERVATION_KEYS)}: " + HOW_TO_MAKE_ENV.format(channels=list(channels))
        )
    arrays = {key: np.asarray(observation[key]) for key in OBSERVATION_KEYS}
    x = arrays["x"]
    width = len(feature_columns(channels, team_column))
    if x.ndim < 2 or x.shape[-1] != width:
        raise ValueError(
            f"observation: x has {x.shape[-1] if x.ndim else 0} node columns (shape "
            f"{x.shape}), this model reads {width} ({_layout(channels, team_column)}); "
            + HOW_TO_MAKE_ENV.format(channels=list(channels))
        )
    for key, value in arrays.items():
        # One reduction per key over a few thousand floats.
        if value.dtype.kind == "f" and not np.isfinite(value).all():
            raise ValueError(
                f"observation: {key} holds NaN or infinite values; every entry of a "
                "SATGraph observation is finite"
            )
    max_nodes = x.shape[-2]
    node_mask = arrays["node_mask"].reshape(-1) > 0.5
    # Row of every index in the batch's flat numbering (sample b's rows start at b * N).
    offsets = np.arange(0, node_mask.size, max_nodes).reshape(-1, 1)
    for key, lowest in (("robot", 0), ("neighbors", -1)):
        index = np.rint(arrays[key]).astype(np.int64).reshape(len(offsets), -1)
        if index.size and (index.min() < lowest or index.max() >= max_nodes):
            raise ValueError(
                f"observation: {key} holds {int(index.min())}..{int(index.max())}, "
                f"allowed are node rows {lowest}..{max_nodes - 1} of x"
                + (" (-1: no neighbour)" if lowest < 0 else "")
            )
        real = node_mask[np.maximum(index, 0) + offsets]
        if not (real | (index < 0)).all():
            raise ValueError(
                f"observation: {key} points at a padded row of x (node_mask 0); allowed "
                "are the rows of real nodes"
            )
    edges = arrays["edge_index"]
    if edges.size and (edges.min() < -0.5 or edges.max() > max_nodes - 0.5):
        raise ValueError(
            f"observation: edge_index holds {float(edges.min()):g}..{float(edges.max()):g}, "
            f"allowed are node rows 0..{max_nodes - 1} of x"
        )
