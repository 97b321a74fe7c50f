"""The metrics of MODEL.md 10 (thesis section 5.2), each in one place.

They work on what :class:`~sb3_satgraph.evaluation.recorder.EpisodeRecorder` keeps of an
episode: per-step totals and the beliefs at the end.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from sb3_satgraph.world import model

#: Upper ends of the candidate-count bins of the thesis: tracked, not lost, almost lost.
THRESHOLDS = (4, 8, 15)
CATEGORIES = ("tracked", "not_lost", "almost_lost", "lost")


def entropy_decrease_rate(search_entropy: np.ndarray, initial: float) -> np.ndarray:
    """``(H_Q(0) - H_Q(t)) / H_Q(0)`` per step; 0 where the initial map holds no entropy.

    ``initial`` is the search map's total before the first sensing.
    """
    search_entropy = np.asarray(search_entropy, dtype=np.float64)
    if initial <= 0:
        return np.zeros_like(search_entropy)
    return (initial - search_entropy) / initial


def fraction_discovered(n_discovered: np.ndarray, num_targets: int) -> np.ndarray:
    """Fraction of the targets discovered per step (1 when there are no targets)."""
    n_discovered = np.asarray(n_discovered, dtype=np.float64)
    if num_targets == 0:
        return np.ones_like(n_discovered)
    return n_discovered / num_targets


def candidate_counts(
    beliefs: np.ndarray, known: np.ndarray, confidence: float = 0.95
) -> np.ndarray:
    """Fewest nodes holding ``confidence`` of each target's belief; -1 if never discovered."""
    counts = np.full(len(known), -1, dtype=np.int64)
    if known.any():
        counts[known] = model.candidate_count(beliefs[known], confidence)
    return counts


def threshold_split(counts: np.ndarray) -> dict[str, int]:
    """Targets per category: tracked (<= 4), not lost (5-8), almost lost (9-15), lost.

    The bins are exclusive and sum to the number of targets; a never-discovered target
    (count -1) is lost.
    """
    counts = np.asarray(counts)
    found = counts >= 0
    edges = (0, *THRESHOLDS)
    split = {
        name: int(((counts > low) & (counts <= high) & found).sum())
        for name, low, high in zip(CATEGORIES[:-1], edges[:-1], edges[1:], strict=True)
    }
    split["lost"] = int(len(counts) - sum(split.values()))
    return split


def target_entropy_sum(belief_entropies: np.ndarray, known: np.ndarray, num_free: int) -> float:
    """``sum_j H(B_j)``, an undiscovered target counting as uniform (``log2 N_free``)."""
    return float(model.target_entropy(belief_entropies, known, num_free))


def no_observation_entropy(
    beliefs: np.ndarray, known: np.ndarray, steps: int, n_vel: int, transition_t: sp.spmatrix
) -> float:
    """``J_max``: the entropy sum over ``steps`` steps if nothing were ever observed.

    Beliefs known at reset are only predicted (on target ticks); unknown targets stay
    uniform. Steps are counted 1..``steps``, as in ``J``.
    """
    num_free = beliefs.shape[1]
    unknown = len(known) - int(np.count_nonzero(known))
    total = steps * unknown * math.log2(num_free)
    current = beliefs[known]
    entropy = float(model.belief_entropy(current).sum()) if len(current) else 0.0
    for t in range(steps):
        if len(current) and (t + 1) % n_vel == 0:
            current = model.predict_beliefs(current, transition_t)
            entropy = float(model.belief_entropy(current).sum())
        total += entropy
    return total


def normalized_entropy_sum(j: float, j_max: float, j_min: float = 0.0) -> float:
    """``J-bar = (J_max - J) / (J_max - J_min)``; higher is better.

    Not clipped: a miss can spread a belief beyond its prediction-only counterpart, so
    ``J > J_max`` (J-bar < 0) is possible, if rare. 1 when ``J_max == J_min``.
    """
    if j_max <= j_min:
        return 1.0
    return (j_max - j) / (j_max - j_min)


def all_discovered_step(n_discovered: np.ndarray, num_targets: int) -> float:
    """The first step at which every target had been discovered (MODEL.md 11).

    Parameters
    ----------
    n_discovered : numpy.ndarray
        Targets discovered after each step ``0 .. T`` (0 = after reset).
    num_targets : int
        Targets of the episode.

    Returns
    -------
    float
        The step (0 when all are known at reset, as in ``track``); NaN when some target
        was never discovered or there are none.
    """
    if num_targets <= 0:
        return math.nan
    done = np.flatnonzero(np.asarray(n_discovered) >= num_targets)
    return float(done[0]) if len(done) else math.nan
