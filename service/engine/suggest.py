"""The BO engine: initial design, proposals with pending points, stopping, best point.

One ``Engine`` serves single-fidelity BO (a GP with UCB) and multi-fidelity BO (NARGP with
MFUCB), the ``"gp"`` strategy, and delegates to the strategy ``Problem.strategy`` names
(``strategies.py``; the farm-scale ``"wake_sweep"`` is in ``sweep.py``). It is pure and deterministic: the proposals depend only on the problem, the
observations (in creation order), the pending candidates and the warm-start state.
Warm starts (``state_dict``) only change where the hyperparameter fit starts.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from . import stopping
from ._threads import single_threaded
from .acquisition import MFUCB, UCB
from .design import initial_points
from .gp import GP, check_mirror
from .nargp import NARGP
from .optimize import maximize
from .problem import Problem
from .records import Candidate, Observation, StopDecision
from .strategies import make_strategy, register_strategy

__all__ = ["Candidate", "Engine", "Observation", "StopDecision"]

STATE_VERSION = 1
_DUPLICATE_TOL = 1e-3  # two points closer than this (unit-cube distance) count as the same


@dataclass
class _Data:
    """The surrogate's training data per fidelity level: ``xs[m]`` (``n_m x d`` [deg]),
    ``ys[m]`` (``n_m`` [W]) and ``noise[m]``, the points' known noise standard deviations
    (``n_m`` [W], 0 where none is known), or None where no point of the level has one (the
    surrogate then adds nothing: FLORIS data keep their numbers exactly)."""

    xs: list[np.ndarray]
    ys: list[np.ndarray]
    noise: list[np.ndarray | None]

    def copy(self) -> _Data:
        return _Data(
            [x.copy() for x in self.xs],
            [y.copy() for y in self.ys],
            [s.copy() if s is not None else None for s in self.noise],
        )

    def add(self, level: int, x: np.ndarray, y: np.ndarray) -> None:
        """Append points observed without noise (fantasies: they are the model's own mean)."""
        self.xs[level] = np.concatenate([self.xs[level], x], axis=0)
        self.ys[level] = np.concatenate([self.ys[level], y])
        if self.noise[level] is not None:
            self.noise[level] = np.concatenate([self.noise[level], np.zeros(y.shape[0])])

    def model_args(self, single: bool) -> tuple[Any, Any, Any]:
        """``(X, y, known_noise)`` as ``GP`` (``single``) or ``NARGP`` takes them."""
        if single:
            return self.xs[0], self.ys[0], self.noise[0]
        return self.xs, self.ys, self.noise


class Engine:
    """Bayesian-optimisation engine for one study (maximisation).

    Args:
        problem: The study's problem.
        restarts: Random restarts of a full hyperparameter fit.
        refit_growth: A full multi-start fit happens on the first fit and whenever the number
            of observations ``n`` crosses a power of this factor (every ~20 % more data by
            default: often early, rarely late); otherwise the fit is warm-started from the
            previous hyperparameters alone (fast: a few L-BFGS-B iterations). The rule
            depends on ``n`` only, so it keeps the engine deterministic. The highest level
            of a multi-fidelity surrogate is always fitted in full: its few points are what
            the recommendation and the costly proposals rest on, its fit is cheap, and a
            chain of warm starts can hold it in a basin its data have left
            (bench/mf_vs_sf.py --cases row2_5d, realisation 0: a warm-started fit 1.1 nats
            less likely than a fresh one put the LES mean's peak at -30 deg instead of
            -16 deg, and the study spent three LES runs at +-30 deg).
        quadrature: Gauss-Hermite nodes of NARGP.
        n_raw: Sobol points scored before the acquisition's multi-start L-BFGS-B.
        n_starts: Sobol starts of that L-BFGS-B (plus the three best observed points).
        mirror: A mirror symmetry of every fidelity's evaluations (``perm``: the yaw set
            ``x'[perm[j]] = -x[j]`` gives what ``x`` gives; ``service.loop.study_mirror``):
            the surrogate's kernels are then :class:`~service.engine.gp.MirrorKernel`, so
            every evaluation informs its mirror image too. None: no symmetry.
    """

    def __init__(
        self,
        problem: Problem,
        *,
        restarts: int = 2,
        refit_growth: float = 1.2,
        quadrature: int = 20,
        n_raw: int = 512,
        n_starts: int = 6,
        mirror: Sequence[int] | None = None,
    ) -> None:
        self.problem = problem
        self.mirror = check_mirror(mirror, (problem.lower, problem.upper), "Engine")
        self.restarts = restarts
        if refit_growth <= 1.0:
            raise ValueError(f"Engine: refit_growth must be > 1, got {refit_growth}")
        self.refit_growth = refit_growth
        self.quadrature = quadrature
        self.n_raw = n_raw
        self.n_starts = n_starts
        self._model_state: dict[str, Any] | None = None
        self._data_key: str | None = None  # the observations _model_state was fitted to
        self._model: GP | NARGP | None = None
        self._lower = np.asarray(problem.lower)
        self._span = np.asarray(problem.upper) - self._lower
        self._strategy = make_strategy(self)

    @property
    def strategy(self) -> str:
        """The registered name of the strategy in use (``"auto"`` resolved)."""
        from .strategies import resolve_strategy

        return resolve_strategy(self.problem)

    # -- designs and records -----------------------------------------------------------------
    def initial_design(self) -> list[Candidate]:
        """The strategy's initial design. ``"gp"``: a Latin hypercube per fidelity (seeded,
        optionally nested), lowest first, then the zero-yaw baseline at the highest fidelity
        (when 0 lies inside the bounds)."""
        return self._strategy.initial_design()

    def _lhs_design(self) -> list[Candidate]:
        out = [
            Candidate(x=tuple(float(v) for v in row), fidelity=m, source="initial")
            for m, pts in enumerate(initial_points(self.problem))
            for row in pts
        ]
        if all(
            lo <= 0.0 <= hi for lo, hi in zip(self.problem.lower, self.problem.upper, strict=True)
        ):
            zero = (0.0,) * self.problem.dim
            out.append(Candidate(x=zero, fidelity=self.problem.highest, source="baseline"))
        return out

    def _check(self, items: Sequence[Observation | Candidate], where: str) -> None:
        for i, item in enumerate(items):
            if not 0 <= item.fidelity < self.problem.n_fidelities:
                raise ValueError(
                    f"{where}[{i}].fidelity = {item.fidelity}: expected 0..{self.problem.highest}"
                )
            self.problem.check_point(item.x, f"{where}[{i}].x")

    def _rng(self, n_obs: int, n_pending: int, purpose: int) -> np.random.Generator:
        return np.random.default_rng([self.problem.seed, n_obs, n_pending, purpose])

    def _datasets(self, observations: Sequence[Observation]) -> _Data:
        d, levels = self.problem.dim, self.problem.n_fidelities
        by_level = [[o for o in observations if o.fidelity == m] for m in range(levels)]
        return _Data(
            xs=[np.array([o.x for o in obs]).reshape(-1, d) for obs in by_level],
            ys=[np.array([o.y for o in obs], dtype=float) for obs in by_level],
            noise=[
                np.array([o.noise or 0.0 for o in obs], dtype=float)
                if any(o.noise is not None for o in obs)
                else None
                for obs in by_level
            ],
        )

    # -- surrogate ---------------------------------------------------------------------------
    def _new_model(self) -> GP | NARGP:
        p = self.problem
        bounds = (p.lower, p.upper)
        if p.n_fidelities == 1:
            return GP(
                kernel=p.kernel,
                noise=p.fidelities[0].noise,
                bounds=bounds,
                seed=p.seed,
                mirror=self.mirror,
            )
        return NARGP(
            seed=p.seed,
            kernel=p.kernel,
            noise=[f.noise for f in p.fidelities],
            bounds=bounds,
            quadrature=self.quadrature,
            mirror=self.mirror,
        )

    def fit(self, observations: Sequence[Observation]) -> GP | NARGP | None:
        """Fit the surrogate to ``observations`` (warm-started); None if a fidelity has none."""
        with single_threaded():
            return self._fit(observations)

    def _fit(self, observations: Sequence[Observation]) -> GP | NARGP | None:
        self._check(observations, "observations")
        observations = self.measurements(observations)
        data = self._datasets(observations)
        if any(x.shape[0] == 0 for x in data.xs):
            return None
        n = len(observations)
        key = _data_key(observations)
        if self.mirror is not None:  # a fit without the symmetry is not this model's
            key = f"{key}|mirror={list(self.mirror)}"
        # Same data as the last fit: reuse its hyperparameters unchanged, so that repeated
        # calls (e.g. with other pending points) see the same model whatever came between.
        same = key == self._data_key and self._model_state is not None
        full = self._model_state is None or _crosses_power(n, self.refit_growth)
        model = self._new_model()
        single = isinstance(model, GP)
        x, y, known_noise = data.model_args(single)
        restarts: int | list[int] = self.restarts if full else 0
        if not single:  # the highest level: always a full fit (see the class docstring)
            restarts = [restarts] * (self.problem.n_fidelities - 1) + [self.restarts]
        model.fit(
            x,
            y,
            known_noise=known_noise,
            warm_start=self._model_state,
            restarts=restarts,
            rng=self._rng(n, 0, 0),
            optimize=not same,
        )
        self._model = model
        self._model_state = model.state_dict()
        self._data_key = key
        return model

    def measurements(self, observations: Sequence[Observation]) -> list[Observation]:
        """The observations the surrogate is fitted to: all but the copies
        (``Observation.repeat``) that say nothing new to it, the copies at an observation's
        own point, and those at its mirror image where the surrogate has that symmetry.

        A copy repeats an earlier run's result with that run's error (one realisation, so
        the same error again): fitted as a second measurement, it would halve the noise
        variance there and pull the posterior towards that run. It still counts for the
        budgets and the stopping rule (``should_stop`` is given every observation)."""
        return [
            o
            for o in observations
            if o.repeat is None or (o.repeat == "mirror" and self.mirror is None)
        ]

    @staticmethod
    def _condition(model: GP | NARGP, data: _Data) -> None:
        model.condition(*data.model_args(isinstance(model, GP)))

    # -- proposals -----------------------------------------------------------------------------
    def suggest(
        self,
        observations: Sequence[Observation],
        pending: Sequence[Candidate] = (),
        k: int = 1,
        failed: Sequence[Candidate] = (),
    ) -> list[Candidate]:
        """Up to ``k`` new candidates ``(x, fidelity)``.

        The surrogate is fitted to the observations, then conditioned on every pending
        evaluation with its own level's posterior mean as a fantasy observation (kriging
        believer), so proposals steer away from work in flight; each proposal of the batch
        is fantasised in turn before the next is chosen. The fidelity is the argmax of MFUCB
        among the fidelities with room left (``max_in_flight``, ``max_evaluations``,
        ``max_cost``); a point equal to a pending one at the same fidelity is never returned.

        A failed candidate (its evaluation failed for good, e.g. an LES that diverged) stays
        a fantasy at the lowest value its fidelity has seen, so proposals leave its
        neighbourhood, and it is never proposed again; it counts against ``max_evaluations``
        and ``max_cost`` but not ``max_in_flight``.

        Args:
            observations: Finished evaluations, in the order their candidates were created.
            pending: Candidates still in flight.
            k: Maximum number of candidates.
            failed: Candidates whose evaluation failed for good.

        Returns:
            Between 0 and ``k`` candidates; none while some fidelity has no observation yet
            (wait for the initial design) or when no fidelity has room.
        """
        self._check(observations, "observations")
        self._check(pending, "pending")
        self._check(failed, "failed")
        with single_threaded():
            return self._strategy.suggest(observations, list(pending), k, list(failed))

    def _suggest(
        self,
        observations: Sequence[Observation],
        pending: list[Candidate],
        k: int,
        failed: list[Candidate] | None = None,
    ) -> list[Candidate]:
        self._check(observations, "observations")
        self._check(pending, "pending")
        failed = failed or []
        if k < 1:
            return []
        if not stopping.available_fidelities(self.problem, observations, pending, failed):
            return []
        model = self._fit(observations)
        if model is None:
            return []
        data = self._datasets(self.measurements(observations))
        real = data.copy()
        fantasised = bool(pending or failed)
        if fantasised:
            for cand in pending:
                self._add_fantasy(model, data, cand)
            for cand in failed:  # a pessimistic fantasy: the search leaves the region
                self._add_fantasy(model, data, cand, worst=True)
            self._condition(model, data)

        finish = stopping.finishing(self.problem, observations, self.mirror)
        out: list[Candidate] = []
        for i in range(k):
            allowed = stopping.available_fidelities(
                self.problem, observations, pending + out, failed
            )
            if finish:  # the finishing phase evaluates the highest fidelity only
                allowed = [m for m in allowed if m == self.problem.highest]
            if not allowed:
                break
            rng = self._rng(len(observations), len(pending), 1 + i)
            cand = self._propose(model, observations, pending + failed + out, allowed, rng, finish)
            if cand is None:
                break
            out.append(cand)
            if i + 1 < k:
                self._add_fantasy(model, data, cand)
                self._condition(model, data)
                fantasised = True
        if fantasised:
            self._condition(model, real)  # leave the model on the real data for predict()
        return out

    @staticmethod
    def _add_fantasy(model: GP | NARGP, data: _Data, cand: Candidate, worst: bool = False) -> None:
        """Add ``cand`` to the data with its posterior mean (kriging believer), or with
        ``worst`` the lowest value its fidelity has seen (a constant liar for a point that
        failed: its neighbourhood looks bad, so that proposals do not crowd around it).
        A fantasy has no known noise: it is the model's own value, not a measurement."""
        x = np.asarray(cand.x, dtype=float)[None, :]
        level = cand.fidelity if isinstance(model, NARGP) else None
        mean, _ = model.predict(x, level=level)
        if worst and data.ys[cand.fidelity].size:
            mean = np.minimum(mean, data.ys[cand.fidelity].min())
        data.add(cand.fidelity, x, mean)

    def _propose(
        self,
        model: GP | NARGP,
        observations: Sequence[Observation],
        taken: Sequence[Candidate],
        allowed: Sequence[int],
        rng: np.random.Generator,
        finish: bool = False,
    ) -> Candidate | None:
        """The argmax over ``(x, m)`` of MFUCB (UCB for one fidelity), skipping duplicates.

        In the finishing phase (``finish``): the argmax over ``x`` of the highest level's
        ``mu_M + finish_beta * sigma_M`` (``allowed`` is then the highest fidelity alone).

        Each allowed fidelity's term is maximised on its own (a smooth problem; all in one
        batched L-BFGS-B run); all the points found are then scored on every allowed term. Terms within a tiny tolerance of
        the best are treated as ties and go to the highest fidelity: at a point already known
        at a low fidelity, that fidelity's term reduces to the common mean and must not win
        by rounding.
        """
        top = self.problem.highest
        hf = sorted((o for o in observations if o.fidelity == top), key=lambda o: o.y, reverse=True)
        extra = np.array([o.x for o in hf[:3]]).reshape(-1, self.problem.dim)
        if self.problem.n_fidelities == 1 or finish:
            ucb = UCB(model, self.problem.finish_beta if finish else self.problem.beta)

            def score(x: torch.Tensor) -> torch.Tensor:
                return ucb.forward(x)[:, None]

            levels = [0]  # the one column of score(), which is the highest fidelity's
            fidelity_of = [top]
        else:
            mfucb = MFUCB(model, self.problem.betas())
            score = mfucb.forward
            levels = list(allowed)
            fidelity_of = list(range(self.problem.n_fidelities))
        ys = np.array([o.y for o in hf], dtype=float)
        spread = float(np.std(ys)) if ys.size > 1 and np.std(ys) > 0 else 1.0
        points, terms = maximize(
            score,
            self.problem.lower,
            self.problem.upper,
            columns=levels,
            rng=rng,
            n_raw=self.n_raw,
            n_starts=self.n_starts,
            extra_starts=extra,
            scale=spread,
        )
        tol = 1e-6 * spread
        entries = [(terms[i, m], m, i) for m in levels for i in range(points.shape[0])]
        entries.sort(key=lambda e: -e[0])
        while entries:
            best_value = entries[0][0]
            ties = [e for e in entries if e[0] >= best_value - tol]
            value, m, i = max(ties, key=lambda e: (e[1], e[0]))
            if not self._duplicate(points[i], fidelity_of[m], taken):
                return Candidate(
                    x=tuple(float(v) for v in points[i]),
                    fidelity=fidelity_of[m],
                    source="acquisition",
                    acquisition=float(value),
                )
            entries.remove((value, m, i))
        return None

    def _duplicate(self, x: np.ndarray, fidelity: int, taken: Sequence[Candidate]) -> bool:
        u = (x - self._lower) / self._span
        for c in taken:
            if c.fidelity == fidelity:
                v = (np.asarray(c.x) - self._lower) / self._span
                if np.linalg.norm(u - v) < _DUPLICATE_TOL:
                    return True
        return False

    # -- stopping and results --------------------------------------------------------------
    def should_stop(
        self,
        observations: Sequence[Observation],
        pending: Sequence[Candidate] = (),
        failed: Sequence[Candidate] = (),
    ) -> StopDecision:
        """The strategy's stop rule, and budgets (failed evaluations count as used). ``"gp"``:
        the lambda criterion on consecutive highest-fidelity acquisition points and the
        finishing phase."""
        self._check(observations, "observations")
        self._check(pending, "pending")
        self._check(failed, "failed")
        return self._strategy.should_stop(observations, pending, list(failed))

    def best(self, observations: Sequence[Observation]) -> Observation | None:
        """The highest-fidelity observation with the largest ``y`` (first one on ties)."""
        top = [o for o in observations if o.fidelity == self.problem.highest]
        return max(top, key=lambda o: o.y) if top else None

    def predict(
        self,
        x: Any,
        level: int | None = None,
        observations: Sequence[Observation] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Surrogate mean and std at ``x`` (``n x d`` [deg]) for ``level`` (None = highest).

        Uses the model of the last ``suggest``/``fit``, or fits one to ``observations``.
        """
        model = self.fit(observations) if observations is not None else self._model
        if model is None:
            raise RuntimeError(
                "Engine.predict: no fitted surrogate; pass observations with every fidelity "
                "observed at least once, or call suggest() first"
            )
        with single_threaded():
            if isinstance(model, GP):
                return model.predict(x)
            return model.predict(x, level=level)

    # -- warm-start state --------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """JSON-serialisable warm-start state (fitted hyperparameters)."""
        return {
            "version": STATE_VERSION,
            "n_fidelities": self.problem.n_fidelities,
            "kernel": self.problem.kernel,
            "model": self._model_state,
            "data_key": self._data_key,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Load a ``state_dict()``; a state for a different problem shape is refused."""
        if not isinstance(state, dict) or state.get("version") != STATE_VERSION:
            raise ValueError(
                f"Engine.load_state_dict: expected a dict with version {STATE_VERSION}, "
                f"got {state.get('version') if isinstance(state, dict) else type(state).__name__}"
            )
        if (
            state.get("n_fidelities") != self.problem.n_fidelities
            or state.get("kernel") != self.problem.kernel
        ):
            raise ValueError(
                "Engine.load_state_dict: the state is for "
                f"{state.get('n_fidelities')} fidelities / kernel {state.get('kernel')!r}, this "
                f"problem has {self.problem.n_fidelities} / {self.problem.kernel!r}"
            )
        self._model_state = state.get("model")
        self._data_key = state.get("data_key") if self._model_state is not None else None


@register_strategy("gp")
class GlobalBO:
    """One GP (NARGP for several fidelities) over every design variable with (MF)UCB: the
    paper's method, implemented by the ``Engine`` itself."""

    def __init__(self, engine: Engine) -> None:
        self.engine = engine

    def initial_design(self) -> list[Candidate]:
        return self.engine._lhs_design()

    def suggest(
        self,
        observations: Sequence[Observation],
        pending: Sequence[Candidate],
        k: int,
        failed: Sequence[Candidate] = (),
    ) -> list[Candidate]:
        return self.engine._suggest(observations, list(pending), k, list(failed))

    def should_stop(
        self,
        observations: Sequence[Observation],
        pending: Sequence[Candidate],
        failed: Sequence[Candidate] = (),
    ) -> StopDecision:
        return stopping.should_stop(
            self.engine.problem, observations, pending, failed, mirror=self.engine.mirror
        )


def _crosses_power(n: int, base: float) -> bool:
    """True when ``n`` reaches the next integer power of ``base`` (``n >= 2``)."""
    if n < 2:
        return True
    return math.floor(math.log(n) / math.log(base)) > math.floor(math.log(n - 1) / math.log(base))


def _data_key(observations: Sequence[Observation]) -> str:
    """A digest of the observations (order included) that a fit depends on; a known noise
    enters only where there is one, so that the digests of data without it are unchanged
    (stored states stay valid)."""
    digest = hashlib.sha256()
    for o in observations:
        fields = (o.fidelity, o.x, o.y) if o.noise is None else (o.fidelity, o.x, o.y, o.noise)
        digest.update(repr(fields).encode())
    return digest.hexdigest()
