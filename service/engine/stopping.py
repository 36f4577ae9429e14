"""When to stop: the paper's lambda criterion and the evaluation and cost budgets."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .problem import Problem
from .records import Candidate, Observation, StopDecision


def lambda_step(points: Sequence[Sequence[float]]) -> float | None:
    """``||x_t - x_{t-1}|| / N`` for the last two points (N = number of design variables).

    Returns None with fewer than two points.
    """
    if len(points) < 2:
        return None
    last, prev = np.asarray(points[-1], dtype=float), np.asarray(points[-2], dtype=float)
    return float(np.linalg.norm(last - prev) / last.size)


def counts(problem: Problem, items: Sequence[Observation | Candidate]) -> list[int]:
    """Number of items per fidelity index."""
    out = [0] * problem.n_fidelities
    for item in items:
        out[item.fidelity] += 1
    return out


def spent_cost(
    problem: Problem, observations: Sequence[Observation], pending: Sequence[Candidate]
) -> float:
    """Summed ``FidelityConfig.cost`` of finished and pending evaluations."""
    return float(sum(problem.fidelities[i.fidelity].cost for i in (*observations, *pending)))


def available_fidelities(
    problem: Problem, observations: Sequence[Observation], pending: Sequence[Candidate]
) -> list[int]:
    """Fidelities that may take one more evaluation now.

    A fidelity is available when fewer than ``max_in_flight`` of its evaluations are pending,
    fewer than ``max_evaluations`` exist (finished + pending) and one more fits in
    ``max_cost``.
    """
    done, running = counts(problem, observations), counts(problem, pending)
    spent = spent_cost(problem, observations, pending)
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


def should_stop(
    problem: Problem, observations: Sequence[Observation], pending: Sequence[Candidate]
) -> StopDecision:
    """The stop decision for a study.

    Converged when the last two finished highest-fidelity *acquisition* points (in creation
    order) satisfy ``||x_t - x_{t-1}|| / N < lambda`` (paper section 3.3). Stopped without
    convergence when the highest fidelity's evaluation budget or the cost budget is used up
    (pending evaluations count as used), or no fidelity has budget left.
    """
    top = problem.highest
    hf_points = [o.x for o in observations if o.fidelity == top and o.source == "acquisition"]
    step = lambda_step(hf_points)
    if step is not None and step < problem.tolerance_deg:
        return StopDecision(
            True,
            True,
            f"converged: the last two {problem.fidelities[top].name} acquisition points differ "
            f"by {step:.3g} deg per variable < lambda = {problem.tolerance_deg} deg",
        )
    done, running = counts(problem, observations), counts(problem, pending)
    fid = problem.fidelities[top]
    if fid.max_evaluations is not None and done[top] + running[top] >= fid.max_evaluations:
        return StopDecision(
            True, False, f"budget: {fid.name} reached max_evaluations = {fid.max_evaluations}"
        )
    if problem.max_cost is not None:
        spent = spent_cost(problem, observations, pending)
        cheapest = min(f.cost for f in problem.fidelities)
        if spent + cheapest > problem.max_cost * (1 + 1e-12):
            return StopDecision(
                True, False, f"budget: cost {spent:.6g} of max_cost = {problem.max_cost:.6g} used"
            )
    exhausted = all(
        f.max_evaluations is not None and done[m] + running[m] >= f.max_evaluations
        for m, f in enumerate(problem.fidelities)
    )
    if exhausted:
        return StopDecision(True, False, "budget: every fidelity reached its max_evaluations")
    return StopDecision(False, False, "running")
