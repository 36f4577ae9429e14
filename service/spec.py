"""The study spec: what a user submits (REST body, ``cases/*.yaml``, ``mfbo run-local``).

A spec names the farm, the inflow, which turbines are yawed and within which bound, the
fidelities (lowest first) and the optimiser settings. It is validated completely on load: every
problem is reported as ``(path, message)``, e.g. ``("fidelities[1].wake_model", "unknown ...")``,
in one :class:`SpecError`.

Example (``cases/two_turbines_mf.yaml``)::

    name: two-turbines-mf
    seed: 0
    farm: {turbine: nrel_5MW, layout_x: [0.0, 882.0], layout_y: [0.0, 0.0]}
    inflow: {wind_speed: 8.2, wind_direction: 270.0, turbulence_intensity: 0.086}
    controls: {turbines: [0], yaw_bound: 40.0}
    fidelities:
      - {name: gauss, evaluator: floris, wake_model: gauss, initial_points: 6}
      - {name: gch, evaluator: floris, wake_model: gch, initial_points: 3}
    optimizer: {beta: 1.0, gamma: [8.0], tolerance_deg: 0.5, max_evaluations: {gch: 40}}
"""

from __future__ import annotations

import json
import math
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from service import evaluators

if TYPE_CHECKING:  # pragma: no cover
    from service.engine.problem import Problem

__all__ = [
    "ControlsSpec",
    "FarmSpec",
    "FidelitySpec",
    "FinishSpec",
    "InflowSpec",
    "OptimizerSpec",
    "SpecError",
    "StudySpec",
    "load_spec",
    "parsed_spec",
]

#: Two turbines closer than this [m] are reported as duplicates.
DUPLICATE_DISTANCE_M = 1.0

Name = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class SpecError(ValueError):
    """A study spec has problems; ``problems`` lists every one as ``(path, message)``.

    ``path`` is dotted with list indices, e.g. ``fidelities[0].wake_model``; ``""`` is the
    top level.
    """

    def __init__(self, problems: Sequence[tuple[str, str]], source: str | None = None):
        self.problems = [(str(p), str(m)) for p, m in problems]
        self.source = source
        where = f" in {source}" if source else ""
        lines = "\n".join(f"  {p or '<top level>'}: {m}" for p, m in self.problems)
        super().__init__(f"{len(self.problems)} problem(s) with the study spec{where}:\n{lines}")

    def to_list(self) -> list[dict[str, str]]:
        """The problems as ``[{"path": ..., "message": ...}]`` (for JSON error bodies)."""
        return [{"path": p, "message": m} for p, m in self.problems]


class _Problems(ValueError):
    """Carries several cross-field problems out of a pydantic validator."""

    def __init__(self, problems: list[tuple[str, str]]):
        self.problems = problems
        super().__init__("; ".join(f"{p}: {m}" for p, m in problems))


class FarmSpec(_Frozen):
    """Turbine type and layout.

    Attributes:
        turbine: FLORIS turbine library name (``nrel_5MW``: D = 126 m, hub 90 m).
        layout_x: turbine x positions [m]; x points east (downwind for 270 deg).
        layout_y: turbine y positions [m]; y points north.
    """

    turbine: str = "nrel_5MW"
    layout_x: list[Annotated[float, Field(ge=-1e6, le=1e6)]] = Field(min_length=1, max_length=1000)
    layout_y: list[Annotated[float, Field(ge=-1e6, le=1e6)]] = Field(min_length=1, max_length=1000)

    @model_validator(mode="after")
    def _check_layout(self) -> FarmSpec:
        problems: list[tuple[str, str]] = []
        turbines = _known_turbines()
        if turbines and self.turbine not in turbines:
            problems.append(
                (
                    "turbine",
                    f"unknown turbine {self.turbine!r}; expected one of {', '.join(turbines)}",
                )
            )
        nx, ny = len(self.layout_x), len(self.layout_y)
        if nx != ny:
            problems.append(
                ("layout_y", f"has {ny} positions but layout_x has {nx}; one (x, y) per turbine")
            )
        else:
            xy = np.column_stack([self.layout_x, self.layout_y])
            dist = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
            i, j = np.nonzero(np.triu(dist < DUPLICATE_DISTANCE_M, k=1))
            for a, b in zip(i.tolist(), j.tolist(), strict=True):
                problems.append(
                    (
                        f"layout_x[{b}]",
                        f"turbine {b} at ({xy[b, 0]:g}, {xy[b, 1]:g}) m duplicates turbine {a} "
                        f"(closer than {DUPLICATE_DISTANCE_M:g} m)",
                    )
                )
        if problems:
            raise _Problems(problems)
        return self

    @property
    def n_turbines(self) -> int:
        """Number of turbines in the layout."""
        return len(self.layout_x)


def _known_turbines() -> list[str]:
    """Turbine names a farm may use (FLORIS's turbine library)."""
    from service.evaluators.floris import available_turbines

    return available_turbines()


class InflowSpec(_Frozen):
    """Uniform inflow at hub height.

    Attributes:
        wind_speed: hub-height wind speed [m/s].
        wind_direction: meteorological direction the wind comes from [deg]; 270 = westerly.
        turbulence_intensity: ambient turbulence intensity [-] (0.086 = 8.6 %).
    """

    wind_speed: float = Field(8.2, gt=0.0, le=40.0)
    wind_direction: float = Field(270.0, ge=0.0, lt=360.0)
    turbulence_intensity: float = Field(0.086, gt=0.0, le=0.5)


class ControlsSpec(_Frozen):
    """Which turbines are yawed, and within which symmetric bound.

    Attributes:
        turbines: indices (0-based, layout order) of the yawed turbines; the others stay at 0.
        yaw_bound: theta_b [deg]: each controlled yaw is in [-theta_b, theta_b], 0 < theta_b <= 90.
    """

    turbines: list[Annotated[int, Field(ge=0)]] = Field(min_length=1, max_length=1000)
    yaw_bound: float = Field(40.0, gt=0.0, le=90.0)

    @model_validator(mode="after")
    def _check_unique(self) -> ControlsSpec:
        seen: set[int] = set()
        problems = []
        for k, t in enumerate(self.turbines):
            if t in seen:
                problems.append((f"turbines[{k}]", f"turbine {t} is listed twice"))
            seen.add(t)
        if problems:
            raise _Problems(problems)
        return self


#: ``FidelitySpec.repeat_tolerance_deg``'s default for the ``les`` evaluator [deg]
LES_REPEAT_TOLERANCE_DEG = 0.01


class FidelitySpec(_Frozen):
    """One fidelity of the study (an evaluator plus its settings).

    Attributes:
        name: unique name, used in ``optimizer.max_evaluations`` and in results.
        evaluator: registry name of the evaluator (``floris``, ``les``, ``external``).
        wake_model: FLORIS wake model (``floris`` evaluator only).
        case: LES case id (``les`` evaluator only): a case file of the server's registry
            (``MFBO_LES_CASE_DIR``, by default the cases shipped in ``les_solver/examples``),
            e.g. ``two_turbines_d8``; never a path.
        initial_points: Latin-hypercube points at this fidelity before BO starts.
        cost: relative cost of one evaluation (core seconds or any consistent unit).
        noise: observation noise standard deviation [W] if known; ``None`` lets the engine
            decide (FLORIS is deterministic, LES is not).
        max_in_flight: how many evaluations of this fidelity may run at once.
        options: evaluator-specific settings (e.g. LES ranks); checked by the evaluator.
        repeat_tolerance_deg: a proposal this close to a succeeded evaluation of this
            fidelity [deg, norm / number of controlled turbines] is not run again: it is
            recorded as a repeat of it, with its result, at no cost (:meth:`repeat_tolerance`).
            For evaluators that give one input the same output: FLORIS, and the LES on one
            precursor, whose re-run is the same realisation of its inflow (session 10's
            D/8 study re-ran 12.1265 deg at 12.1263 deg twice and got its gain to 5 digits).
            ``None``: the evaluator's default, 0.01 deg for ``les`` and off (0) for the rest.
    """

    name: Name
    evaluator: str = "floris"
    wake_model: str | None = None
    case: Name | None = None
    initial_points: int = Field(3, ge=0, le=2000)
    cost: float = Field(1.0, gt=0.0)
    noise: float | None = Field(None, gt=0.0)
    max_in_flight: int = Field(1, ge=1, le=10000)
    options: dict[str, Any] = Field(default_factory=dict)
    repeat_tolerance_deg: float | None = Field(None, ge=0.0, le=90.0)

    def repeat_tolerance(self) -> float:
        """``repeat_tolerance_deg``, or its default for the evaluator: 0.01 deg for the LES
        (round-off for the gain: at most 0.004 % of P0 where the D/8 gain curve is steepest,
        about 0.35 % per degree beyond 25 deg, against a paired SE of 0.25 %), 0 (never a
        repeat) otherwise: a FLORIS evaluation costs milliseconds, and an external
        evaluator's noise may be independent between runs (a repeat would then be news)."""
        if self.repeat_tolerance_deg is not None:
            return self.repeat_tolerance_deg
        return LES_REPEAT_TOLERANCE_DEG if self.evaluator == "les" else 0.0

    @model_validator(mode="after")
    def _check_options_finite(self) -> FidelitySpec:
        bad = _non_finite_paths(self.options, "options")
        if bad:
            raise _Problems(bad)
        return self


class FinishSpec(_Frozen):
    """The finishing phase after the lambda criterion is met (``optimizer.finish``).

    The paper stops at lambda; on the Horns Rev row that leaves the best point 0.1-0.3 % of
    gain short of the optimum (bench/wake_steering.py row). Instead, highest-fidelity points
    are then proposed at the argmax of ``mu_M + beta * sigma_M`` until two consecutive ones
    differ by less than ``tolerance_deg`` or ``evaluations`` were proposed. The same for
    single- and multi-fidelity studies; the points count in every budget.

    Attributes:
        evaluations: most finishing evaluations; 0 turns the phase off (stop at lambda).
        beta: exploration weight of the finishing UCB (0: the posterior mean's argmax).
        tolerance_deg: the phase's lambda [deg, norm / number of controlled turbines];
            ``None`` for ``optimizer.tolerance_deg / 10``.
    """

    evaluations: int = Field(30, ge=0, le=1_000_000)
    beta: float = Field(1.0, ge=0.0, le=1e3)
    tolerance_deg: float | None = Field(None, gt=0.0, le=90.0)


class OptimizerSpec(_Frozen):
    """BO settings (DESIGN.md section 2).

    Attributes:
        beta: UCB exploration weight at the highest fidelity, beta_M.
        gamma: one factor per non-highest fidelity, lowest first: beta_m = gamma_m * beta_M.
        tolerance_deg: lambda [deg]: stop when two consecutive highest-fidelity points differ
            by less than this (norm divided by the number of controlled turbines).
        max_evaluations: per-fidelity evaluation budgets, by fidelity name.
        max_cost: total cost budget (sum of fidelity costs), or ``None``.
        mode: ``sequential`` (the paper's loop, one evaluation at a time) or ``async``.
        batch_size: most candidates proposed per step in ``async`` mode; ``None`` (the
            default) fills every fidelity's free ``max_in_flight`` slots.
        kernel: GP kernel, ``matern52`` or ``rbf`` (ARD).
        nested: whether higher-fidelity initial points are a subset of lower-fidelity ones.
        finish: the finishing phase after lambda (:class:`FinishSpec`).
        strategy: the engine's search strategy (``service.engine.strategies``): ``auto``,
            ``gp`` (one GP / NARGP over every yaw) or ``wake_sweep`` (per-turbine powers over
            wake cones; for whole farms).
        max_failed: evaluations that may fail for good (after their retries, e.g. an LES that
            diverged) while the study goes on without them; one more fails the study. A
            failed zero-yaw baseline always fails it (the gain has no reference).
        mirror: ``auto``: where every fidelity's evaluations declare the same mirror
            symmetry (the LES on a case with mirrored inflow members whose layout maps onto
            itself), the surrogate is symmetric under it, so each evaluation informs its
            mirror image (``service.loop.study_mirror``); ``off``: never. Mirror images are
            taken as repeats either way (``repeat_tolerance_deg``).
    """

    beta: float = Field(1.0, gt=0.0, le=1e3)
    gamma: list[Annotated[float, Field(gt=0.0, le=1e3)]] = Field(default_factory=list)
    tolerance_deg: float = Field(0.5, gt=0.0, le=90.0)
    max_evaluations: dict[str, Annotated[int, Field(ge=1, le=1_000_000)]] = Field(
        default_factory=dict
    )
    max_cost: float | None = Field(None, gt=0.0)
    mode: Literal["sequential", "async"] = "sequential"
    batch_size: int | None = Field(None, ge=1, le=1000)
    kernel: Literal["matern52", "rbf"] = "matern52"
    nested: bool = True
    finish: FinishSpec = Field(default_factory=FinishSpec)
    strategy: Literal["auto", "gp", "wake_sweep"] = "auto"
    max_failed: int = Field(3, ge=0, le=10_000)
    mirror: Literal["auto", "off"] = "auto"


class StudySpec(_Frozen):
    """A whole study. Frozen; build with :func:`load_spec` or ``StudySpec.model_validate``."""

    name: str = Field(min_length=1, max_length=200)
    seed: int = Field(0, ge=0, le=2**32 - 1)
    farm: FarmSpec
    inflow: InflowSpec = Field(default_factory=InflowSpec)
    controls: ControlsSpec
    fidelities: list[FidelitySpec] = Field(min_length=1, max_length=8)
    optimizer: OptimizerSpec = Field(default_factory=OptimizerSpec)

    @model_validator(mode="after")
    def _check_cross_fields(self) -> StudySpec:
        problems: list[tuple[str, str]] = []
        n = self.farm.n_turbines
        for k, t in enumerate(self.controls.turbines):
            if t >= n:
                problems.append(
                    (
                        f"controls.turbines[{k}]",
                        f"turbine index {t} is out of range; the layout has {n} turbines (0..{n - 1})",
                    )
                )
        names = [f.name for f in self.fidelities]
        for k, f in enumerate(self.fidelities):
            if f.name in names[:k]:
                problems.append((f"fidelities[{k}].name", f"duplicate fidelity name {f.name!r}"))
            problems.extend(
                (f"fidelities[{k}].{p}" if p else f"fidelities[{k}]", m)
                for p, m in _evaluator_problems(self, f)
            )
            if k < len(self.fidelities) - 1 and f.initial_points < 1:
                problems.append(
                    (
                        f"fidelities[{k}].initial_points",
                        "must be at least 1 below the highest fidelity (the surrogate of every "
                        "level needs data)",
                    )
                )
        expected = len(self.fidelities) - 1
        if len(self.optimizer.gamma) != expected:
            problems.append(
                (
                    "optimizer.gamma",
                    f"has {len(self.optimizer.gamma)} value(s); expected {expected}, one per "
                    "fidelity below the highest, lowest first",
                )
            )
        for key in self.optimizer.max_evaluations:
            if key not in names:
                problems.append(
                    (
                        f"optimizer.max_evaluations.{key}",
                        f"no fidelity named {key!r}; fidelities are {', '.join(names)}",
                    )
                )
        if problems:
            raise _Problems(problems)
        return self

    # ----------------------------------------------------------------- accessors
    @property
    def n_turbines(self) -> int:
        """Number of turbines in the farm."""
        return self.farm.n_turbines

    @property
    def dim(self) -> int:
        """Number of controlled yaw angles, d."""
        return len(self.controls.turbines)

    @property
    def highest(self) -> FidelitySpec:
        """The highest fidelity (the last one)."""
        return self.fidelities[-1]

    def fidelity(self, name: str) -> FidelitySpec:
        """The fidelity called ``name``.

        Raises:
            KeyError: no such fidelity (the message lists the names).
        """
        for f in self.fidelities:
            if f.name == name:
                return f
        raise KeyError(
            f"no fidelity named {name!r}; fidelities are {[f.name for f in self.fidelities]}"
        )

    def fidelity_index(self, name: str) -> int:
        """Level of fidelity ``name`` (0 = lowest)."""
        return self.fidelities.index(self.fidelity(name))

    def full_yaw(self, x: Sequence[float] | np.ndarray) -> np.ndarray:
        """Expand controlled yaws to every turbine; uncontrolled turbines stay at 0 deg.

        Args:
            x: (d,) or (n, d) controlled yaw angles [deg], in ``controls.turbines`` order.

        Returns:
            (n_turbines,) or (n, n_turbines) yaw angles [deg].

        Raises:
            ValueError: the last dimension of ``x`` is not d.
        """
        x = np.asarray(x, dtype=float)
        if x.shape[-1:] != (self.dim,) or x.ndim > 2:
            raise ValueError(
                f"expected (d,) or (n, d) yaw angles with d = {self.dim} controlled turbines, "
                f"got shape {x.shape}"
            )
        full = np.zeros(x.shape[:-1] + (self.n_turbines,))
        full[..., list(self.controls.turbines)] = x
        return full

    def to_problem(self, seed: int | None = None) -> Problem:
        """The engine's :class:`~service.engine.problem.Problem` for this study.

        Args:
            seed: overrides ``spec.seed`` when given.
        """
        from service.engine.problem import FidelityConfig, Problem

        gammas = [*self.optimizer.gamma, 1.0]
        fidelities = tuple(
            FidelityConfig(
                name=f.name,
                cost=f.cost,
                noise=f.noise,
                gamma=float(gammas[k]),
                initial_points=f.initial_points,
                max_in_flight=f.max_in_flight,
                max_evaluations=self.optimizer.max_evaluations.get(f.name),
            )
            for k, f in enumerate(self.fidelities)
        )
        bound = self.controls.yaw_bound
        return Problem(
            lower=(-bound,) * self.dim,
            upper=(bound,) * self.dim,
            fidelities=fidelities,
            beta=self.optimizer.beta,
            tolerance_deg=self.optimizer.tolerance_deg,
            max_cost=self.optimizer.max_cost,
            kernel=self.optimizer.kernel,
            seed=self.seed if seed is None else int(seed),
            nested=self.optimizer.nested,
            finish_evaluations=self.optimizer.finish.evaluations,
            finish_beta=self.optimizer.finish.beta,
            finish_tolerance_deg=self.optimizer.finish.tolerance_deg,
            # the farm's geometry, for the engine's layout-aware strategies (wake sweep)
            layout=tuple(zip(self.farm.layout_x, self.farm.layout_y, strict=True)),
            controlled=tuple(self.controls.turbines),
            wind_direction=self.inflow.wind_direction,
            rotor_diameter=_rotor_diameter(self.farm.turbine),
            strategy=self.optimizer.strategy,
        )

    def to_yaml(self) -> str:
        """The spec as YAML text (round-trips through :func:`load_spec`)."""
        return yaml.safe_dump(self.model_dump(mode="json"), sort_keys=False)


def _rotor_diameter(turbine: str) -> float:
    """Rotor diameter [m] of a FLORIS library turbine (126 m, the NREL 5MW's, if not found)."""
    import importlib.util

    floris = importlib.util.find_spec("floris")
    if floris is None or not floris.submodule_search_locations:
        return 126.0
    path = Path(next(iter(floris.submodule_search_locations))) / "turbine_library"
    path = path / f"{turbine}.yaml"
    if not path.is_file():
        return 126.0
    return float(yaml.safe_load(path.read_text()).get("rotor_diameter", 126.0))


def _evaluator_problems(spec: StudySpec, fidelity: FidelitySpec) -> list[tuple[str, str]]:
    """Problems of one fidelity: unknown evaluator, or what the evaluator itself objects to."""
    names = evaluators.evaluator_names()
    if fidelity.evaluator not in names:
        return [
            (
                "evaluator",
                f"unknown evaluator {fidelity.evaluator!r}; expected one of {', '.join(names)}",
            )
        ]
    try:
        ev = evaluators.get_evaluator(fidelity.evaluator)
    except evaluators.EvaluatorUnavailable:
        # Known name whose module is not importable here (e.g. the LES on a web-only host):
        # the spec is still well-formed; running it reports the missing evaluator.
        return []
    check = getattr(ev, "check_fidelity", None)
    return list(check(spec, fidelity)) if check is not None else []


def _path(loc: Sequence[int | str]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out


def _translate(exc: ValidationError) -> list[tuple[str, str]]:
    problems: list[tuple[str, str]] = []
    for err in exc.errors():
        loc = [p for p in err["loc"] if not (isinstance(p, str) and p.startswith("function-"))]
        base = _path(loc)
        cause = (err.get("ctx") or {}).get("error")
        if isinstance(cause, _Problems):
            for sub, msg in cause.problems:
                problems.append((f"{base}.{sub}" if base else sub, msg))
            continue
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key (check the spelling; see service/spec.py for the fields)"
        elif err["type"] == "missing":
            msg = "required field is missing"
        elif err["type"] == "finite_number":
            msg = f"must be a finite number, got {err.get('input')!r}"
        problems.append((base, msg))
    return problems


def load_spec(source: str | Path | Mapping[str, Any] | StudySpec) -> StudySpec:
    """Load and validate a study spec.

    Args:
        source: a path to a YAML/JSON file, YAML/JSON text, a dict, or a ``StudySpec``.

    Returns:
        The validated, frozen spec.

    Raises:
        SpecError: every problem found, each as ``(path, message)``; also for unreadable files
            and malformed YAML.
    """
    if isinstance(source, StudySpec):
        return source
    origin: str | None = None
    if isinstance(source, Path) or (
        isinstance(source, str)
        and "\n" not in source
        and source.endswith((".yaml", ".yml", ".json"))
    ):
        origin = str(source)
        try:
            text = Path(source).read_text()
        except OSError as exc:
            raise SpecError([("", f"cannot read spec file: {exc}")], origin) from None
        source = text
    if isinstance(source, str):
        try:
            data = parse_yaml(source)
        except SpecError as exc:
            raise SpecError(exc.problems, origin) from None
    else:
        data = source
    if not isinstance(data, Mapping):
        raise SpecError(
            [("", f"expected a mapping of study fields, got {type(data).__name__}")], origin
        )
    size = len(json.dumps(data, default=str))
    if size > MAX_SPEC_CHARS:
        raise SpecError(
            [("", f"the spec is {size} characters as JSON, over the {MAX_SPEC_CHARS} limit")],
            origin,
        )
    try:
        return StudySpec.model_validate(dict(data))
    except ValidationError as exc:
        raise SpecError(_dedupe(_translate(exc)), origin) from None


#: largest spec, as JSON once parsed [characters]: far above any real farm (80 turbines
#: with every option is about 10 kB), far below what would slow the database
MAX_SPEC_CHARS = 200_000


def parse_yaml(text: str) -> Any:
    """YAML (or JSON) text of a spec as data, refusing anchors and aliases.

    A spec never needs them, and nested aliases expand exponentially (a 561-byte body grew
    to 58 MB): they are refused before anything is built.

    Raises:
        SpecError: not valid YAML, or it uses anchors or aliases.
    """
    try:
        for event in yaml.parse(text, Loader=yaml.SafeLoader):
            if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None):
                mark = event.start_mark
                raise SpecError(
                    [
                        (
                            "",
                            f"YAML anchors and aliases are not accepted in a spec (line "
                            f"{mark.line + 1}, column {mark.column + 1}): write the values out",
                        )
                    ]
                )
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SpecError([("", f"not valid YAML/JSON: {exc}")]) from None


def parsed_spec(spec_json: Mapping[str, Any]) -> StudySpec:
    """A stored spec (a study's ``spec`` column, validated when the study was made), cached.

    Parsed once per process and spec: validating a spec, its layout and turbine checks
    included, costs about a millisecond, and every scheduling step and evaluator batch needs
    it. Keyed by the spec's content, not the study id, which SQLite may reuse after a delete.
    """
    key = json.dumps(spec_json, sort_keys=True)
    spec = _PARSED.get(key)
    if spec is None:
        spec = StudySpec.model_validate(dict(spec_json))  # frozen: safe to share
        _PARSED[key] = spec
        while len(_PARSED) > _PARSED_CACHE_SIZE:
            _PARSED.popitem(last=False)
    return spec


_PARSED_CACHE_SIZE = 128
_PARSED: OrderedDict[str, StudySpec] = OrderedDict()


def _non_finite_paths(data: Any, prefix: str = "") -> list[tuple[str, str]]:
    """Paths of NaN / infinite numbers (YAML's .nan / .inf) anywhere in ``data``."""
    out: list[tuple[str, str]] = []
    if isinstance(data, float) and not math.isfinite(data):
        out.append((prefix, f"must be a finite number, got {data!r}"))
    elif isinstance(data, Mapping):
        for k, v in data.items():
            out.extend(_non_finite_paths(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(data, list | tuple):
        for i, v in enumerate(data):
            out.extend(_non_finite_paths(v, f"{prefix}[{i}]"))
    return out


def _dedupe(problems: list[tuple[str, str]]) -> list[tuple[str, str]]:
    seen: set[tuple[str, str]] = set()
    return [p for p in problems if not (p in seen or seen.add(p))]
