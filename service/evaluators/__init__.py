"""Evaluators: pure functions that turn yaw sets into turbine powers, behind a registry.

An evaluator is looked up by the ``evaluator`` name of a study fidelity (``floris``, ``les``,
``external``, ...) and evaluates a whole batch of yaw sets in one call::

    from service.evaluators import get_evaluator
    ev = get_evaluator(fidelity.evaluator)
    results = ev.evaluate(spec, fidelity, yaw_sets)   # yaw_sets: (n, n_turbines) [deg]

Each evaluator is one module of this package that registers itself with
:func:`register_evaluator`, giving with its name how the service runs it
(:class:`Runs`: in a worker process, batch by batch; as a detached run that is launched and
harvested; or outside, by an external evaluator over the REST API) and on which queue. That
entry is everything the rest of the service needs: the dispatcher (``service.dispatch``)
sends its work by it, ``mfbo worker --queue`` accepts its queue, and the workers' generic
tasks run it. Adding an evaluator is adding one module here. The modules are imported the
first time any name is asked for; they import their heavy libraries (FLORIS) only when they
evaluate, so validating a study spec stays cheap.
"""

from __future__ import annotations

import importlib
import math
import pkgutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # pragma: no cover - imported for type hints only
    from service.spec import FidelitySpec, StudySpec

__all__ = [
    "EvaluationError",
    "EvaluationResult",
    "Evaluator",
    "EvaluatorUnavailable",
    "ExternalEvaluator",
    "Route",
    "Runs",
    "evaluator_names",
    "farm_power",
    "get_evaluator",
    "register_evaluator",
    "route",
    "routes",
]


def farm_power(turbine_powers: Sequence[float]) -> float:
    """The objective: the farm's power [W], the exactly rounded sum of its turbines' powers.

    The one definition on every path (workers, the REST results, ``run-local``): ``math.fsum``
    does not depend on the order or blocking of the summation, as numpy's pairwise sum does,
    so the service and ``run-local`` see the same bits for the same turbine powers.
    """
    return math.fsum(float(p) for p in turbine_powers)


@dataclass(frozen=True)
class EvaluationResult:
    """The outcome of evaluating one yaw set.

    Attributes:
        turbine_powers: power of every turbine of the farm, in layout order [W].
        farm_power: sum of ``turbine_powers`` [W]; the objective the optimiser maximises.
        wall_time: wall-clock time attributed to this yaw set [s] (a batch's time is shared
            equally between its yaw sets).
        core_seconds: CPU cost attributed to this yaw set [core s].
        extra: evaluator-specific details (wake model, batch size, output directory, ...);
            JSON-serialisable.
    """

    turbine_powers: list[float]
    farm_power: float
    wall_time: float
    core_seconds: float
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-serialisable dict of the result."""
        return {
            "turbine_powers": list(self.turbine_powers),
            "farm_power": self.farm_power,
            "wall_time": self.wall_time,
            "core_seconds": self.core_seconds,
            "extra": dict(self.extra),
        }


@runtime_checkable
class Evaluator(Protocol):
    """What every registered evaluator provides."""

    name: str

    def evaluate(
        self, spec: StudySpec, fidelity: FidelitySpec, yaw_sets: np.ndarray
    ) -> list[EvaluationResult]:
        """Evaluate ``yaw_sets`` ((n, n_turbines) [deg]) and return one result per row."""
        ...

    def check_fidelity(self, spec: StudySpec, fidelity: FidelitySpec) -> list[tuple[str, str]]:
        """Return the problems of ``fidelity`` for this evaluator as (field, message) pairs.

        Must be cheap and must not touch files or import heavy libraries: it runs every time a
        study spec is validated.
        """
        ...


class EvaluationError(RuntimeError):
    """An evaluation ran and failed (an LES that diverged or ran out of time, powers that are
    not finite). The study records the evaluation as failed and goes on without it
    (``service.loop.plan``); ``run-local`` does the same."""


class EvaluatorUnavailable(LookupError):
    """Raised when an evaluator name is unknown or its module cannot be imported."""


class Runs(StrEnum):
    """How the service runs an evaluator's work."""

    BATCH = "batch"  # in a worker process: every queued yaw set of a study's fidelity, one call
    # a detached run per evaluation (or batch of them), launched, then harvested periodically;
    # such an evaluator also provides launch, harvest, is_alive, stop_if_overdue, batch_size,
    # permanent_errors and run_failed (see service.evaluators.les.LESEvaluator); its launch
    # takes the folder of the evaluation's attempt before (``previous``), to go on from there
    LAUNCH = "launch"
    EXTERNAL = "external"  # claimed and posted by an outside evaluator over the REST API


@dataclass(frozen=True)
class Route:
    """Where an evaluator's work goes: how it runs and on which queue (None: no queue)."""

    name: str
    runs: Runs
    queue: str | None


_REGISTRY: dict[str, Evaluator] = {}
_ROUTES: dict[str, Route] = {}
_IMPORT_ERRORS: dict[str, str] = {}
_discovered = False


def register_evaluator(
    name: str, *, runs: Runs = Runs.BATCH, queue: str | None = None
) -> Callable[[type], type]:
    """Class decorator: instantiate the class (no arguments) and register it under ``name``.

    Args:
        name: the ``evaluator`` value that selects it in a study spec.
        runs: how the service runs it (:class:`Runs`).
        queue: the queue its work is sent to (default: ``name``; none for external ones).

    Returns:
        The decorator; the class itself is returned unchanged.

    Raises:
        ValueError: if another class is already registered under ``name``.
    """

    def decorator(cls: type) -> type:
        existing = _REGISTRY.get(name)
        if existing is not None and type(existing).__qualname__ != cls.__qualname__:
            raise ValueError(
                f"evaluator name {name!r} is already registered by {type(existing).__qualname__}"
            )
        instance = cls()
        instance.name = name
        _REGISTRY[name] = instance
        _ROUTES[name] = Route(name, runs, None if runs == Runs.EXTERNAL else (queue or name))
        return cls

    return decorator


def _discover() -> None:
    """Import every evaluator module of this package once (each registers itself)."""
    global _discovered
    if _discovered:
        return
    _discovered = True
    for module in pkgutil.iter_modules(__path__):
        try:
            importlib.import_module(f"{__name__}.{module.name}")
        except ImportError as exc:
            _IMPORT_ERRORS[module.name] = f"{__name__}.{module.name}: {type(exc).__name__}: {exc}"


def evaluator_names() -> list[str]:
    """All evaluator names a spec may use."""
    _discover()
    return sorted(_REGISTRY)


def routes() -> list[Route]:
    """Every evaluator's route, by name."""
    _discover()
    return [_ROUTES[name] for name in sorted(_ROUTES)]


def route(name: str) -> Route:
    """The route of evaluator ``name``.

    Raises:
        EvaluatorUnavailable: no evaluator has this name.
    """
    get_evaluator(name)
    return _ROUTES[name]


def get_evaluator(name: str) -> Evaluator:
    """Return the evaluator registered under ``name``.

    Raises:
        EvaluatorUnavailable: the name is unknown (the message says which modules failed to
            import, and why, if any did).
    """
    _discover()
    if name in _REGISTRY:
        return _REGISTRY[name]
    broken = "; ".join(_IMPORT_ERRORS.values())
    raise EvaluatorUnavailable(
        f"unknown evaluator {name!r}; expected one of {', '.join(evaluator_names())}"
        + (f" (modules that failed to import: {broken})" if broken else "")
    )


def find_loaded_evaluator(name: str) -> Evaluator | None:
    """Return the evaluator for ``name`` only if its module is already imported."""
    return _REGISTRY.get(name)


@register_evaluator("external", runs=Runs.EXTERNAL)
class ExternalEvaluator:
    """Evaluations done outside this process (someone's own cluster) and posted via the API.

    The service hands such evaluations out through its ask/tell endpoints; there is nothing to
    run in-process, so :meth:`evaluate` refuses with an explanation.
    """

    name = "external"

    def evaluate(
        self, spec: StudySpec, fidelity: FidelitySpec, yaw_sets: np.ndarray
    ) -> list[EvaluationResult]:
        """Refuse: external fidelities are evaluated by clients of the REST API."""
        raise EvaluatorUnavailable(
            f"fidelity {fidelity.name!r} uses the 'external' evaluator: its evaluations are "
            "claimed and posted by an outside worker through the REST API, not run in-process "
            "(use `mfbo serve`, not `mfbo run-local`)"
        )

    def check_fidelity(self, spec: StudySpec, fidelity: FidelitySpec) -> list[tuple[str, str]]:
        """External fidelities need no in-process settings."""
        return []


def results_from_powers(
    powers: Sequence[Sequence[float]] | np.ndarray,
    wall_time: float,
    core_seconds: float,
    extra: dict[str, Any] | None = None,
) -> list[EvaluationResult]:
    """Build one :class:`EvaluationResult` per row of a (n, n_turbines) power array [W].

    The batch's ``wall_time`` [s] and ``core_seconds`` are shared equally between its rows.
    """
    powers = np.asarray(powers, dtype=float)
    if powers.ndim != 2:
        raise ValueError(f"powers must be (n, n_turbines), got shape {powers.shape}")
    n = max(len(powers), 1)
    return [
        EvaluationResult(
            turbine_powers=[float(p) for p in row],
            farm_power=farm_power(row),
            wall_time=wall_time / n,
            core_seconds=core_seconds / n,
            extra=dict(extra or {}),
        )
        for row in powers
    ]
