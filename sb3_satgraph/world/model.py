"""The maths of MODEL.md sections 4 and 5, in one place.

The simulator, the baselines' look-ahead and the metrics all call these functions; none of
them keeps a copy. Every function takes the operators it needs (``mean_adjacency``,
``transition_t``) as arguments, so it runs unchanged on a subgraph.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def belief_entropy(beliefs: np.ndarray) -> np.ndarray:
    """Shannon entropy in bits of each probability vector along the last axis.

    ``0 log 0`` is taken as 0, so an all-zero row (an undiscovered target) has entropy 0.
    """
    logs = np.zeros_like(beliefs)
    np.log2(beliefs, out=logs, where=beliefs > 0)
    return -(beliefs * logs).sum(axis=-1)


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
        ``(M, N)`` beliefs; rows of unknown targets are ignored (and returned as zeros).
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
        New ``(M, N)`` beliefs: a detected target is one-hot at its node; any other known
        target loses the field of view's mass and is renormalised, or becomes uniform
        outside the field of view when no mass is left.
    """
    out = np.where(known[:, None], beliefs, 0.0)
    out[:, fov_nodes] *= 1.0 - p_detect
    total = out.sum(axis=1)
    exhausted = known & (total <= 0.0)
    np.divide(out, total[:, None], out=out, where=total[:, None] > 0.0)
    if exhausted.any():
        outside = np.ones(beliefs.shape[1])
        outside[fov_nodes] = 0.0
        if outside.sum() == 0.0:  # the field of view covers the map: nothing else to hold
            outside[:] = 1.0
        out[exhausted] = outside / outside.sum()
    detected = np.flatnonzero(detected_at >= 0)
    if len(detected):
        out[detected] = 0.0
        out[detected, detected_at[detected]] = 1.0
    return out


def candidate_count(beliefs: np.ndarray, confidence: float = 0.95) -> np.ndarray:
    """Fewest nodes whose belief mass reaches ``confidence``, per row (MODEL.md 10)."""
    ordered = -np.sort(-beliefs, axis=-1)
    cumulative = np.cumsum(ordered, axis=-1)
    # A tolerance, so a one-hot belief summing to 1 - 1e-16 still counts one node.
    return (cumulative < confidence - 1e-12).sum(axis=-1) + 1
