"""The maths of MODEL.md sections 4 and 5, in one place.

The simulator, the baselines' look-ahead and the metrics all call these functions; none of
them keeps a copy. Every function takes the operators it needs (``mean_adjacency``,
``transition_t``) as arguments, so it runs unchanged on a subgraph.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from scipy import special

_LN2 = math.log(2.0)


def belief_entropy(beliefs: np.ndarray) -> np.ndarray:
    """Shannon entropy in bits of each probability vector along the last axis.

    ``0 log 0`` is taken as 0, so an all-zero row (an undiscovered target) has entropy 0.
    """
    return special.entr(beliefs).sum(axis=-1) / _LN2


def diffuse_search_map(
    search_entropy: np.ndarray, mean_adjacency: sp.spmatrix, coef: float
) -> np.ndarray:
    """One target tick of unidirectional diffusion of the search map (MODEL.md 4).

    ``H <- clip(H + C * max(0, Abar @ H - H), 0, 1)`` with ``Abar = D^-1 A``: a node only
    gains entropy, and never more than its neighbours' mean, so ``H`` stays in [0, 1] and
    obeys the maximum principle.
    """
    gain = mean_adjacency @ search_entropy
    gain -= search_entropy
    np.maximum(gain, 0.0, out=gain)
    out = search_entropy + coef * gain
    return np.clip(out, 0.0, 1.0, out=out)


def predict_beliefs(beliefs: np.ndarray, transition_t: sp.spmatrix) -> np.ndarray:
    """Predict a ``(M, N)`` stack of beliefs one target tick ahead: ``B <- B T``.

    ``transition_t`` is the transpose of the random-walk matrix T (CSR), because
    ``B T = (T^T B^T)^T`` is the fast sparse product.
    """
    return np.ascontiguousarray((transition_t @ beliefs.T).T)


def update_beliefs(
    beliefs: np.ndarray,
    known: np.ndarray,
    fov_nodes: np.ndarray,
    detected_at: np.ndarray,
    p_detect: float = 1.0,
) -> np.ndarray:
    """Bayes update of every known target's belief after one sensing (MODEL.md 5).

    Parameters
    ----------
    beliefs : numpy.ndarray
        ``(M, N)`` beliefs; rows of unknown targets must be zero.
    known : numpy.ndarray
        ``(M,)`` bool, targets discovered before or by this sensing.
    fov_nodes : numpy.ndarray
        Nodes in the field of view.
    detected_at : numpy.ndarray
        ``(M,)`` node at which each target was detected now, -1 if not detected.
    p_detect : float
        Detection probability: a missed target's mass in the field of view is multiplied
        by ``1 - p_detect`` (0 for a perfect sensor).

    Returns
    -------
    numpy.ndarray
        The ``(M, N)`` beliefs after the update: a detected target is one-hot at its node;
        any other known target loses the field of view's mass and is renormalised, or
        becomes uniform outside the field of view when no mass is left. When nothing
        changes, ``beliefs`` itself is returned (never modified in place), so callers can
        skip recomputing what depends on it.
    """
    is_detected = detected_at >= 0
    in_view = beliefs[:, fov_nodes]
    missed = known & ~is_detected & (in_view.sum(axis=1) > 0.0)
    any_detected = is_detected.any()
    if not any_detected and not missed.any():
        return beliefs  # nothing seen, nothing to learn: the beliefs are unchanged
    out = beliefs.copy()
    # Rows with no mass in view are unchanged by this; detected rows are overwritten below.
    out[:, fov_nodes] = in_view * (1.0 - p_detect)
    total = out.sum(axis=1)
    exhausted = missed & (total <= 0.0)
    out /= np.where(total > 0.0, total, 1.0)[:, None]
    if exhausted.any():
        outside = np.ones(beliefs.shape[1])
        outside[fov_nodes] = 0.0
        if outside.sum() == 0.0:  # the field of view covers the map: nothing else to hold
            outside[:] = 1.0
        out[exhausted] = outside / outside.sum()
    if any_detected:
        rows = is_detected.nonzero()[0]
        out[rows] = 0.0
        out[rows, detected_at[rows]] = 1.0
    return out


def candidate_count(beliefs: np.ndarray, confidence: float = 0.95) -> np.ndarray:
    """Fewest nodes whose belief mass reaches ``confidence``, per row (MODEL.md 10)."""
    ordered = -np.sort(-beliefs, axis=-1)
    cumulative = np.cumsum(ordered, axis=-1)
    # A tolerance, so a one-hot belief summing to 1 - 1e-16 still counts one node.
    return (cumulative < confidence - 1e-12).sum(axis=-1) + 1
