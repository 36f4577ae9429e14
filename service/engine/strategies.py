"""The registry of search strategies: how an ``Engine`` turns observations into proposals.

A strategy owns three decisions for a study: its initial design, its proposals and when it
stops. Each is a pure function of the problem and the observations (plus the pending
candidates, and the failed ones: never proposed again, counted against the budgets), so that the service's scheduler and ``run_local`` stay identical. New strategies
register a factory under a name; ``Problem.strategy`` picks one (``"auto"`` resolves from the
problem's shape, see :func:`resolve_strategy`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Protocol

from .records import Candidate, Observation, StopDecision

if TYPE_CHECKING:  # pragma: no cover
    from .problem import Problem
    from .suggest import Engine

#: Below this many design variables, ``"auto"`` keeps one GP over every yaw (the paper's
#: method; on the 10-turbine Horns Rev row it beats Serial-Refine). From it up, and with a
#: known layout, ``"auto"`` picks the wake sweep, whose cost grows with the number of waves
#: rather than with the dimension.
AUTO_SWEEP_MIN_DIM = 12
#: The same with several fidelities. NARGP + MFUCB serves one yaw (two turbines: 99 % of the
#: single-fidelity gain in 7-8 GCH evaluations against 6), but on the 10-turbine row a low
#: fidelity without secondary steering (Gauss, Jensen) held it at +6.4 % against +17.5 %;
#: the sweep lets the data decide how far to trust the lower fidelity (``sweep.py``).
AUTO_SWEEP_MIN_DIM_MF = 2


class Strategy(Protocol):
    """What an ``Engine`` asks of a strategy (see the ``Engine`` methods of the same names)."""

    def initial_design(self) -> list[Candidate]: ...

    def suggest(
        self,
        observations: Sequence[Observation],
        pending: Sequence[Candidate],
        k: int,
        failed: Sequence[Candidate] = (),
    ) -> list[Candidate]: ...

    def should_stop(
        self,
        observations: Sequence[Observation],
        pending: Sequence[Candidate],
        failed: Sequence[Candidate] = (),
    ) -> StopDecision: ...


StrategyFactory = Callable[["Engine"], Strategy]
_REGISTRY: dict[str, StrategyFactory] = {}


def register_strategy(name: str) -> Callable[[StrategyFactory], StrategyFactory]:
    """Register a strategy factory (called with the ``Engine``) under ``name``."""

    def decorate(factory: StrategyFactory) -> StrategyFactory:
        if name in _REGISTRY or name == "auto":
            raise ValueError(f"register_strategy: the name {name!r} is taken")
        _REGISTRY[name] = factory
        return factory

    return decorate


def _load_builtin() -> None:
    """Import the modules that register the built-in strategies."""
    from . import suggest, sweep  # noqa: F401


def strategy_names() -> list[str]:
    """The registered strategy names (plus ``"auto"``, which resolves to one of them)."""
    _load_builtin()
    return ["auto", *sorted(_REGISTRY)]


def resolve_strategy(problem: Problem) -> str:
    """The registered name a problem's ``strategy`` stands for.

    ``"auto"``: ``"wake_sweep"`` when the problem knows its layout and has at least
    :data:`AUTO_SWEEP_MIN_DIM` design variables (:data:`AUTO_SWEEP_MIN_DIM_MF` with several
    fidelities), otherwise ``"gp"``.
    """
    _load_builtin()
    name = problem.strategy
    if name == "auto":
        sweep = problem.layout is not None and (
            problem.dim >= AUTO_SWEEP_MIN_DIM
            or (problem.n_fidelities > 1 and problem.dim >= AUTO_SWEEP_MIN_DIM_MF)
        )
        name = "wake_sweep" if sweep else "gp"
    if name not in _REGISTRY:
        raise ValueError(
            f"Problem.strategy: unknown strategy {name!r}; expected one of {strategy_names()}"
        )
    return name


def make_strategy(engine: Engine) -> Strategy:
    """Build the strategy the engine's problem asks for."""
    return _REGISTRY[resolve_strategy(engine.problem)](engine)
