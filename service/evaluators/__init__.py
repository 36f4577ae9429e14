"""Evaluators: pure functions that turn yaw sets into turbine powers, behind a registry.

An evaluator is looked up by the ``evaluator`` name of a study fidelity (``floris``, ``les``,
``external``, ...) and evaluates a whole batch of yaw sets in one call::

    from service.evaluators import get_evaluator
    ev = get_evaluator(fidelity.evaluator)
    results = ev.evaluate(spec, fidelity, yaw_sets)   # yaw_sets: (n, n_turbines) [deg]

Evaluators register themselves with :func:`register_evaluator`. Modules that provide an
evaluator but are heavy to import (FLORIS takes seconds) or owned by another part of the project
(the LES) are listed in :data:`_LAZY_MODULES` and imported the first time their name is asked
for, so that importing this package (and validating a study spec) stays cheap and works before
every evaluator exists.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # pragma: no cover - imported for type hints only
    from service.spec import FidelitySpec, StudySpec

__all__ = [
    "EvaluationResult",
    "Evaluator",
    "EvaluatorUnavailable",
    "ExternalEvaluator",
    "evaluator_names",
    "get_evaluator",
    "register_evaluator",
]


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


class EvaluatorUnavailable(LookupError):
    """Raised when an evaluator name is unknown or its module cannot be imported."""


_REGISTRY: dict[str, Evaluator] = {}
# name -> module that registers it on import. Imported on first use only.
_LAZY_MODULES: dict[str, str] = {
    "floris": "service.evaluators.floris",
    "les": "service.evaluators.les",
}
_IMPORT_ERRORS: dict[str, str] = {}


def register_evaluator(name: str) -> Callable[[type], type]:
    """Class decorator: instantiate the class (no arguments) and register it under ``name``.

    Args:
        name: the ``evaluator`` value that selects it in a study spec.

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
        return cls

    return decorator


def evaluator_names() -> list[str]:
    """All evaluator names a spec may use: registered ones and lazily imported ones."""
    return sorted(set(_REGISTRY) | set(_LAZY_MODULES))


def get_evaluator(name: str) -> Evaluator:
    """Return the evaluator registered under ``name``, importing its module if needed.

    Raises:
        EvaluatorUnavailable: the name is unknown, or its module failed to import (the
            message says which module and why).
    """
    if name in _REGISTRY:
        return _REGISTRY[name]
    module = _LAZY_MODULES.get(name)
    if module is None:
        raise EvaluatorUnavailable(
            f"unknown evaluator {name!r}; expected one of {', '.join(evaluator_names())}"
        )
    if name not in _IMPORT_ERRORS:
        try:
            importlib.import_module(module)
        except ImportError as exc:
            _IMPORT_ERRORS[name] = f"{type(exc).__name__}: {exc}"
    if name in _REGISTRY:
        return _REGISTRY[name]
    reason = _IMPORT_ERRORS.get(name, f"{module} did not register an evaluator named {name!r}")
    raise EvaluatorUnavailable(f"evaluator {name!r} is not available ({module}: {reason})")


def find_loaded_evaluator(name: str) -> Evaluator | None:
    """Return the evaluator for ``name`` only if it is already imported (never imports)."""
    return _REGISTRY.get(name)


@register_evaluator("external")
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
            farm_power=float(row.sum()),
            wall_time=wall_time / n,
            core_seconds=core_seconds / n,
            extra=dict(extra or {}),
        )
        for row in powers
    ]
