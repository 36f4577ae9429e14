"""The optimisation problem handed to the engine: design box, fidelities and BO settings.

Both classes are frozen and keyword-only, and validate themselves on construction so that a
bad setting fails where it is made, with the field name in the message.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from .geometry import WakeCone

KERNELS = ("matern52", "rbf")


def _finite(value: float, where: str) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: expected a number, got {value!r}") from exc
    if not math.isfinite(number):
        raise ValueError(f"{where}: expected a finite number, got {value!r}")
    return number


@dataclass(frozen=True, kw_only=True)
class FidelityConfig:
    """One fidelity (evaluator) of the study, as the engine sees it.

    Attributes:
        name: Unique name (e.g. ``"gch"``).
        cost: Cost of one evaluation (any consistent unit, e.g. core-seconds); > 0.
        noise: None for a deterministic evaluator (a fixed tiny jitter is used); otherwise the
            standard deviation of the observation noise in the units of ``y`` [W], used as the
            lower bound of a learned noise level.
        gamma: Exploration multiplier of MFUCB, ``beta_m = gamma_m * beta``. Ignored for the
            highest fidelity (its beta is ``Problem.beta``).
        initial_points: Latin-hypercube points in the initial design (>= 0).
        max_in_flight: How many evaluations of this fidelity may be pending at once (>= 1).
        max_evaluations: Budget of evaluations of this fidelity, initial ones included; None
            for no limit.
    """

    name: str
    cost: float = 1.0
    noise: float | None = None
    gamma: float = 1.0
    initial_points: int = 0
    max_in_flight: int = 1
    max_evaluations: int | None = None

    def __post_init__(self) -> None:
        where = f"FidelityConfig(name={self.name!r})"
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"{where}.name: expected a non-empty string")
        cost = _finite(self.cost, f"{where}.cost")
        if cost <= 0:
            raise ValueError(f"{where}.cost: expected > 0, got {cost}")
        object.__setattr__(self, "cost", cost)
        if self.noise is not None:
            noise = _finite(self.noise, f"{where}.noise")
            if noise <= 0:
                raise ValueError(
                    f"{where}.noise: expected None (deterministic) or a standard deviation > 0, "
                    f"got {noise}"
                )
            object.__setattr__(self, "noise", noise)
        gamma = _finite(self.gamma, f"{where}.gamma")
        if gamma < 0:
            raise ValueError(f"{where}.gamma: expected >= 0, got {gamma}")
        object.__setattr__(self, "gamma", gamma)
        for attr, minimum in (("initial_points", 0), ("max_in_flight", 1)):
            value = getattr(self, attr)
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise ValueError(f"{where}.{attr}: expected an integer >= {minimum}, got {value!r}")
        if self.max_evaluations is not None and (
            isinstance(self.max_evaluations, bool)
            or not isinstance(self.max_evaluations, int)
            or self.max_evaluations < 1
        ):
            raise ValueError(
                f"{where}.max_evaluations: expected None or an integer >= 1, "
                f"got {self.max_evaluations!r}"
            )


@dataclass(frozen=True, kw_only=True)
class Problem:
    """A (multi-fidelity) maximisation problem over a box of yaw angles.

    Attributes:
        lower: Lower bounds of the ``d`` design variables [deg].
        upper: Upper bounds [deg]; each strictly above its lower bound.
        fidelities: The fidelities, lowest first; one for single-fidelity BO.
        beta: UCB exploration weight of the highest fidelity (``beta_M``).
        tolerance_deg: Stopping tolerance lambda [deg] on ``||x_t - x_{t-1}|| / d``.
        max_cost: Budget on the summed ``FidelityConfig.cost`` of all evaluations; None for none.
        kernel: ``"matern52"`` or ``"rbf"`` (ARD in either case).
        seed: Seed of every random choice the engine makes.
        nested: Pick each fidelity's initial points as a subset of the next-lower one's.
        batch_size: How many candidates a caller should ask for at once (``suggest(k=...)``).
        finish_evaluations: Most evaluations of the finishing phase (0: no such phase, the
            lambda criterion ends the study as in the paper). Once the lambda criterion is met,
            highest-fidelity points are proposed at the argmax of
            ``mu_M + finish_beta * sigma_M`` (exploitation around the surrogate's optimum)
            until two consecutive ones are within ``finish_tolerance`` or this many were
            proposed; they count in every budget.
        finish_beta: Exploration weight of the finishing phase (0: the posterior mean's argmax),
            below the study's ``beta``.
        finish_tolerance_deg: The finishing phase's lambda [deg, norm / d] (its first point is
            compared with the point that met lambda); None for ``tolerance_deg / 10``.
        layout: Every turbine's position ``(x, y)`` [m] (x east, y north), controlled or not;
            None when the problem is not a farm (or its geometry is not to be used).
        controlled: Layout index of each design variable (``d`` of them); None for
            ``0..d-1``. Only used with ``layout``.
        wind_direction: Meteorological direction the wind comes from [deg] (270: westerly).
        rotor_diameter: Rotor diameter D [m]; the unit of the wake cone.
        wake_cone: Where a turbine's wake may reach (``geometry.WakeCone``).
        strategy: Search strategy, a name of ``strategies.strategy_names()``: ``"gp"`` (one
            GP or NARGP over every yaw, (MF)UCB), ``"wake_sweep"`` (per-turbine powers over
            wake cones, ``sweep.py``) or ``"auto"`` (``strategies.resolve_strategy``).
        sweep_passes: Trial yaws per turbine in each pass of the wake sweep (Serial-Refine's
            ``Ny_passes``): the first across the bounds, each later one (even) across one step
            of the previous grid around the chosen yaw.
        sweep_rounds: Most rounds at each fidelity. The first runs every pass from zero yaw
            (or from the lower fidelity's answer); each later one starts from the last answer
            and runs the passes after the first within one first-pass step of it.
        sweep_tolerance: A round that raises the farm power by less than this fraction ends
            the sweep at its fidelity.
        sweep_trust: With several fidelities, the next one only refines the lower one's
            answer if there it keeps at least this fraction of the gain the lower fidelity
            promised for it, and ...
        sweep_seen: ... the lower fidelity promised at least this fraction of the gain the
            next one finds there; otherwise the next one sweeps the whole range from zero yaw.
    """

    lower: tuple[float, ...]
    upper: tuple[float, ...]
    fidelities: tuple[FidelityConfig, ...]
    beta: float = 1.0
    tolerance_deg: float = 0.5
    max_cost: float | None = None
    kernel: str = "matern52"
    seed: int = 0
    nested: bool = True
    batch_size: int = 1
    finish_evaluations: int = 30
    finish_beta: float = 1.0
    finish_tolerance_deg: float | None = None
    layout: tuple[tuple[float, float], ...] | None = None
    controlled: tuple[int, ...] | None = None
    wind_direction: float = 270.0
    rotor_diameter: float = 126.0
    wake_cone: WakeCone = WakeCone()
    strategy: str = "auto"
    sweep_passes: tuple[int, ...] = (11, 10, 10)
    sweep_rounds: int = 3
    sweep_tolerance: float = 1e-4
    sweep_trust: float = 0.9
    sweep_seen: float = 0.5
    _names: tuple[str, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        lower = tuple(_finite(v, f"Problem.lower[{i}]") for i, v in enumerate(self.lower))
        upper = tuple(_finite(v, f"Problem.upper[{i}]") for i, v in enumerate(self.upper))
        if not lower:
            raise ValueError("Problem.lower: expected at least one design variable, got none")
        if len(lower) != len(upper):
            raise ValueError(
                f"Problem: lower has {len(lower)} entries but upper has {len(upper)}; "
                "expected one bound pair per design variable"
            )
        for i, (lo, hi) in enumerate(zip(lower, upper, strict=True)):
            if not lo < hi:
                raise ValueError(f"Problem.lower[{i}]={lo} must be < Problem.upper[{i}]={hi}")
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)

        fidelities = tuple(self.fidelities)
        if not fidelities:
            raise ValueError("Problem.fidelities: expected at least one FidelityConfig, got none")
        for i, fid in enumerate(fidelities):
            if not isinstance(fid, FidelityConfig):
                raise ValueError(
                    f"Problem.fidelities[{i}]: expected a FidelityConfig, got {type(fid).__name__}"
                )
        names = tuple(f.name for f in fidelities)
        if len(set(names)) != len(names):
            raise ValueError(f"Problem.fidelities: names must be unique, got {list(names)}")
        object.__setattr__(self, "fidelities", fidelities)
        object.__setattr__(self, "_names", names)

        beta = _finite(self.beta, "Problem.beta")
        if beta < 0:
            raise ValueError(f"Problem.beta: expected >= 0, got {beta}")
        object.__setattr__(self, "beta", beta)
        tol = _finite(self.tolerance_deg, "Problem.tolerance_deg")
        if tol < 0:
            raise ValueError(f"Problem.tolerance_deg: expected >= 0, got {tol}")
        object.__setattr__(self, "tolerance_deg", tol)
        if self.max_cost is not None:
            max_cost = _finite(self.max_cost, "Problem.max_cost")
            if max_cost <= 0:
                raise ValueError(f"Problem.max_cost: expected None or > 0, got {max_cost}")
            object.__setattr__(self, "max_cost", max_cost)
        if self.kernel not in KERNELS:
            raise ValueError(
                f"Problem.kernel: expected one of {list(KERNELS)}, got {self.kernel!r}"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"Problem.seed: expected an integer >= 0, got {self.seed!r}")
        if (
            isinstance(self.batch_size, bool)
            or not isinstance(self.batch_size, int)
            or self.batch_size < 1
        ):
            raise ValueError(
                f"Problem.batch_size: expected an integer >= 1, got {self.batch_size!r}"
            )
        if (
            isinstance(self.finish_evaluations, bool)
            or not isinstance(self.finish_evaluations, int)
            or self.finish_evaluations < 0
        ):
            raise ValueError(
                "Problem.finish_evaluations: expected an integer >= 0, "
                f"got {self.finish_evaluations!r}"
            )
        finish_beta = _finite(self.finish_beta, "Problem.finish_beta")
        if finish_beta < 0:
            raise ValueError(f"Problem.finish_beta: expected >= 0, got {finish_beta}")
        object.__setattr__(self, "finish_beta", finish_beta)
        if self.finish_tolerance_deg is not None:
            finish_tol = _finite(self.finish_tolerance_deg, "Problem.finish_tolerance_deg")
            if finish_tol < 0:
                raise ValueError(
                    f"Problem.finish_tolerance_deg: expected None or >= 0, got {finish_tol}"
                )
            object.__setattr__(self, "finish_tolerance_deg", finish_tol)
        self._check_farm()

    def _check_farm(self) -> None:
        if self.layout is not None:
            layout = tuple(
                (_finite(p[0], f"Problem.layout[{i}][0]"), _finite(p[1], f"Problem.layout[{i}][1]"))
                for i, p in enumerate(self.layout)
            )
            object.__setattr__(self, "layout", layout)
            controlled = (
                tuple(range(self.dim)) if self.controlled is None else tuple(self.controlled)
            )
            if len(controlled) != self.dim:
                raise ValueError(
                    f"Problem.controlled: has {len(controlled)} entries; expected one layout "
                    f"index per design variable ({self.dim})"
                )
            for i, t in enumerate(controlled):
                if isinstance(t, bool) or not isinstance(t, int) or not 0 <= t < len(layout):
                    raise ValueError(
                        f"Problem.controlled[{i}] = {t!r}: expected a layout index "
                        f"0..{len(layout) - 1}"
                    )
            if len(set(controlled)) != len(controlled):
                raise ValueError(f"Problem.controlled: indices must be unique, got {controlled}")
            object.__setattr__(self, "controlled", controlled)
        direction = _finite(self.wind_direction, "Problem.wind_direction")
        object.__setattr__(self, "wind_direction", direction % 360.0)
        diameter = _finite(self.rotor_diameter, "Problem.rotor_diameter")
        if diameter <= 0:
            raise ValueError(f"Problem.rotor_diameter: expected > 0, got {diameter}")
        object.__setattr__(self, "rotor_diameter", diameter)
        if not isinstance(self.wake_cone, WakeCone):
            raise ValueError(
                f"Problem.wake_cone: expected a WakeCone, got {type(self.wake_cone).__name__}"
            )
        passes = tuple(self.sweep_passes)
        if not passes or any(
            isinstance(n, bool) or not isinstance(n, int) or n < 2 for n in passes
        ):
            raise ValueError(
                f"Problem.sweep_passes: expected integers >= 2, one per pass, got {passes!r}"
            )
        if any(n % 2 for n in passes[1:]):
            raise ValueError(
                f"Problem.sweep_passes: every pass after the first must be even (its grid "
                f"adds the current yaw as the centre), got {passes!r}"
            )
        object.__setattr__(self, "sweep_passes", passes)
        if (
            isinstance(self.sweep_rounds, bool)
            or not isinstance(self.sweep_rounds, int)
            or self.sweep_rounds < 1
        ):
            raise ValueError(
                f"Problem.sweep_rounds: expected an integer >= 1, got {self.sweep_rounds!r}"
            )
        tol = _finite(self.sweep_tolerance, "Problem.sweep_tolerance")
        if tol < 0:
            raise ValueError(f"Problem.sweep_tolerance: expected >= 0, got {tol}")
        object.__setattr__(self, "sweep_tolerance", tol)
        trust = _finite(self.sweep_trust, "Problem.sweep_trust")
        if not 0.0 <= trust <= 1.0:
            raise ValueError(f"Problem.sweep_trust: expected a fraction in [0, 1], got {trust}")
        object.__setattr__(self, "sweep_trust", trust)
        seen = _finite(self.sweep_seen, "Problem.sweep_seen")
        if not 0.0 < seen <= 1.0:
            raise ValueError(f"Problem.sweep_seen: expected a fraction in (0, 1], got {seen}")
        object.__setattr__(self, "sweep_seen", seen)
        from .strategies import resolve_strategy

        resolve_strategy(self)  # an unknown name fails here, where it is set

    @property
    def controlled_turbines(self) -> tuple[int, ...]:
        """Layout index of each design variable (``0..d-1`` when not given)."""
        return self.controlled if self.controlled is not None else tuple(range(self.dim))

    @property
    def dim(self) -> int:
        """Number of design variables ``d``."""
        return len(self.lower)

    @property
    def n_fidelities(self) -> int:
        """Number of fidelities ``M``."""
        return len(self.fidelities)

    @property
    def highest(self) -> int:
        """Index of the highest fidelity (``M - 1``)."""
        return len(self.fidelities) - 1

    def fidelity_index(self, name: str) -> int:
        """Index of the fidelity called ``name``; ValueError listing the known names otherwise."""
        try:
            return self._names.index(name)
        except ValueError:
            raise ValueError(
                f"Problem: unknown fidelity {name!r}; expected one of {list(self._names)}"
            ) from None

    @property
    def finish_tolerance(self) -> float:
        """The finishing phase's tolerance [deg]: ``finish_tolerance_deg`` or lambda / 10."""
        if self.finish_tolerance_deg is None:
            return self.tolerance_deg / 10.0
        return self.finish_tolerance_deg

    def betas(self) -> tuple[float, ...]:
        """MFUCB exploration weights per fidelity: ``gamma_m * beta`` and ``beta`` for the top."""
        return tuple(
            self.beta if m == self.highest else f.gamma * self.beta
            for m, f in enumerate(self.fidelities)
        )

    def check_point(self, x: Sequence[float], where: str) -> tuple[float, ...]:
        """Validate a design point: ``d`` finite numbers. Returns it as a tuple of floats."""
        if len(x) != self.dim:
            raise ValueError(f"{where}: expected {self.dim} coordinates, got {len(x)}")
        return tuple(_finite(v, f"{where}[{i}]") for i, v in enumerate(x))
