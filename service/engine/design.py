"""Initial designs: a seeded Latin hypercube per fidelity, optionally nested.

Nesting picks each higher fidelity's points among the next-lower fidelity's points (greedy
maximin), so that NARGP sees the lower-fidelity output exactly where the higher one is known.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.stats import qmc

from .problem import Problem


def latin_hypercube(
    n: int, lower: Sequence[float], upper: Sequence[float], seed: int | Sequence[int]
) -> np.ndarray:
    """A seeded Latin-hypercube sample scaled to the box.

    Args:
        n: Number of points (>= 0).
        lower: Lower bounds, length ``d``.
        upper: Upper bounds, length ``d``.
        seed: Seed (or seed sequence) of the generator.

    Returns:
        ``(n, d)`` array of points inside the box.
    """
    lo = np.asarray(lower, dtype=float)
    hi = np.asarray(upper, dtype=float)
    if n <= 0:
        return np.empty((0, lo.size))
    sampler = qmc.LatinHypercube(d=lo.size, rng=np.random.default_rng(seed))
    return qmc.scale(sampler.random(n), lo, hi)


def maximin_subset(points: np.ndarray, k: int) -> np.ndarray:
    """Indices of ``k`` rows of ``points`` chosen greedily to keep them far apart.

    The first pick is the point nearest the centroid (so the choice does not hinge on an
    extreme corner); each further pick maximises its distance to the points already chosen.
    Ties go to the lowest index, so the result is deterministic.

    Args:
        points: ``(n, d)`` candidate points (use a common scale for all dimensions).
        k: Number to choose, ``0 <= k <= n``.

    Returns:
        ``(k,)`` integer indices into ``points``, in the order picked.
    """
    n = points.shape[0]
    if not 0 <= k <= n:
        raise ValueError(f"maximin_subset: expected 0 <= k <= {n}, got k={k}")
    if k == 0:
        return np.empty(0, dtype=int)
    first = int(np.argmin(np.linalg.norm(points - points.mean(axis=0), axis=1)))
    chosen = [first]
    min_dist = np.linalg.norm(points - points[first], axis=1)
    for _ in range(k - 1):
        nxt = int(np.argmax(min_dist))
        chosen.append(nxt)
        min_dist = np.minimum(min_dist, np.linalg.norm(points - points[nxt], axis=1))
    return np.asarray(chosen, dtype=int)


def initial_points(problem: Problem) -> list[np.ndarray]:
    """The initial design of every fidelity, lowest first.

    With ``problem.nested``, fidelity ``m + 1`` takes a maximin subset of fidelity ``m``'s
    points whenever it needs no more of them than fidelity ``m`` has; otherwise (or without
    nesting) it gets its own Latin hypercube, seeded by ``(problem.seed, m)``.

    Returns:
        One ``(n_m, d)`` array per fidelity [deg].
    """
    lo = np.asarray(problem.lower)
    span = np.asarray(problem.upper) - lo
    designs: list[np.ndarray] = []
    for m, fid in enumerate(problem.fidelities):
        n = fid.initial_points
        below = designs[-1] if designs else None
        if problem.nested and below is not None and 0 < n <= below.shape[0]:
            idx = maximin_subset((below - lo) / span, n)
            designs.append(below[idx].copy())
        else:
            designs.append(latin_hypercube(n, problem.lower, problem.upper, (problem.seed, m)))
    return designs
