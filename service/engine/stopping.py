"""When to stop: the paper's lambda criterion and the evaluation and cost budgets."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .problem import Problem
from .records import Candidate, Observation, StopDecision


def lambda_step(
    points: Sequence[Sequence[float]], mirror: Sequence[int] | None = None
) -> float | None:
    """``||x_t - x_{t-1}|| / N`` for the last two points (N = number of design variables).

    With a mirror symmetry (``mirror``, the engine's ``perm``: the mirror image of ``x`` is
    ``x'[perm[j]] = -x[j]``, and it gives what ``x`` gives), ``x_{t-1}`` and its mirror image
    are one point of the problem, and the step is the smaller of the two distances: a search
    whose acquisitions alternate between an optimum and its mirror image (+17.9 deg, then
    -17.9 deg for one yawed turbine) has converged, not moved by twice the angle.

    Returns None with fewer than two points.
    """
    if len(points) < 2:
        return None
    last, prev = np.asarray(points[-1], dtype=float), np.asarray(points[-2], dtype=float)
    step = float(np.linalg.norm(last - prev))
    if mirror is not None:
        image = np.empty_like(prev)
        image[list(mirror)] = -prev
        step = min(step, float(np.linalg.norm(last - image)))
    return step / last.size


def counts(problem: Problem, items: Sequence[Observation | Candidate]) -> list[int]:
    """Number of items per fidelity index."""
    out = [0] * problem.n_fidelities
    for item in items:
        out[item.fidelity] += 1
    return out


def spent_cost(
    problem: Problem,
    observations: Sequence[Observation],
    pending: Sequence[Candidate],
    failed: Sequence[Candidate] = (),
) -> float:
    """Summed ``FidelityConfig.cost`` of finished, pending and failed evaluations (a failed
    run was paid for)."""
    items = (*observations, *pending, *failed)
    return float(sum(problem.fidelities[i.fidelity].cost for i in items))


def available_fidelities(
    problem: Problem,
    observations: Sequence[Observation],
    pending: Sequence[Candidate],
    failed: Sequence[Candidate] = (),
) -> list[int]:
    """Fidelities that may take one more evaluation now.

    A fidelity is available when fewer than ``max_in_flight`` of its evaluations are pending,
    fewer than ``max_evaluations`` exist (finished + pending + failed) and one more fits in
    ``max_cost``.
    """
    done, running = counts(problem, [*observations, *failed]), counts(problem, pending)
    spent = spent_cost(problem, observations, pending, failed)
    out = []
    for m, fid in enumerate(problem.fidelities):
        if running[m] >= fid.max_in_flight:
            continue
        if fid.max_evaluations is not None and done[m] + running[m] >= fid.max_evaluations:
            continue
        if problem.max_cost is not None and spent + fid.cost > problem.max_cost * (1 + 1e-12):
            continue
        out.append(m)
    return out


#: A point meeting lambda counts only if it is within this fraction of the best
#: highest-fidelity value observed before it (plus twice the noise of their difference).
NEAR_BEST = 1e-3


def lambda_met_at(
    problem: Problem, observations: Sequence[Observation], mirror: Sequence[int] | None = None
) -> int | None:
    """Where the lambda criterion was first met: the index, among the highest-fidelity
    acquisition points in creation order, of the first point within lambda of the one before
    it (paper section 3.3) *and* within ``NEAR_BEST`` of the best highest-fidelity value
    observed up to it; None if it has not been met.

    Two close points below what the data already show is reachable are a stalled search,
    not convergence (see :func:`stalled_at`). ``mirror``: the problem's mirror symmetry
    (:func:`lambda_step`).
    """
    for t, (step, near) in enumerate(_lambda_steps(problem, observations, mirror)):
        if step < problem.tolerance_deg and near:
            return t + 1
    return None


def stalled_at(
    problem: Problem, observations: Sequence[Observation], mirror: Sequence[int] | None = None
) -> tuple[int, float] | None:
    """The last place two consecutive highest-fidelity acquisition points were within lambda
    although the later one was below the best value seen (not counted as convergence): its
    index and the shortfall (a fraction of the best); None if there is none."""
    out = None
    top = problem.highest
    best: Observation | None = None
    points = []
    for o in observations:
        if o.fidelity != top:
            continue
        if o.source == "acquisition":
            points.append(o)
            if len(points) > 1:
                step = lambda_step([points[-2].x, o.x], mirror)
                if (
                    step is not None
                    and step < problem.tolerance_deg
                    and not _near(problem, o, best)
                ):
                    assert best is not None  # a point that is not near has a best before it
                    out = (len(points) - 1, 1.0 - o.y / best.y if best.y else 0.0)
        if best is None or o.y > best.y:
            best = o
    return out


def _near(problem: Problem, o: Observation, best: Observation | None) -> bool:
    """Whether ``o`` is within ``NEAR_BEST`` of ``best`` plus twice the noise of their
    difference: the fidelity's noise, or, where the observations know theirs (an LES's
    paired standard error), the two combined, whichever is larger."""
    if best is None:
        return True
    noise = problem.fidelities[problem.highest].noise or 0.0
    known = math.hypot(o.noise or 0.0, best.noise or 0.0)
    return o.y >= best.y - NEAR_BEST * abs(best.y) - 2.0 * max(noise, known)


def _lambda_steps(
    problem: Problem, observations: Sequence[Observation], mirror: Sequence[int] | None = None
) -> list[tuple[float, bool]]:
    """For each highest-fidelity acquisition point after the first: its lambda step and
    whether it is near the best highest-fidelity value observed up to it."""
    top = problem.highest
    best: Observation | None = None
    prev: tuple[float, ...] | None = None
    out = []
    for o in observations:
        if o.fidelity != top:
            continue
        if best is None or o.y > best.y:
            best = o
        if o.source != "acquisition":
            continue
        if prev is not None:
            step = lambda_step([prev, o.x], mirror)
            out.append((float(step), _near(problem, o, best)))
        prev = o.x
    return out


def top_acquisition_points(
    problem: Problem, observations: Sequence[Observation]
) -> list[tuple[float, ...]]:
    """The finished highest-fidelity acquisition points, in creation order."""
    top = problem.highest
    return [o.x for o in observations if o.fidelity == top and o.source == "acquisition"]


def finishing(
    problem: Problem, observations: Sequence[Observation], mirror: Sequence[int] | None = None
) -> bool:
    """True once the lambda criterion has been met and the problem has a finishing phase:
    proposals are then highest-fidelity exploitation points (``Problem.finish_beta``)."""
    met = lambda_met_at(problem, observations, mirror)
    return problem.finish_evaluations > 0 and met is not None


def should_stop(
    problem: Problem,
    observations: Sequence[Observation],
    pending: Sequence[Candidate],
    failed: Sequence[Candidate] = (),
    mirror: Sequence[int] | None = None,
) -> StopDecision:
    """The stop decision for a study.

    Converged when the last two finished highest-fidelity *acquisition* points (in creation
    order) satisfy ``||x_t - x_{t-1}|| / N < lambda`` (paper section 3.3) and the later one
    is near the best highest-fidelity value observed so far (:func:`lambda_met_at`), or, with a
    finishing phase (``Problem.finish_evaluations > 0``), when that phase is over: after
    lambda was met, ``finish_evaluations`` more highest-fidelity acquisition points were
    created (pending ones count), or two consecutive ones (the first compared with the point
    that met lambda) differ by less than ``Problem.finish_tolerance``. Stopped without
    convergence when the highest fidelity's evaluation budget or the cost budget is used up
    (pending and failed evaluations count as used), or no fidelity has budget left. Failed
    evaluations are not points of the lambda criterion. ``mirror``: the problem's mirror
    symmetry, under which a point and its mirror image are one point (:func:`lambda_step`).
    """
    top = problem.highest
    name = problem.fidelities[top].name
    points = top_acquisition_points(problem, observations)
    met = lambda_met_at(problem, observations, mirror)
    if met is not None:
        lam = lambda_step(points[met - 1 : met + 1], mirror)
        if problem.finish_evaluations == 0:
            return StopDecision(
                True,
                True,
                f"converged: the last two {name} acquisition points differ by {lam:.3g} deg "
                f"per variable < lambda = {problem.tolerance_deg} deg",
            )
        finish = points[met + 1 :]
        step = lambda_step(points[-2:], mirror) if finish else None
        if step is not None and step < problem.finish_tolerance:
            return StopDecision(
                True,
                True,
                f"converged: lambda met ({lam:.3g} deg per variable < {problem.tolerance_deg}), "
                f"then {len(finish)} finishing point(s), the last two {step:.3g} deg per "
                f"variable apart < {problem.finish_tolerance} deg",
            )
        in_flight = sum(1 for c in pending if c.fidelity == top and c.source == "acquisition")
        if len(finish) + in_flight >= problem.finish_evaluations:
            return StopDecision(
                True,
                True,
                f"converged: lambda met ({lam:.3g} deg per variable < {problem.tolerance_deg}), "
                f"then the {problem.finish_evaluations} finishing evaluations",
            )
    decision = budget_decision(
        problem, observations, pending, converged=met is not None, failed=failed
    )
    stalled = stalled_at(problem, observations, mirror) if met is None else None
    if decision.stop and stalled is not None:
        t, short = stalled
        return StopDecision(
            decision.stop,
            False,
            f"{decision.reason}; not converged: {name} acquisition points {t - 1} and {t} were "
            f"within lambda but {100 * short:.3g} % below the best {name} value observed, "
            "so that was not counted as convergence",
        )
    return decision


def budget_decision(
    problem: Problem,
    observations: Sequence[Observation],
    pending: Sequence[Candidate],
    *,
    converged: bool,
    failed: Sequence[Candidate] = (),
) -> StopDecision:
    """Stop when a budget is used up (pending and failed evaluations count as used): the
    highest fidelity's ``max_evaluations``, ``max_cost``, or every fidelity's
    ``max_evaluations``.

    ``converged`` is what a stop then reports as convergence (the strategy's own criterion).
    """
    top = problem.highest
    done, running = counts(problem, [*observations, *failed]), counts(problem, pending)
    fid = problem.fidelities[top]
    if fid.max_evaluations is not None and done[top] + running[top] >= fid.max_evaluations:
        return StopDecision(
            True,
            converged,
            f"budget: {fid.name} reached max_evaluations = {fid.max_evaluations}",
        )
    if problem.max_cost is not None:
        spent = spent_cost(problem, observations, pending, failed)
        cheapest = min(f.cost for f in problem.fidelities)
        if spent + cheapest > problem.max_cost * (1 + 1e-12):
            return StopDecision(
                True,
                converged,
                f"budget: cost {spent:.6g} of max_cost = {problem.max_cost:.6g} used",
            )
    exhausted = all(
        f.max_evaluations is not None and done[m] + running[m] >= f.max_evaluations
        for m, f in enumerate(problem.fidelities)
    )
    if exhausted:
        return StopDecision(True, converged, "budget: every fidelity reached its max_evaluations")
    return StopDecision(False, False, "running")
