"""Plain records exchanged with the engine: observations, candidates and stop decisions."""

from __future__ import annotations

import math
from dataclasses import dataclass

SOURCES = ("initial", "baseline", "acquisition")
#: ``Observation.repeat``: a measurement, or a copy at the same point or at its mirror image
REPEATS = (None, "same", "mirror")


def _check(x: tuple[float, ...], fidelity: int, source: str, where: str) -> tuple[float, ...]:
    point = tuple(float(v) for v in x)
    if not point or not all(math.isfinite(v) for v in point):
        raise ValueError(f"{where}.x: expected a non-empty tuple of finite numbers, got {x!r}")
    if isinstance(fidelity, bool) or not isinstance(fidelity, int) or fidelity < 0:
        raise ValueError(f"{where}.fidelity: expected an index >= 0, got {fidelity!r}")
    if source not in SOURCES:
        raise ValueError(f"{where}.source: expected one of {list(SOURCES)}, got {source!r}")
    return point


@dataclass(frozen=True, kw_only=True)
class Observation:
    """A finished evaluation.

    Attributes:
        x: The design point, ``d`` yaw angles of the controlled turbines [deg].
        fidelity: Fidelity index, 0 = lowest.
        y: The objective to maximise (farm power [W]).
        source: ``"initial"``, ``"baseline"`` or ``"acquisition"``: why it was evaluated.
        turbine_powers: Each turbine's power [W] (every turbine of ``Problem.layout``), when
            the evaluator reports them; the wake sweep needs them, the GP ignores them.
        noise: The known standard deviation of this observation's error [W] (an LES run's
            standard error), or None when it is unknown or the evaluator is deterministic.
            The GP adds its square to this point's diagonal of the kernel matrix, on top of
            the fidelity's jitter or learned noise (``FidelityConfig.noise``); the wake sweep
            ignores it.
        repeat: None for a measurement; ``"same"`` for a copy of an earlier observation's
            result at its point (an evaluator that gives one input one output: the LES on
            one precursor), ``"mirror"`` for a copy at its mirror image. A copy counts as an
            evaluation for the budgets and the stopping rule, but it is not new data: the
            surrogate is fitted without it (without a ``"mirror"`` copy only where the
            surrogate is mirror-symmetric itself; otherwise the copy is the one thing it
            knows at that point).
    """

    x: tuple[float, ...]
    fidelity: int
    y: float
    source: str = "acquisition"
    turbine_powers: tuple[float, ...] | None = None
    noise: float | None = None
    repeat: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "x", _check(self.x, self.fidelity, self.source, "Observation"))
        y = float(self.y)
        if not math.isfinite(y):
            raise ValueError(f"Observation.y: expected a finite number, got {self.y!r}")
        object.__setattr__(self, "y", y)
        if self.turbine_powers is not None:
            powers = tuple(float(v) for v in self.turbine_powers)
            if not powers or not all(math.isfinite(v) for v in powers):
                raise ValueError(
                    "Observation.turbine_powers: expected None or a non-empty tuple of finite "
                    f"numbers [W], got {self.turbine_powers!r}"
                )
            object.__setattr__(self, "turbine_powers", powers)
        if self.noise is not None:
            noise = float(self.noise)
            if not math.isfinite(noise) or noise < 0:
                raise ValueError(
                    "Observation.noise: expected None or a finite standard deviation >= 0 [W], "
                    f"got {self.noise!r}"
                )
            object.__setattr__(self, "noise", noise)
        if self.repeat not in REPEATS:
            raise ValueError(
                f"Observation.repeat: expected one of {list(REPEATS)}, got {self.repeat!r}"
            )


@dataclass(frozen=True, kw_only=True)
class Candidate:
    """A point the engine asks to evaluate (or one in flight, when passed back as pending).

    Attributes:
        x: The design point [deg].
        fidelity: Fidelity index, 0 = lowest.
        source: ``"initial"``, ``"baseline"`` or ``"acquisition"``.
        acquisition: The acquisition value that chose it (units of ``y``); None for designs.
    """

    x: tuple[float, ...]
    fidelity: int
    source: str = "acquisition"
    acquisition: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "x", _check(self.x, self.fidelity, self.source, "Candidate"))
        if self.acquisition is not None:
            object.__setattr__(self, "acquisition", float(self.acquisition))


@dataclass(frozen=True)
class StopDecision:
    """Whether to stop, whether that is convergence (not a spent budget), and why in words."""

    stop: bool
    converged: bool
    reason: str
