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

from sb3_satgraph.world import kernels
from sb3_satgraph.world.segments import Segments

_LN2 = math.log(2.0)
_ONE_EPISODE = np.zeros(1, dtype=np.int64)


def _node_sums(values: np.ndarray, segments: Segments | None) -> np.ndarray:
    """Sums over the nodes: ``(...,)`` for one graph, ``(..., B)`` for a segmented axis."""
    return values.sum(axis=-1) if segments is None else segments.sums(values)


def belief_entropy(beliefs: np.ndarray, segments: Segments | None = None) -> np.ndarray:
    """Shannon entropy in bits of each probability vector along the last axis.

    ``0 log 0`` is taken as 0, so an all-zero row (an undiscovered target) has entropy 0.
    With ``segments`` the last axis holds B episodes' nodes end to end
    (:mod:`~sb3_satgraph.world.segments`) and the result is ``(..., B)``.
    """
    return _node_sums(special.entr(beliefs), segments) / _LN2


def target_xi(
    beliefs: np.ndarray, belief_entropies: np.ndarray, segments: Segments | None = None
) -> np.ndarray:
    """``xi_k = sum_j H(B_j) [p_jk > 0]`` (thesis eq. 4.2), ``(N,)``.

    ``belief_entropies`` is ``(M,)``, or ``(M, B)`` with ``segments``.
    """
    if segments is None:
        return belief_entropies @ (beliefs > 0)
    if _kernels_take(beliefs):
        return kernels.target_xi(beliefs, belief_entropies, segments)
    return np.einsum("jk,jk->k", segments.spread(belief_entropies), beliefs > 0)


def target_entropy(
    belief_entropies: np.ndarray,
    known: np.ndarray,
    num_free: int,
    present: np.ndarray | None = None,
) -> np.ndarray:
    """``sum_j H(B_j)`` over targets, an undiscovered one counting as uniform over the free
    nodes (``log2 N_free``): the per-step summand of J (MODEL.md 10).

    Parameters
    ----------
    belief_entropies : numpy.ndarray
        ``(..., M)`` entropy of each target's belief (any value for undiscovered ones).
    known : numpy.ndarray
        ``(..., M)`` bool, discovered targets.
    num_free : int
        N_free, the number of free nodes.
    present : numpy.ndarray, optional
        ``(..., M)`` bool, the slots that hold a target (all, by default): sampled futures
        with different numbers of targets share one array.

    Returns
    -------
    numpy.ndarray
        ``(...)`` the sums.
    """
    uniform = math.log2(num_free) if num_free > 1 else 0.0
    terms = np.where(known, belief_entropies, uniform)
    if present is not None:
        terms = np.where(present, terms, 0.0)
    return terms.sum(axis=-1)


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


def miss_update(
    beliefs: np.ndarray,
    in_view: np.ndarray,
    p_detect: float = 1.0,
    segments: Segments | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Condition beliefs on *not* detecting their target in view (negative information).

    Parameters
    ----------
    beliefs : numpy.ndarray
        ``(..., N)`` probability vectors (all-zero rows stay zero).
    in_view : numpy.ndarray
        Boolean mask of the field of view, broadcastable to ``beliefs`` (one view for all
        rows, or one per row).
    p_detect : float
        Detection probability of a target in view.
    segments : Segments, optional
        The last axis holds B episodes' nodes end to end: every sum is per episode, and
        the second result is ``(..., B)``.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        The posteriors ``(..., N)`` (mass in view times ``1 - p_detect``, renormalised;
        uniform outside the view when nothing is left) and ``(...,)`` the probability
        that the target would have been detected, ``p_detect * mass in view``.
    """
    seen = _node_sums(np.where(in_view, beliefs, 0.0), segments)
    out = np.where(in_view, beliefs * (1.0 - p_detect), beliefs)
    total = _node_sums(out, segments)
    divisor = np.where(total > 0.0, total, 1.0)
    out /= divisor[..., None] if segments is None else segments.spread(divisor)
    exhausted = (total <= 0.0) & (seen > 0.0)
    if exhausted.any():
        outside = np.broadcast_to(~np.asarray(in_view), out.shape).astype(np.float64)
        if segments is None:
            count = outside.sum(axis=-1, keepdims=True)
            nodes = out.shape[-1]
        else:
            count = segments.spread(segments.sums(outside))
            nodes = segments.spread(segments.sizes)
            exhausted = segments.spread(exhausted)
        # A view covering the whole map leaves nowhere else: then spread over all nodes.
        outside = np.where(count > 0, outside / np.maximum(count, 1.0), 1.0 / nodes)
        out[exhausted] = outside[exhausted]
    return out, p_detect * seen


def update_beliefs(
    beliefs: np.ndarray,
    known: np.ndarray,
    fov_nodes: np.ndarray,
    detected_at: np.ndarray,
    p_detect: float = 1.0,
    segments: Segments | None = None,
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
    segments : Segments, optional
        The node axis holds B episodes end to end (the batched world): ``known`` and
        ``detected_at`` are then ``(M, B)``, target slot j of every episode, and
        ``fov_nodes`` / ``detected_at`` are nodes of the concatenated axis.

    Returns
    -------
    numpy.ndarray
        The ``(M, N)`` beliefs after the update: a detected target is one-hot at its node;
        any other known target goes through :func:`miss_update`. When nothing changes,
        ``beliefs`` itself is returned (never modified in place), so callers can skip
        recomputing what depends on it.
    """
    if segments is not None:
        out = beliefs.copy()
        entropies = belief_entropy(beliefs, segments)
        update_segmented_beliefs(out, known, fov_nodes, detected_at, p_detect, segments, entropies)
        return out
    is_detected = detected_at >= 0
    missed = known & ~is_detected & (beliefs[:, fov_nodes].sum(axis=1) > 0.0)
    any_detected = is_detected.any()
    if not any_detected and not missed.any():
        return beliefs  # nothing seen, nothing to learn: the beliefs are unchanged
    out = beliefs.copy()
    if missed.any():
        in_view = np.zeros(beliefs.shape[1], dtype=bool)
        in_view[fov_nodes] = True
        out[missed] = miss_update(beliefs[missed], in_view, p_detect)[0]
    if any_detected:
        rows = is_detected.nonzero()[0]
        out[rows] = 0.0
        out[rows, detected_at[rows]] = 1.0
    return out


#: A miss that leaves less than this share of a belief's mass is followed by an exact
#: entropy; above it the closed form of :func:`update_segmented_beliefs` loses at most a
#: factor 1 / share of the entropy's absolute rounding error.
CLOSED_FORM_MIN_SHARE = 0.5
#: Closed-form entropies below this (bits) are summed afresh (a belief left on one node).
CLOSED_FORM_MIN_ENTROPY = 1e-9


def update_segmented_beliefs(
    beliefs: np.ndarray,
    known: np.ndarray,
    fov_nodes: np.ndarray,
    detected_at: np.ndarray,
    p_detect: float,
    segments: Segments,
    belief_entropies: np.ndarray,
    view_counts: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`update_beliefs` on B episodes' nodes end to end, with the new entropies.

    The same update as :func:`miss_update` and the one-hot of a detection, element by
    element; the work outside the views is one renormalising pass, since a miss only
    changes a belief inside its view and its normaliser Z. The entropy of a missed belief
    follows from the terms inside the view alone: with ``S' = H - e + e'`` (``e``, ``e'``
    the terms ``-b log2 b`` in view before and after the miss),
    ``H(b' / Z) = S' / Z + log2 Z``, the identity behind
    :func:`expected_entropy_after_sensing`. Where Z < :data:`CLOSED_FORM_MIN_SHARE`, or
    the closed form is below :data:`CLOSED_FORM_MIN_ENTROPY`, the entropy is summed
    afresh; a detected belief is one-hot, entropy exactly 0.

    Parameters
    ----------
    beliefs : numpy.ndarray
        ``(M, N_total)``, row j holding target slot j of every episode; updated in place.
    known, detected_at : numpy.ndarray
        ``(M, B)``: discovered; node of the concatenated axis where detected now, or -1.
    fov_nodes : numpy.ndarray
        Every episode's view, episode after episode (sorted), on the concatenated axis.
    p_detect : float
        Detection probability.
    segments : Segments
        Where each episode's nodes lie.
    belief_entropies : numpy.ndarray
        ``(M, B)`` entropies of ``beliefs`` before the update.
    view_counts : numpy.ndarray, optional
        ``(B,)`` the size of each episode's view in ``fov_nodes`` (found when not given).

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        ``(M, B)`` bool, the beliefs that changed (missed in view or detected), and the
        ``(M, B)`` entropies after the update.
    """
    is_detected = detected_at >= 0
    if view_counts is None:
        view_counts = np.diff(
            np.append(np.searchsorted(fov_nodes, segments.starts), len(fov_nodes))
        )
    view_starts = np.cumsum(view_counts) - view_counts
    if _kernels_take(beliefs) and beliefs.flags.c_contiguous:  # updated in place
        missed, total, terms, terms_after = kernels.miss_update(
            beliefs, known, is_detected, fov_nodes, view_counts, segments, p_detect, _LN2
        )
    else:
        missed, total, terms, terms_after = _segmented_misses(
            beliefs, known, is_detected, fov_nodes, view_counts, view_starts, p_detect, segments
        )
    if terms_after is None:
        terms_after = 0.0
    changed = missed | is_detected
    entropies = belief_entropies
    if missed.any():
        entropies = belief_entropies.copy()
        exhausted = missed & (total <= 0.0)
        closed = missed & ~exhausted & (total >= CLOSED_FORM_MIN_SHARE)
        z = np.where(closed, total, 1.0)
        closed_form = (belief_entropies - terms + terms_after) / z + np.log2(z)
        # A belief left on one node has entropy 0; the closed form leaves round-off there
        # (1e-16), which would make an exact 0 of the single world a tiny positive.
        closed &= closed_form > CLOSED_FORM_MIN_ENTROPY
        entropies[closed] = closed_form[closed]
        for row, episode in zip(*exhausted.nonzero(), strict=True):
            # Nothing left anywhere: uniform outside the view (everywhere if it covers all).
            first, size = segments.starts[episode], segments.sizes[episode]
            view = fov_nodes[view_starts[episode] : view_starts[episode] + view_counts[episode]]
            outside = np.ones(size)
            outside[view - first] = 0.0
            count = outside.sum()
            beliefs[row, first : first + size] = outside / count if count > 0 else 1.0 / size
        fresh = missed & ~closed
        if fresh.any():
            rows, episodes = fresh.nonzero()
            values, pairs = segments.gather(beliefs, rows, episodes)
            entropies[rows, episodes] = belief_entropy(values, pairs)
    if is_detected.any():
        entropies = entropies.copy() if entropies is belief_entropies else entropies
        np.copyto(beliefs, 0.0, where=segments.spread(is_detected))
        rows, episodes = is_detected.nonzero()
        beliefs[rows, detected_at[rows, episodes]] = 1.0
        entropies[is_detected] = 0.0
    return changed, entropies


def _kernels_take(beliefs: np.ndarray, view: sp.spmatrix | None = None) -> bool:
    """Whether the C kernels compute what the numpy code here computes (world/kernels.py):
    built, switched on, and the numpy path's float64 beliefs (and view)."""
    return (
        kernels.available()
        and beliefs.dtype == np.float64
        and (view is None or view.dtype == np.float64)
    )


def _kernel_expectations(
    beliefs: np.ndarray,
    view: sp.spmatrix,
    p_detect: float,
    segments: Segments | None,
    belief_entropies: np.ndarray | None = None,
    only: np.ndarray | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`expected_entropy_after_sensing` in C, the same numbers; with
    ``belief_entropies``, :func:`information_gains` (those minus it); with ``only`` and
    ``out``, just the ``(B, M)`` pairs ``only`` into ``out``. The entropies' sums stay in
    numpy, so that their order is numpy's."""
    terms = kernels.entropy_terms(beliefs, _LN2)
    if segments is None:
        entropies, starts = terms.sum(axis=1)[None, :], _ONE_EPISODE
        gains_from = None if belief_entropies is None else belief_entropies[None, :]
    else:
        entropies, starts = segments.sums(terms).T, segments.starts
        gains_from = None if belief_entropies is None else belief_entropies.T
    log2_miss = math.log2(1.0 - p_detect) if p_detect < 1.0 else 0.0
    return kernels.expected_entropy(
        view, beliefs, terms, entropies, starts, p_detect, log2_miss, _LN2, gains_from, only, out
    )


def expected_entropy_after_sensing(
    beliefs: np.ndarray,
    fov_matrix: sp.spmatrix,
    p_detect: float = 1.0,
    segments: Segments | None = None,
) -> np.ndarray:
    """Expected belief entropy (bits) after one sensing from each node, per target.

    A detection leaves entropy 0; a miss (probability ``1 - p P``, with P the belief mass
    in view) leaves :func:`miss_update`'s posterior. In closed form, with ``e`` the
    entropy terms ``-b log2 b`` summed over the view and ``Z = 1 - p P``:
    ``E[H] = H - p e + Z log2 Z - (1 - p) P log2 (1 - p)``.

    Parameters
    ----------
    beliefs : numpy.ndarray
        ``(M, N)`` beliefs.
    fov_matrix : scipy.sparse.spmatrix
        ``(V, N)`` rows: the field of view from each candidate viewpoint.
    p_detect : float
        Detection probability.
    segments : Segments, optional
        B episodes' nodes end to end: the viewpoints are every node of the axis (V =
        N_total) and each sees its own episode's beliefs.

    Returns
    -------
    numpy.ndarray
        ``(V, M)`` expected entropies.
    """
    view = fov_matrix.astype(np.float64, copy=False)
    if _kernels_take(beliefs, view):
        return _kernel_expectations(beliefs, view, p_detect, segments)
    terms = special.entr(beliefs) / _LN2  # (M, N), -b log2 b
    mass = np.asarray(view @ beliefs.T)  # (V, M)
    in_view = np.asarray(view @ terms.T)
    z = np.clip(1.0 - p_detect * mass, 0.0, 1.0)
    if segments is None:
        entropies = terms.sum(axis=1)[None, :]
    else:
        entropies = segments.sums(terms).T[segments.owner]
    expected = entropies - p_detect * in_view - special.entr(z) / _LN2
    if p_detect < 1.0:
        expected -= (1.0 - p_detect) * mass * math.log2(1.0 - p_detect)
    return np.maximum(expected, 0.0)


def viewpoint_gains(
    fov_matrix: sp.spmatrix,
    search_entropy: np.ndarray | None = None,
    beliefs: np.ndarray | None = None,
    belief_entropies: np.ndarray | None = None,
    p_detect: float = 1.0,
    w_search: float = 1.0,
    w_track: float = 1.0,
    segments: Segments | None = None,
    information: np.ndarray | None = None,
) -> np.ndarray:
    """``(V,)`` expected entropy (bits) one sensing from each viewpoint would remove.

    Search: the search entropy in the viewpoint's field of view. Tracking: each given
    belief's expected information gain, its entropy minus
    :func:`expected_entropy_after_sensing`. The world's gains (the greedy planner, the
    ``view_gain`` channel) and the team greedy planner's gains on a hypothetical state
    both come from here.

    Parameters
    ----------
    fov_matrix : scipy.sparse.spmatrix
        ``(V, N)`` rows: the field of view from each viewpoint (float64 avoids a copy).
    search_entropy : numpy.ndarray, optional
        ``(N,)`` search map; ``None`` leaves out the search term.
    beliefs : numpy.ndarray, optional
        ``(M', N)`` beliefs of discovered targets; ``None`` or no rows leaves out the
        tracking term.
    belief_entropies : numpy.ndarray, optional
        ``(M',)`` their entropies (computed when not given).
    p_detect : float
        Detection probability.
    w_search, w_track : float
        Weights of the two terms (a zero weight leaves its term out).
    segments : Segments, optional
        B episodes' nodes end to end (the batched world): ``beliefs`` holds every target
        slot (an undiscovered one, all zeros, gains exactly 0) and ``belief_entropies``
        is ``(M', B)``.
    information : numpy.ndarray, optional
        ``(V, M')`` :func:`information_gains` of these beliefs, if the caller keeps them
        (the batched world, incrementally); computed here when not given.

    Returns
    -------
    numpy.ndarray
        ``(V,)`` weighted gains.
    """
    view = fov_matrix.astype(np.float64, copy=False)
    gain = np.zeros(view.shape[0])
    if search_entropy is not None and w_search:
        gain += w_search * (view @ search_entropy)
    if beliefs is not None and len(beliefs) and w_track:
        if information is None:
            information = information_gains(beliefs, view, p_detect, belief_entropies, segments)
        gain += w_track * row_sums(information)
    return gain


def _segmented_misses(
    beliefs: np.ndarray,
    known: np.ndarray,
    is_detected: np.ndarray,
    fov_nodes: np.ndarray,
    view_counts: np.ndarray,
    view_starts: np.ndarray,
    p_detect: float,
    segments: Segments,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """The misses of :func:`update_segmented_beliefs` in numpy (what
    :func:`~sb3_satgraph.world.kernels.miss_update` computes in C): the missed pairs'
    beliefs updated in place, and ``(missed, total, terms, terms_after)`` of every pair
    (``terms_after`` None where ``p_detect`` is 1)."""
    groups = np.minimum(view_starts, len(fov_nodes) - 1)
    in_view_beliefs = beliefs[:, fov_nodes]
    # Mass in view > 0 has the same truth whatever order the sum takes.
    in_view_mass = np.add.reduceat(in_view_beliefs, groups, axis=1)
    in_view_mass[:, view_counts == 0] = 0.0
    missed = known & ~is_detected & (in_view_mass > 0.0)
    if not missed.any():
        return missed, in_view_mass, in_view_mass, None
    view_missed = np.repeat(missed, view_counts, axis=1)
    after = in_view_beliefs * (1.0 - p_detect)
    beliefs[:, fov_nodes] = np.where(view_missed, after, in_view_beliefs)
    total = segments.sums(beliefs)
    # Beliefs that are not renormalised are divided by 1.0, which changes no bit.
    normaliser = np.where(missed & ~(total <= 0.0), total, 1.0)
    beliefs /= np.repeat(normaliser, segments.sizes, axis=1)
    terms = np.add.reduceat(special.entr(in_view_beliefs), groups, axis=1) / _LN2
    terms_after = None
    if p_detect < 1.0:
        terms_after = np.add.reduceat(special.entr(after), groups, axis=1) / _LN2
    return missed, total, terms, terms_after


#: numpy sums a row of fewer than 8 entries front to back (its pairwise summation starts
#: at 8 partial sums); a row sum column by column is then the same additions.
_FRONT_TO_BACK_COLUMNS = 8


def row_sums(values: np.ndarray) -> np.ndarray:
    """``values.sum(axis=1)`` of a 2-D float array, the same bits.

    numpy reduces a short row with one call of its inner loop per row; with fewer than
    :data:`_FRONT_TO_BACK_COLUMNS` columns (the target slots of an information-gain array)
    the same additions in the same order run as a few whole-column additions, several
    times faster on a batch's ``(N_total, M)`` gains. Wider arrays go to numpy."""
    if values.ndim != 2 or not 0 < values.shape[1] < _FRONT_TO_BACK_COLUMNS:
        return values.sum(axis=1)
    total = 0.0 + values[:, 0]  # numpy's sum starts at 0.0, which turns a -0.0 into 0.0
    for column in range(1, values.shape[1]):
        total += values[:, column]
    return total


def information_gains(
    beliefs: np.ndarray,
    fov_matrix: sp.spmatrix,
    p_detect: float = 1.0,
    belief_entropies: np.ndarray | None = None,
    segments: Segments | None = None,
    earlier: np.ndarray | None = None,
    stale: np.ndarray | None = None,
) -> np.ndarray:
    """``(V, M)`` expected entropy (bits) one sensing from each viewpoint removes from each
    belief: its entropy minus :func:`expected_entropy_after_sensing`. The tracking term of
    :func:`viewpoint_gains`, per belief, for callers that sum it their own way (the
    batched greedy planner, per future). ``segments``: as in :func:`viewpoint_gains`.

    ``earlier`` and ``stale`` (with ``segments``): an earlier result for the same fields
    of view, and the ``(B, M)`` (episode, belief) pairs whose belief has changed since;
    with the C kernels only those columns are computed again, into ``earlier`` (each
    column's numbers do not depend on the others, so the result is a fresh call's, bit for
    bit); without them everything is computed afresh."""
    if belief_entropies is None:
        belief_entropies = belief_entropy(beliefs, segments)
    view = fov_matrix.astype(np.float64, copy=False)
    if _kernels_take(beliefs, view):
        if earlier is not None and stale is not None and segments is not None:
            return _kernel_expectations(
                beliefs, view, p_detect, segments, belief_entropies, stale, earlier
            )
        return _kernel_expectations(beliefs, view, p_detect, segments, belief_entropies)
    expected = expected_entropy_after_sensing(beliefs, view, p_detect, segments)
    if segments is None:
        return belief_entropies[None, :] - expected
    return belief_entropies.T[segments.owner] - expected


def candidate_count(beliefs: np.ndarray, confidence: float = 0.95) -> np.ndarray:
    """Fewest nodes whose belief mass reaches ``confidence``, per row (MODEL.md 10)."""
    ordered = -np.sort(-beliefs, axis=-1)
    cumulative = np.cumsum(ordered, axis=-1)
    # A tolerance, so a one-hot belief summing to 1 - 1e-16 still counts one node.
    return (cumulative < confidence - 1e-12).sum(axis=-1) + 1
