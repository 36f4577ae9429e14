"""Wake sweep: a coordinate search over the yaws that uses each turbine's own power.

Why it scales: a change of one turbine's yaw changes the power of that turbine and of the
turbines in its wake cone only (``geometry.downstream_sets``). Turbines whose cones do not
overlap can therefore be varied in the same evaluation, and the change each one causes is read
off the per-turbine powers of its own cone. On a grid farm with the wind along the rows, all
the turbines of one column are varied together, so a pass costs as many evaluations as a row
(not the farm) would.

The search itself follows Serial-Refine (Fleming et al., FLORIS): pass ``p`` tries
``sweep_passes[p]`` yaws per turbine, upstream waves first, each turbine taking the yaw that
maximises the summed power of its closed cone; each later pass tries a finer grid spanning
one step of the previous grid around the chosen yaw; later rounds refine the last answer
until a round gains less than ``sweep_tolerance``. With several fidelities the sweep runs at
the lowest first; each next fidelity evaluates the lower one's answer and, if the two agree on
its gain, only refines it; if they do not (a low fidelity that misses secondary steering), it
sweeps from zero yaw as if alone. A misleading low fidelity so costs one evaluation of the
higher one, and a faithful one saves most of its sweep.

Everything is replayed from the observations on each call (no hidden state): a point that is
needed and already observed at that fidelity is reused; the missing ones are proposed; once a
step's points are all in, the choices are made and the next step's points follow.

The sweep compares raw powers: it ignores ``Observation.noise`` (an LES run's standard error)
and takes each observed power as it is, with no surrogate to smooth it; with noisy data a
choice between two yaws whose powers differ by less than their errors is a coin toss.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from . import stopping
from .design import initial_points
from .geometry import downstream_sets, sweep_waves
from .records import Candidate, Observation, StopDecision
from .strategies import register_strategy

if TYPE_CHECKING:  # pragma: no cover
    from .problem import Problem
    from .suggest import Engine

_KEY_DECIMALS = 6  # yaws equal to 1e-6 deg are the same point


def _key(x: Sequence[float] | np.ndarray) -> tuple[float, ...]:
    return tuple(np.round(np.asarray(x, dtype=float), _KEY_DECIMALS).tolist())


class _Need(Exception):
    """Raised inside the replay when a step lacks observations: these points come next."""

    def __init__(self, points: list[np.ndarray]) -> None:
        super().__init__(f"{len(points)} point(s) missing")
        self.points = points


class _Cut(Exception):
    """Raised inside the replay when a lower fidelity's budget ends its sweep early."""


@dataclass
class _Replay:
    """Where the sweep stands after replaying the observations.

    ``needed`` are the points of the current step at ``level`` (empty when the sweep is done);
    ``x`` is the incumbent (at the end: the sweep's answer). ``gains`` are the relative
    farm-power gains of the rounds finished at the highest fidelity.
    """

    level: int
    x: np.ndarray
    needed: list[np.ndarray] = field(default_factory=list)
    done: bool = False
    gains: list[float] = field(default_factory=list)
    last_pass_max_move: float = 0.0
    levels_cut: list[int] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


class WakeSweep:
    """The wake-sweep strategy (see the module docstring) for one engine's problem."""

    def __init__(self, engine: Engine) -> None:
        problem = engine.problem
        if problem.layout is None:
            raise ValueError(
                "Problem.strategy = 'wake_sweep' needs Problem.layout (every turbine's (x, y) "
                "[m]) and Problem.controlled; set them or use strategy 'gp'"
            )
        self.problem = problem
        self.controlled = list(problem.controlled_turbines)
        self.downstream = downstream_sets(
            problem.layout, problem.wind_direction, problem.rotor_diameter, problem.wake_cone
        )
        self.waves = sweep_waves(
            self.controlled, problem.layout, self.downstream, problem.wind_direction
        )
        # the turbines whose summed power judges each design variable's yaw
        self.judged = [
            np.array(sorted({t, *self.downstream[t]}), dtype=int) for t in self.controlled
        ]
        self.lower = np.asarray(problem.lower, dtype=float)
        self.upper = np.asarray(problem.upper, dtype=float)
        self.start = np.clip(np.zeros(problem.dim), self.lower, self.upper)

    # -- design ------------------------------------------------------------------------------
    def initial_design(self) -> list[Candidate]:
        """Any Latin-hypercube points the fidelities ask for, then the zero-yaw baseline at the
        highest fidelity (the sweep's starting point; always part of the design)."""
        out = [
            Candidate(x=tuple(float(v) for v in row), fidelity=m, source="initial")
            for m, pts in enumerate(initial_points(self.problem))
            for row in pts
        ]
        out.append(
            Candidate(
                x=tuple(float(v) for v in self.start),
                fidelity=self.problem.highest,
                source="baseline",
            )
        )
        return out

    # -- replay ------------------------------------------------------------------------------
    def _replay(
        self,
        observations: Sequence[Observation],
        pending: Sequence[Candidate],
        failed: Sequence[Candidate] = (),
    ) -> _Replay:
        p = self.problem
        found: list[dict[tuple[float, ...], Observation]] = [{} for _ in p.fidelities]
        for o in observations:
            found[o.fidelity].setdefault(_key(o.x), o)
        lost: list[set[tuple[float, ...]]] = [set() for _ in p.fidelities]
        for c in failed:
            lost[c.fidelity].add(_key(c.x))
        used = stopping.counts(p, [*observations, *failed])
        running = stopping.counts(p, pending)
        x = self.start.copy()
        cut: list[int] = []
        notes: list[str] = []
        below: _Lookup | None = None
        for level, fid in enumerate(p.fidelities):
            spent = fid.max_evaluations is not None and (
                used[level] + running[level] >= fid.max_evaluations
            )
            seen = _Lookup(
                found[level],
                len(p.layout),
                cut_short=spent and level < p.highest,
                failed=lost[level],
            )
            try:
                refine = False
                if below is not None:
                    x, refine, note = self._start_from_below(x, below, seen, level)
                    notes.append(note)
                x, gains, moved = self._sweep_level(x, seen, refine)
            except _Need as need:
                return _Replay(level=level, x=x, needed=need.points, notes=notes)
            except _Cut:
                cut.append(level)
                x = seen.best_x if seen.best_x is not None else x
                below = seen
                continue
            below = seen
            if level == p.highest:
                return _Replay(
                    level=level,
                    x=x,
                    done=True,
                    gains=gains,
                    last_pass_max_move=moved,
                    levels_cut=cut,
                    notes=notes,
                )
        raise AssertionError("unreachable: the highest level returns")  # pragma: no cover

    def _start_from_below(
        self, answer: np.ndarray, below: _Lookup, seen: _Lookup, level: int
    ) -> tuple[np.ndarray, bool, str]:
        """Where the sweep at ``level`` starts, judged from the data: the lower fidelity's
        answer, refined only, if the two fidelities agree on its gain (this one keeps at
        least ``sweep_trust`` of what the lower one promised, and the lower one saw at least
        ``sweep_seen`` of what this one finds: else it missed the mechanism, as Gauss misses
        secondary steering); otherwise zero yaw and the whole range, as with no lower
        fidelity. Raises ``_Need`` until this fidelity has both points."""
        p = self.problem
        zero_here, answer_here = seen.get([self.start, answer]).sum(axis=1)
        zero_below, answer_below = below.get([self.start, answer]).sum(axis=1)
        promised = answer_below / zero_below - 1.0
        kept = answer_here / zero_here - 1.0
        names = p.fidelities[level - 1].name, p.fidelities[level].name
        words = (
            f"{names[0]}'s answer gave {100 * kept:+.3g} % at {names[1]} against "
            f"{100 * promised:+.3g} % at {names[0]}"
        )
        if promised > 0 and p.sweep_trust * promised <= kept <= promised / p.sweep_seen:
            return answer.copy(), True, f"{words}: {names[1]} refined it"
        return self.start.copy(), False, f"{words}: {names[1]} swept from zero yaw"

    def _sweep_level(
        self, start: np.ndarray, seen: _Lookup, refine: bool = False
    ) -> tuple[np.ndarray, list[float], float]:
        """Replay the rounds at one fidelity from ``start``; raises ``_Need`` / ``_Cut``.

        ``refine``: the first round too only refines (within one first-pass step of
        ``start``). Returns the answer, each round's relative gain in farm power, and the
        largest yaw move of the last pass [deg].
        """
        p = self.problem
        x = start.copy()
        before = seen.farm(x)
        gains: list[float] = []
        moved = 0.0
        coarse = (self.upper - self.lower) / (p.sweep_passes[0] - 1)
        for round_index in range(p.sweep_rounds):
            # the first round tries the whole range; later ones refine within one coarse step
            full = round_index == 0 and not refine
            if full:
                lo, hi, passes = self.lower.copy(), self.upper.copy(), p.sweep_passes
            else:
                lo = np.clip(x - coarse, self.lower, self.upper)
                hi = np.clip(x + coarse, self.lower, self.upper)
                passes = p.sweep_passes[1:] or p.sweep_passes
            for pass_index, points in enumerate(passes):
                moved = 0.0
                for wave in self.waves:
                    # the first pass of a full round spans the range; later grids add a
                    # centre point (the current yaw)
                    n = points if full and pass_index == 0 else points + 1
                    grid = np.linspace(lo[wave], hi[wave], n, axis=1)
                    trials = np.repeat(x[None, :], n + 1, axis=0)
                    trials[1:, wave] = grid.T  # row 0: the incumbent itself
                    step_points = list({_key(t): t for t in trials}.values())
                    powers = seen.get(step_points)
                    for var in wave:
                        score = powers[:, self.judged[var]].sum(axis=1)
                        if np.isnan(score).all():  # every trial failed: keep the yaw
                            continue
                        score = np.where(np.isnan(score), -np.inf, score)  # a failed trial
                        best = step_points[int(np.argmax(score))][var]  # first wins ties
                        moved = max(moved, abs(best - x[var]))
                        x[var] = best
                    half = 0.5 * (grid[:, 1] - grid[:, 0])
                    lo[wave] = np.clip(x[wave] - half, self.lower[wave], self.upper[wave])
                    hi[wave] = np.clip(x[wave] + half, self.lower[wave], self.upper[wave])
            after = seen.farm(x)  # the round's answer, evaluated (NaN if that failed)
            gains.append(after / before - 1.0 if math.isfinite(after / before) else 0.0)
            if seen.best_x is not None and (seen.best_y > after or math.isnan(after)):
                x = seen.best_x.copy()  # interactions the cones miss (or the answer failed)
            before = after if math.isnan(before) else max(before, after)  # NaN: keeps before
            if gains[-1] < p.sweep_tolerance:
                break
        return x, gains, moved

    # -- proposals and stopping --------------------------------------------------------------
    def suggest(
        self,
        observations: Sequence[Observation],
        pending: Sequence[Candidate],
        k: int,
        failed: Sequence[Candidate] = (),
    ) -> list[Candidate]:
        """The current step's points not yet observed, pending or failed, up to ``k`` and the
        level's room (``max_in_flight``, ``max_evaluations``, ``max_cost``). A failed trial
        point drops out of its pass (it cannot win it)."""
        state = self._replay(observations, pending, failed)
        if state.done or k < 1:
            return []
        in_flight = {_key(c.x) for c in pending if c.fidelity == state.level}
        todo = [t for t in state.needed if _key(t) not in in_flight]
        room = _room(self.problem, state.level, observations, pending, failed)
        return [
            Candidate(x=tuple(float(v) for v in t), fidelity=state.level, source="acquisition")
            for t in todo[: min(k, room)]
        ]

    def should_stop(
        self,
        observations: Sequence[Observation],
        pending: Sequence[Candidate],
        failed: Sequence[Candidate] = (),
    ) -> StopDecision:
        """Converged once every pass at every fidelity is done and its answer evaluated;
        otherwise the budgets decide (as for the GP strategy)."""
        state = self._replay(observations, pending, failed)
        if state.done:
            p = self.problem
            cut = (
                f"; {', '.join(p.fidelities[m].name for m in state.levels_cut)} stopped early "
                "by its budget"
                if state.levels_cut
                else ""
            )
            gains = ", ".join(f"{100 * g:+.3g} %" for g in state.gains)
            why = (
                f"the last round gained {100 * state.gains[-1]:.3g} % < "
                f"{100 * p.sweep_tolerance:.3g} %"
                if state.gains[-1] < p.sweep_tolerance
                else f"all {p.sweep_rounds} rounds done"
            )
            return StopDecision(
                True,
                True,
                f"converged: wake sweep over {len(self.waves)} waves at "
                f"{p.fidelities[p.highest].name}, {len(state.gains)} round(s) of "
                f"{len(p.sweep_passes)} passes (farm power {gains}); {why}; the last pass moved "
                f"no yaw more than {state.last_pass_max_move:.3g} deg{cut}"
                + "".join(f"; {note}" for note in state.notes),
            )
        decision = stopping.budget_decision(
            self.problem, observations, pending, converged=False, failed=failed
        )
        if decision.stop and state.notes:
            notes = "".join(f"; {note}" for note in state.notes)
            return StopDecision(True, False, decision.reason + notes)
        return decision


class _Lookup:
    """Per-turbine powers of the observed points of one fidelity, and the best one so far."""

    def __init__(
        self,
        found: dict[tuple[float, ...], Observation],
        n_turbines: int,
        cut_short: bool,
        failed: set[tuple[float, ...]] | None = None,
    ) -> None:
        self.found = found
        self.failed = failed or set()
        self.n_turbines = n_turbines
        self.cut_short = cut_short
        self.best_x: np.ndarray | None = None
        self.best_y = -np.inf

    def get(self, points: list[np.ndarray]) -> np.ndarray:
        """``(len(points), n_turbines)`` powers [W] (NaN rows for failed points); ``_Need`` /
        ``_Cut`` if some are missing."""
        missing = [t for t in points if _key(t) not in self.found and _key(t) not in self.failed]
        if missing:
            raise _Cut() if self.cut_short else _Need(missing)
        rows = []
        for t in points:
            obs = self.found.get(_key(t))
            if obs is None:
                rows.append(np.full(self.n_turbines, np.nan))
                continue
            if obs.y > self.best_y:
                self.best_y, self.best_x = obs.y, np.asarray(obs.x, dtype=float)
            rows.append(_turbine_powers(obs, self.n_turbines))
        return np.array(rows)

    def farm(self, x: np.ndarray) -> float:
        """The farm power at ``x`` [W], NaN if its evaluation failed."""
        return float(self.get([x])[0].sum())


def _turbine_powers(obs: Observation, n_turbines: int) -> np.ndarray:
    if obs.turbine_powers is None or len(obs.turbine_powers) != n_turbines:
        got = "none" if obs.turbine_powers is None else f"{len(obs.turbine_powers)}"
        raise ValueError(
            f"wake sweep: the observation at fidelity {obs.fidelity}, x = {list(obs.x)[:4]}..., "
            f"has {got} turbine powers; expected {n_turbines} (Observation.turbine_powers, one "
            "per turbine of Problem.layout)"
        )
    return np.asarray(obs.turbine_powers, dtype=float)


def _room(
    problem: Problem,
    level: int,
    observations: Sequence[Observation],
    pending: Sequence[Candidate],
    failed: Sequence[Candidate] = (),
) -> int:
    """How many more evaluations of ``level`` may be started now."""
    fid = problem.fidelities[level]
    done = stopping.counts(problem, [*observations, *failed])[level]
    running = stopping.counts(problem, pending)[level]
    room = fid.max_in_flight - running
    if fid.max_evaluations is not None:
        room = min(room, fid.max_evaluations - done - running)
    if problem.max_cost is not None:
        spent = stopping.spent_cost(problem, observations, pending, failed)
        room = min(room, int((problem.max_cost * (1 + 1e-12) - spent) // fid.cost))
    return max(room, 0)


register_strategy("wake_sweep")(WakeSweep)
