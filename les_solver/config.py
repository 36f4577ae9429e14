"""Case configuration: frozen, keyword-only dataclasses built from YAML.

A case file has the sections `domain`, `grid`, `time`, `physics`, `inflow`, `turbines`,
`output`. Unknown keys and impossible values raise `ConfigError` naming the key, for example
`time.dt: must be > 0, got -1.0`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml


class ConfigError(ValueError):
    """A case file or dictionary that cannot be turned into a `CaseConfig`."""


def _fail(key: str, message: str) -> typing.NoReturn:
    raise ConfigError(f"{key}: {message}")


def _positive(key: str, value: float | None, *, allow_zero: bool = False) -> None:
    if value is None:
        return
    if allow_zero and value < 0:
        _fail(key, f"must be >= 0, got {value!r}")
    if not allow_zero and not value > 0:
        _fail(key, f"must be > 0, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class DomainConfig:
    """Domain lengths [m]: x streamwise, y spanwise, z vertical."""

    lx: float
    ly: float
    lz: float

    def __post_init__(self) -> None:
        for name in ("lx", "ly", "lz"):
            _positive(f"domain.{name}", getattr(self, name))


@dataclass(frozen=True, kw_only=True)
class GridConfig:
    """Number of points in x, y and cells in z."""

    nx: int
    ny: int
    nz: int

    def __post_init__(self) -> None:
        for name in ("nx", "ny", "nz"):
            if getattr(self, name) < 4:
                _fail(f"grid.{name}", f"must be >= 4, got {getattr(self, name)!r}")
        for name in ("nx", "ny"):
            if getattr(self, name) % 2:
                _fail(f"grid.{name}", f"must be even (FFT direction), got {getattr(self, name)}")


#: ``time.reference``: the zero-yaw reference simulated in every run's batch, or once per
#: precursor and stored (`les_solver.reference`)
REFERENCE_MODES = ("batch", "cached")


@dataclass(frozen=True, kw_only=True)
class TimeConfig:
    """Time stepping: a fixed `dt` [s] or a target `cfl`; spin-up and averaging times [s].

    Attributes:
        dt: fixed time step [s]; exclusive with `cfl`.
        cfl: target advective CFL number (dt adapts every step); exclusive with `dt`.
        max_cfl: a run whose CFL number exceeds this stops with `SimulationError`.
        spinup: simulated time [s] before averaging starts.
        average: simulated averaging time [s] after the spin-up.
        scheme: time stepper name (see `les_solver.time_stepping.SCHEMES`).
        block: length [s] of the blocks whose means give the batch-means standard errors
            (at least 300 s: longer than the integral time of a turbine's power).
        target_se: stop averaging once the paired standard error of every yaw set's gain is
            at most this fraction of the zero-yaw reference's farm power (e.g. 0.0025);
            None averages for `average` seconds. With a target, `average` is the cap.
        min_blocks: blocks needed before the target is checked (an SE from fewer blocks is
            itself too uncertain to stop on).
        loss_sigma: with a target, a yaw set whose gain is below the zero-yaw reference's by
            more than this many of its paired standard errors also counts as converged: it is
            clearly worse than zero yaw, which every study can choose, so a finer estimate of
            it does not change the search (e.g. 2.0); None: only the target stops.
        reference: where the zero-yaw reference every gain is paired with comes from:
            ``batch`` simulates it in every run's batch; ``cached`` simulates it once per
            precursor, to the cap, stores it beside the precursor and pairs every run with
            it (`les_solver.reference`; precursor inflow only: the inflow, and so the
            reference, is then the same in every run).
    """

    dt: float | None = None
    cfl: float | None = None
    max_cfl: float = 1.5
    spinup: float = 0.0
    average: float = 0.0
    scheme: str = "rk3"
    block: float = 300.0
    target_se: float | None = None
    min_blocks: int = 4
    loss_sigma: float | None = None
    reference: str = "batch"

    def __post_init__(self) -> None:
        if (self.dt is None) == (self.cfl is None):
            _fail("time", f"give exactly one of dt or cfl, got dt={self.dt!r}, cfl={self.cfl!r}")
        _positive("time.dt", self.dt)
        _positive("time.cfl", self.cfl)
        _positive("time.max_cfl", self.max_cfl)
        _positive("time.spinup", self.spinup, allow_zero=True)
        _positive("time.average", self.average, allow_zero=True)
        _positive("time.block", self.block)
        _positive("time.target_se", self.target_se)
        _positive("time.loss_sigma", self.loss_sigma)
        if self.loss_sigma is not None and self.target_se is None:
            _fail(
                "time.loss_sigma",
                "needs time.target_se: without a target the run averages for time.average s",
            )
        if self.min_blocks < 2:
            _fail(
                "time.min_blocks",
                f"must be >= 2 (a standard error needs two blocks), got {self.min_blocks}",
            )
        if self.reference not in REFERENCE_MODES:
            _fail(
                "time.reference",
                f"must be one of {list(REFERENCE_MODES)}, got {self.reference!r}",
            )
        from les_solver.time_stepping import SCHEMES

        if self.scheme not in SCHEMES:
            _fail("time.scheme", f"unknown scheme {self.scheme!r}; known: {sorted(SCHEMES)}")


@dataclass(frozen=True, kw_only=True)
class PhysicsConfig:
    """Fluid, subgrid and boundary physics.

    Attributes:
        nu: kinematic viscosity [m^2/s] (0 for the wall-modelled ABL).
        rho: air density [kg/m^3].
        sgs: subgrid model, "smagorinsky" or "none".
        cs: Smagorinsky coefficient far from the wall.
        wall_damping_n: Mason-Thomson damping exponent.
        filter_factor: horizontal filter width in grid spacings (1.5: the 2/3-rule cutoff
            wavelength is 3 dx); Delta = (f dx * f dy * dz)^(1/3).
        kappa: von Karman constant.
        z0: roughness length [m] of the log-law wall model.
        ustar: friction velocity [m/s] that sets the driving pressure gradient.
        delta: boundary-layer height [m] that sets the driving pressure gradient.
        bottom: "log_law" (wall model) or "slip".
        wall_sample_cell: cell layer whose velocity the log-law wall model uses (0: the
            first). The default 2 (z = 2.5 dz) follows Kawai & Larsson (2012): sampling above
            the first cells removes most of the log-layer mismatch of coarse LES
            (bench/les_abl_validation.py: U(90 m) +8.5 % with 0, +3.6 % with 2 at 48x24x32).
        top: "slip" (the only top condition).
        pressure_gradient: drive the flow by dp/dx = -rho ustar^2/delta; None means
            "on for ABL runs (precursor inflow or periodic), off for uniform inflow".
    """

    nu: float = 0.0
    rho: float = 1.225
    sgs: Literal["smagorinsky", "none"] = "smagorinsky"
    cs: float = 0.14
    wall_damping_n: float = 3.0
    filter_factor: float = 1.5
    kappa: float = 0.4
    z0: float = 0.05
    ustar: float = 0.442
    delta: float = 504.0
    bottom: Literal["log_law", "slip"] = "log_law"
    wall_sample_cell: int = 2
    top: Literal["slip"] = "slip"
    pressure_gradient: bool | None = None

    def __post_init__(self) -> None:
        _positive("physics.nu", self.nu, allow_zero=True)
        for name in ("rho", "wall_damping_n", "filter_factor", "kappa", "z0", "ustar", "delta"):
            _positive(f"physics.{name}", getattr(self, name))
        _positive("physics.cs", self.cs, allow_zero=True)
        if self.wall_sample_cell < 0:
            _fail("physics.wall_sample_cell", f"must be >= 0, got {self.wall_sample_cell}")
        if self.cs >= 1.0:
            _fail("physics.cs", f"must be < 1 (typical 0.1-0.2), got {self.cs}")


@dataclass(frozen=True, kw_only=True)
class PrecursorConfig:
    """The periodic ABL precursor that feeds a turbine domain's fringe region.

    Attributes:
        lx: precursor length [m]; None means the turbine domain's lx.
        nx: precursor streamwise points; None means the turbine domain's nx.
        spinup: simulated spin-up time [s] before planes are recorded.
        record_every: record one y-z plane every this many steps.
        cache_dir: directory of the on-disk precursor cache.
        seed: seed of the initial perturbations.
        shift: spanwise shift [m] of the precursor's streamwise-periodic copy (shifted
            periodic boundary conditions, Munters, Meneveau & Meyers 2016): the flow that
            leaves at x = lx re-enters at x = 0 moved by `shift` in y, so that the ABL's
            streaks cannot lock in place. 0 is the plain periodic box.
    """

    lx: float | None = None
    nx: int | None = None
    spinup: float = 3600.0
    record_every: int = 1
    cache_dir: str = "var/precursors"
    seed: int = 0
    shift: float = 0.0

    def __post_init__(self) -> None:
        _positive("inflow.precursor.lx", self.lx)
        _positive("inflow.precursor.shift", self.shift, allow_zero=True)
        if self.nx is not None and (self.nx < 4 or self.nx % 2):
            _fail("inflow.precursor.nx", f"must be an even integer >= 4, got {self.nx}")
        _positive("inflow.precursor.spinup", self.spinup, allow_zero=True)
        if self.record_every < 1:
            _fail("inflow.precursor.record_every", f"must be >= 1, got {self.record_every}")


@dataclass(frozen=True, kw_only=True)
class InflowMemberConfig:
    """One inflow realisation that a run advances for every yaw set (a batch member).

    The member sees the recorded precursor planes (and starts from its 3-D field) mirrored
    and then shifted in span. Both are exact symmetries of a neutral ABL without Coriolis
    force over a flat, spanwise-periodic domain, so each member is an equally likely inflow;
    a yaw set's power is the mean over its members.

    Attributes:
        shift: spanwise shift [m] of the planes (rounded to whole grid cells).
        mirror: mirror the planes about y = ly / 2 (y -> ly - y, v -> -v) before shifting.
            A mirrored member that yaws by theta is the mirror image of the recorded inflow
            meeting the mirrored layout at -theta: in the recorded inflow's frame its yaw's
            sign is flipped (`les_solver.physics.inflow.InflowMembers`).
    """

    shift: float = 0.0
    mirror: bool = False

    def __post_init__(self) -> None:
        _positive("inflow.members[].shift", self.shift, allow_zero=True)


@dataclass(frozen=True, kw_only=True)
class InflowConfig:
    """Inflow to the turbine domain through a fringe region at its downstream end.

    Attributes:
        kind: "uniform" (laminar speed), "precursor" (recorded ABL planes) or "periodic"
            (no fringe: the domain itself is the ABL, as in a precursor run).
        speed: uniform inflow speed [m/s] (and initial speed of uniform runs).
        fringe_start: start of the fringe as a fraction of lx.
        fringe_end: end of the fringe as a fraction of lx.
        fringe_rate: peak relaxation rate [1/s] of the fringe.
        precursor: precursor settings (kind "precursor").
        shift: kind "periodic" only: spanwise shift [m] of the streamwise-periodic copy,
            applied through a fringe that relaxes toward the shifted plane just upstream of
            it (see `PrecursorConfig.shift`); 0 is plain periodicity, without a fringe.
        members: the inflow realisations of kind "precursor" advanced for every yaw set
            (default: the recorded planes as they are).
    """

    kind: Literal["uniform", "precursor", "periodic"] = "uniform"
    speed: float = 8.0
    fringe_start: float = 0.85
    fringe_end: float = 1.0
    fringe_rate: float = 0.5
    precursor: PrecursorConfig = field(default_factory=PrecursorConfig)
    shift: float = 0.0
    members: tuple[InflowMemberConfig, ...] = (InflowMemberConfig(),)

    def __post_init__(self) -> None:
        _positive("inflow.speed", self.speed, allow_zero=True)
        if not 0.0 <= self.fringe_start < self.fringe_end <= 1.0:
            _fail(
                "inflow.fringe_start",
                "need 0 <= fringe_start < fringe_end <= 1, got "
                f"{self.fringe_start} and {self.fringe_end}",
            )
        _positive("inflow.fringe_rate", self.fringe_rate)
        _positive("inflow.shift", self.shift, allow_zero=True)
        if self.shift and self.kind != "periodic":
            _fail("inflow.shift", f"only applies to kind periodic (got kind {self.kind!r})")
        if not self.members:
            _fail("inflow.members", "needs at least one member (e.g. [{shift: 0.0}])")
        if self.kind != "precursor" and self.members != (InflowMemberConfig(),):
            _fail("inflow.members", f"only applies to kind precursor (got kind {self.kind!r})")


@dataclass(frozen=True, kw_only=True)
class TurbineConfig:
    """One actuator-disc turbine (meaning of each field: `les_solver.physics.turbines`).

    Attributes:
        x, y: rotor centre [m] in the horizontal plane.
        hub_height: hub height [m].
        diameter: rotor diameter [m].
        ct: thrust coefficient C_T (0 < C_T < 1); 0.75 when neither ct nor ct_prime is given.
        ct_prime: disc-velocity-based thrust coefficient C_T'; exclusive with ct.
        yaw_deg: yaw angle [deg].
    """

    x: float
    y: float
    hub_height: float = 90.0
    diameter: float = 126.0
    ct: float | None = None
    ct_prime: float | None = None
    yaw_deg: float = 0.0

    def __post_init__(self) -> None:
        if self.ct is not None and self.ct_prime is not None:
            _fail("turbines[].ct", "give ct or ct_prime, not both")
        if self.ct is None and self.ct_prime is None:
            object.__setattr__(self, "ct", 0.75)
        if self.ct is not None and not 0.0 < self.ct < 1.0:
            _fail("turbines[].ct", f"must be in (0, 1), got {self.ct}")
        _positive("turbines[].ct_prime", self.ct_prime)
        _positive("turbines[].hub_height", self.hub_height)
        _positive("turbines[].diameter", self.diameter)
        if not -90.0 < self.yaw_deg < 90.0:
            _fail("turbines[].yaw_deg", f"must be in (-90, 90) deg, got {self.yaw_deg}")


@dataclass(frozen=True, kw_only=True)
class OutputConfig:
    """What a run writes.

    Attributes:
        dir: output directory (the CLI's --out overrides it).
        sample_every: record diagnostics (power time series) every this many steps.
        checkpoint_every: write a resumable checkpoint of a run into ``OUT/checkpoint/``
            every this many seconds of simulated time [s] (0: never; `les_solver.io.checkpoints`).
        progress_every: report progress every this many seconds of wall time.
    """

    dir: str | None = None
    sample_every: int = 1
    checkpoint_every: float = 300.0
    progress_every: float = 10.0

    def __post_init__(self) -> None:
        if self.sample_every < 1:
            _fail("output.sample_every", f"must be >= 1, got {self.sample_every}")
        if self.checkpoint_every < 0:
            _fail("output.checkpoint_every", f"must be >= 0, got {self.checkpoint_every}")
        _positive("output.progress_every", self.progress_every)


@dataclass(frozen=True, kw_only=True)
class CaseConfig:
    """A whole LES case."""

    domain: DomainConfig
    grid: GridConfig
    time: TimeConfig
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    inflow: InflowConfig = field(default_factory=InflowConfig)
    turbines: tuple[TurbineConfig, ...] = ()
    output: OutputConfig = field(default_factory=OutputConfig)

    def __post_init__(self) -> None:
        if self.time.reference == "cached" and self.inflow.kind != "precursor":
            _fail(
                "time.reference",
                "cached needs inflow.kind: precursor (the stored reference is paired with "
                f"runs on the same recorded inflow), got inflow.kind {self.inflow.kind!r}",
            )
        for i, turbine in enumerate(self.turbines):
            key = f"turbines[{i}]"
            if not 0.0 <= turbine.x < self.domain.lx:
                _fail(f"{key}.x", f"must be inside [0, {self.domain.lx}) m, got {turbine.x}")
            if not 0.0 <= turbine.y < self.domain.ly:
                _fail(f"{key}.y", f"must be inside [0, {self.domain.ly}) m, got {turbine.y}")
            if turbine.hub_height + turbine.diameter / 2 >= self.domain.lz:
                _fail(
                    f"{key}.hub_height",
                    f"rotor top {turbine.hub_height + turbine.diameter / 2} m must be below "
                    f"domain.lz = {self.domain.lz} m",
                )

    @property
    def pressure_gradient(self) -> bool:
        """Whether the mean pressure gradient drives this case (resolves the None default)."""
        if self.physics.pressure_gradient is not None:
            return self.physics.pressure_gradient
        return self.inflow.kind in ("precursor", "periodic")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CaseConfig:
        """Build and validate a case from a plain dictionary (as read from YAML)."""
        return _build(cls, data, "")

    @classmethod
    def from_yaml(cls, source: str | Path) -> CaseConfig:
        """Build a case from a YAML file path or YAML text."""
        text = source
        where = "<text>"
        if isinstance(source, Path) or (isinstance(source, str) and "\n" not in source):
            path = Path(source)
            if not path.is_file():
                raise ConfigError(f"case file {path} does not exist")
            text, where = path.read_text(), str(path)
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ConfigError(f"{where}: not valid YAML: {exc}") from exc
        if not isinstance(data, dict):
            raise ConfigError(f"{where}: expected a mapping of sections, got {type(data).__name__}")
        try:
            return cls.from_dict(data)
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from exc

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (round-trips through `from_dict`)."""
        data = dataclasses.asdict(self)
        data["turbines"] = list(data["turbines"])
        return data

    def replace(self, **sections: Any) -> CaseConfig:
        """A copy with whole sections replaced (e.g. `turbines=...`)."""
        return dataclasses.replace(self, **sections)


def config_key(*parts: Any) -> str:
    """A short stable hash of plain data or config dataclasses (cache keys)."""
    plain = [dataclasses.asdict(p) if dataclasses.is_dataclass(p) else p for p in parts]
    blob = json.dumps(plain, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def _build(cls: type, data: Any, prefix: str) -> Any:
    """Recursively build dataclass `cls` from `data`, refusing unknown keys and bad types."""
    where = prefix.rstrip(".") or "case"
    if not isinstance(data, dict):
        _fail(where, f"expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        _fail(f"{prefix}{unknown[0]}", f"unknown key; known keys here: {sorted(fields)}")
    kwargs = {}
    for name, value in data.items():
        kwargs[name] = _convert(hints[name], value, f"{prefix}{name}")
    missing = [
        n
        for n, f in fields.items()
        if n not in kwargs
        and f.default is dataclasses.MISSING
        and f.default_factory is dataclasses.MISSING
    ]
    if missing:
        _fail(f"{prefix}{missing[0]}", "required key is missing")
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        if prefix.startswith("turbines["):
            # name the turbine's index instead of the generic `turbines[]`
            raise ConfigError(str(exc).replace("turbines[]", prefix.split(".")[0])) from exc
        raise


def _convert(hint: Any, value: Any, key: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _convert(inner, value, key)
    if origin is typing.Literal:
        if value not in args:
            _fail(key, f"must be one of {list(args)}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            _fail(key, f"expected a list, got {type(value).__name__}")
        return tuple(_convert(args[0], v, f"{key}[{i}]") for i, v in enumerate(value))
    if dataclasses.is_dataclass(hint):
        return _build(hint, value, f"{key}.")
    if hint is bool:
        if not isinstance(value, bool):
            _fail(key, f"expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            _fail(key, f"expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            _fail(key, f"expected a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            _fail(key, f"expected a string, got {value!r}")
        return value
    raise TypeError(f"{key}: unsupported config type {hint!r}")  # a bug in this module
