"""Trajectory Preference Domination (TPD): which of two whole trajectories is better.

A trajectory is judged by its vector of undiscounted per-objective returns. One trajectory dominates
another when it earns more of the primary objective, or, failing that, when it Pareto-dominates it
(no objective worse, at least one better); a pair that neither dominates carries no preference.
The same order, refined by Pareto fronts and recency, ranks the trajectory buffer.

`label_pairs(..., comparison="primary")` is the ablation without the Pareto tie-break: only the
primary return decides, and equal primary returns carry no preference. `tie_break="above-worst"`
keeps the Pareto tie-break only above the lowest primary return among the pairs labelled: two
failures are never ordered by their helper returns, so a trajectory that farmed a helper without
reaching the primary is not preferred to one that did not.
"""

from __future__ import annotations

import typing
from typing import Literal

import numpy as np

Comparison = Literal["tpd", "primary"]
COMPARISONS: tuple[str, ...] = typing.get_args(Comparison)
TieBreak = Literal["everywhere", "above-worst"]
TIE_BREAKS: tuple[str, ...] = typing.get_args(TieBreak)


def dominates(e1: np.ndarray, e2: np.ndarray, primary: int = 0) -> bool:
    """True when the trajectory with returns `e1` dominates the one with returns `e2` under TPD."""
    e1 = np.asarray(e1)
    e2 = np.asarray(e2)
    if e1.shape != e2.shape or e1.ndim != 1:
        raise ValueError(f"expected two 1-D return vectors of the same length, got {e1.shape} and {e2.shape}")
    if e1[primary] > e2[primary]:
        return True
    return bool(np.all(e1 >= e2) and np.any(e1 > e2))


def label_pairs(
    ea: np.ndarray,
    eb: np.ndarray,
    primary: int = 0,
    comparison: Comparison = "tpd",
    tie_break: TieBreak = "everywhere",
) -> np.ndarray:
    """Preference labels of P pairs of return vectors, each of shape (P, n).

    1.0 where a dominates b, 0.0 where b dominates a, NaN where neither does. `comparison="tpd"`
    is TPD; `"primary"` compares the primary returns alone, so a primary tie is always NaN.
    `tie_break="above-worst"` makes a TPD tie at the lowest primary return of all 2P vectors NaN.
    """
    ea = np.asarray(ea)
    eb = np.asarray(eb)
    if ea.shape != eb.shape or ea.ndim != 2:
        raise ValueError(f"expected two (P, n) arrays of the same shape, got {ea.shape} and {eb.shape}")
    if comparison not in COMPARISONS:
        raise ValueError(f"comparison must be one of {', '.join(COMPARISONS)}, got {comparison!r}")
    if tie_break not in TIE_BREAKS:
        raise ValueError(f"tie_break must be one of {', '.join(TIE_BREAKS)}, got {tie_break!r}")
    labels = np.full(ea.shape[0], np.nan, dtype=np.float64)
    if comparison == "primary":
        labels[eb[:, primary] > ea[:, primary]] = 0.0
        labels[ea[:, primary] > eb[:, primary]] = 1.0
        return labels
    # The two cases cannot both hold: a higher primary for one side rules out Pareto for the other.
    labels[_dominates_rows(eb, ea, primary)] = 0.0
    labels[_dominates_rows(ea, eb, primary)] = 1.0
    if tie_break == "above-worst" and len(ea):
        worst = min(ea[:, primary].min(), eb[:, primary].min())
        labels[(ea[:, primary] == worst) & (eb[:, primary] == worst)] = np.nan
    return labels


def _dominates_rows(ea: np.ndarray, eb: np.ndarray, primary: int) -> np.ndarray:
    pareto = np.all(ea >= eb, axis=1) & np.any(ea > eb, axis=1)
    return (ea[:, primary] > eb[:, primary]) | pareto


def nondominated_fronts(points: np.ndarray) -> np.ndarray:
    """Pareto front index of every row of `points` (N, d), maximising; front 0 is non-dominated."""
    points = np.asarray(points)
    if points.ndim != 2:
        raise ValueError(f"expected an (N, d) array, got shape {points.shape}")
    return _peel_fronts(_pareto_matrix(points))


def rank(evaluations: np.ndarray, ages: np.ndarray | None = None, primary: int = 0) -> np.ndarray:
    """Indices of the trajectories best first.

    Order: primary return descending; among equal primary returns, the Pareto front on the other
    objectives (computed within that tie group, front 0 first); then newest first by `ages`
    (an insertion counter; by default a higher index is newer).
    """
    evaluations = np.asarray(evaluations)
    if evaluations.ndim != 2:
        raise ValueError(f"expected an (N, n) array of returns, got shape {evaluations.shape}")
    count = evaluations.shape[0]
    ages = np.arange(count) if ages is None else np.asarray(ages)
    if ages.shape != (count,):
        raise ValueError(f"expected {count} ages, got shape {ages.shape}")
    main = evaluations[:, primary]
    others = np.delete(evaluations, primary, axis=1)
    # Restricting dominance to equal-primary pairs makes one global peel equal to a peel per tie group.
    same_primary = main[:, None] == main[None, :]
    fronts = _peel_fronts(_pareto_matrix(others) & same_primary)
    # lexsort sorts by the last key first; negation turns ascending into descending.
    return np.lexsort((-ages, fronts, -main))


def best(evaluations: np.ndarray, k: int, ages: np.ndarray | None = None, primary: int = 0) -> np.ndarray:
    """(N,) bool: the trajectories among the first `k` of `rank`, without ranking all of them.

    The order is lexicographic with the primary return first and Pareto fronts computed within a
    tie group, so every trajectory above the k-th one's primary return is in, every one below is
    out, and only that return's own tie group needs its fronts peeled (a small part of a full buffer,
    whose peel costs O(N^2) per front).
    """
    evaluations = np.asarray(evaluations)
    count = evaluations.shape[0]
    if k >= count or k <= 0:
        return np.full(count, k > 0)
    main = evaluations[:, primary]
    threshold = -np.partition(-main, k - 1)[k - 1]  # the k-th largest primary return
    chosen = main > threshold
    ties = np.flatnonzero(main == threshold)
    wanted = k - int(chosen.sum())
    ages = np.arange(count) if ages is None else np.asarray(ages)
    # `rank` within one tie group, its fronts peeled only as deep as the places left need.
    fronts = _peel_fronts(_pareto_matrix(np.delete(evaluations[ties], primary, axis=1)), wanted)
    chosen[ties[np.lexsort((-ages[ties], fronts))[:wanted]]] = True
    return chosen


def _pareto_matrix(points: np.ndarray) -> np.ndarray:
    """dominance[i, j] is True when row i Pareto-dominates row j (maximisation)."""
    count = points.shape[0]
    no_worse = np.ones((count, count), dtype=bool)
    better = np.zeros((count, count), dtype=bool)
    # One (N, N) comparison per objective never builds the (N, N, d) temporaries of broadcasting.
    for column in points.T:
        no_worse &= column[:, None] >= column[None, :]
        better |= column[:, None] > column[None, :]
    return no_worse & better


def _peel_fronts(dominance: np.ndarray, enough: int | None = None) -> np.ndarray:
    """Front index of each node of a dominance relation, by repeatedly removing undominated nodes.

    With `enough`, peeling stops once the fronts found hold at least that many nodes, and the rest
    get front `count` (behind every real front): all a caller wanting the best `enough` needs.
    """
    count = dominance.shape[0]
    fronts = np.full(count, count, dtype=np.int64)
    dominators = np.count_nonzero(dominance, axis=0)
    remaining = np.ones(count, dtype=bool)
    left = count if enough is None else min(enough, count)
    front = 0
    while left > 0:
        current = remaining & (dominators == 0)
        fronts[current] = front
        remaining &= ~current
        left -= int(np.count_nonzero(current))
        if left > 0:
            dominators -= np.count_nonzero(dominance[current], axis=0)
        front += 1
    return fronts
