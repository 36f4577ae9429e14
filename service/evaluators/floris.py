"""FLORIS v4 wake models as low-fidelity evaluators.

Wake models are selected by name through :data:`WAKE_MODELS`, each a set of overrides of FLORIS's
own default (GCH) configuration, following the example inputs FLORIS ships for that model.

A :class:`floris.FlorisModel` is built once per (turbine, layout, inflow, wake model) and kept in
a small cache. ``n`` yaw sets are evaluated with **one** ``set``/``run`` call: the inflow is
repeated ``n`` times (one FLORIS "findex" condition per yaw set), so the fixed overhead of a call
(tens of ms) is paid once per batch instead of once per yaw set.

Yaw sign convention: we keep FLORIS's. Yaw angles are in degrees, relative to the wind
direction; a positive yaw deflects the wake towards +y (to the left looking downstream; north
for a westerly wind of 270 deg). ``tests/evaluators/test_floris.py`` checks this, so the LES
(and anything else plugged in as a fidelity) can be held to the same convention.
"""

from __future__ import annotations

import copy
import importlib.util
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from service.evaluators import EvaluationResult, register_evaluator, results_from_powers

if TYPE_CHECKING:  # pragma: no cover
    from floris import FlorisModel

    from service.spec import FidelitySpec, StudySpec

__all__ = [
    "WAKE_MODELS",
    "FlorisEvaluator",
    "WakeModel",
    "available_turbines",
    "build_model",
    "turbine_powers",
]


@dataclass(frozen=True)
class WakeModel:
    """A FLORIS wake-model configuration: overrides of FLORIS's default ``wake`` section.

    Attributes:
        name: the ``wake_model`` value in a study spec.
        description: one line for humans.
        model_strings: velocity / deflection / turbulence / combination model names.
        secondary_steering: FLORIS ``enable_secondary_steering``.
        yaw_added_recovery: FLORIS ``enable_yaw_added_recovery``.
        transverse_velocities: FLORIS ``enable_transverse_velocities``.
        turbulence_parameters: overrides of ``wake_turbulence_parameters`` (per model).
    """

    name: str
    description: str
    model_strings: dict[str, str]
    secondary_steering: bool = False
    yaw_added_recovery: bool = False
    transverse_velocities: bool = False
    turbulence_parameters: dict[str, dict[str, float]] | None = None

    def apply(self, wake: dict[str, Any]) -> dict[str, Any]:
        """Return a copy of FLORIS's ``wake`` configuration section with this model applied."""
        wake = copy.deepcopy(wake)
        wake["model_strings"].update(self.model_strings)
        wake["enable_secondary_steering"] = self.secondary_steering
        wake["enable_yaw_added_recovery"] = self.yaw_added_recovery
        wake["enable_transverse_velocities"] = self.transverse_velocities
        wake["enable_active_wake_mixing"] = False
        for model, params in (self.turbulence_parameters or {}).items():
            wake.setdefault("wake_turbulence_parameters", {}).setdefault(model, {}).update(params)
        return wake


def _strings(velocity: str, deflection: str, turbulence: str, combination: str) -> dict[str, str]:
    return {
        "velocity_model": velocity,
        "deflection_model": deflection,
        "turbulence_model": turbulence,
        "combination_model": combination,
    }


WAKE_MODELS: dict[str, WakeModel] = {
    model.name: model
    for model in (
        WakeModel(
            "jensen",
            "Jensen top-hat velocity deficit with Jimenez deflection",
            _strings("jensen", "jimenez", "crespo_hernandez", "sosfs"),
        ),
        WakeModel(
            "gauss",
            "Gaussian velocity deficit and deflection, no secondary effects",
            _strings("gauss", "gauss", "crespo_hernandez", "sosfs"),
        ),
        WakeModel(
            "gch",
            "Gauss-curl hybrid: Gauss + secondary steering + yaw-added recovery",
            _strings("gauss", "gauss", "crespo_hernandez", "sosfs"),
            secondary_steering=True,
            yaw_added_recovery=True,
            transverse_velocities=True,
        ),
        WakeModel(
            "cc",
            "Cumulative-curl Gaussian deficit with GCH secondary effects",
            _strings("cc", "gauss", "crespo_hernandez", "sosfs"),
            secondary_steering=True,
            yaw_added_recovery=True,
            transverse_velocities=True,
            turbulence_parameters={
                "crespo_hernandez": {
                    "initial": 0.01,
                    "constant": 0.9,
                    "ai": 0.83,
                    "downstream": -0.25,
                }
            },
        ),
        WakeModel(
            "turbopark",
            "TurbOPark deficit (FLORIS's first implementation; the newer turboparkgauss has "
            "no deflection), Gauss deflection (FLORIS warns it is not fully validated), "
            "FLS superposition",
            _strings("turbopark", "gauss", "crespo_hernandez", "fls"),
        ),
        WakeModel(
            "empirical_gauss",
            "Empirical Gaussian deficit and deflection with wake-induced mixing",
            _strings("empirical_gauss", "empirical_gauss", "wake_induced_mixing", "sosfs"),
            yaw_added_recovery=True,
        ),
    )
}


def available_turbines() -> list[str]:
    """Names of the turbines in FLORIS's turbine library (found without importing FLORIS)."""
    spec = importlib.util.find_spec("floris")
    if spec is None or not spec.submodule_search_locations:
        return []
    library = Path(next(iter(spec.submodule_search_locations))) / "turbine_library"
    return sorted(p.stem for p in library.glob("*.yaml"))


def build_model(
    turbine: str,
    layout_x: tuple[float, ...],
    layout_y: tuple[float, ...],
    wake_model: str,
) -> FlorisModel:
    """Build a FlorisModel for a farm and a wake model (inflow is set per evaluation).

    Args:
        turbine: FLORIS turbine library name (e.g. ``nrel_5MW``).
        layout_x: turbine x positions [m] (x points east; wind from 270 deg blows along +x).
        layout_y: turbine y positions [m].
        wake_model: a key of :data:`WAKE_MODELS`.

    Raises:
        KeyError: unknown wake model (the message lists the known ones).
    """
    from floris import FlorisModel

    try:
        model = WAKE_MODELS[wake_model]
    except KeyError:
        raise KeyError(
            f"unknown FLORIS wake model {wake_model!r}; expected one of {', '.join(WAKE_MODELS)}"
        ) from None
    config = FlorisModel.get_defaults()
    config["name"] = f"mfbo-{wake_model}"
    config["logging"]["console"]["enable"] = False
    config["wake"] = model.apply(config["wake"])
    config["farm"]["layout_x"] = list(layout_x)
    config["farm"]["layout_y"] = list(layout_y)
    config["farm"]["turbine_type"] = [turbine]
    # One placeholder condition so the model is complete; real inflow comes with each batch.
    config["flow_field"]["wind_speeds"] = [8.0]
    config["flow_field"]["wind_directions"] = [270.0]
    config["flow_field"]["turbulence_intensities"] = [0.06]
    return FlorisModel(config)


def turbine_powers(
    fm: FlorisModel,
    yaw_sets: np.ndarray,
    wind_speed: float,
    wind_direction: float,
    turbulence_intensity: float,
    same_conditions: bool = False,
) -> np.ndarray:
    """Per-turbine power of ``n`` yaw sets in one batched FLORIS run.

    Args:
        fm: a model from :func:`build_model` (modified in place: its conditions and yaws).
        yaw_sets: (n, n_turbines) yaw angles [deg], FLORIS sign convention.
        wind_speed: hub-height wind speed [m/s].
        wind_direction: meteorological wind direction [deg] (270 = from the west).
        turbulence_intensity: ambient turbulence intensity [-] (0.086 = 8.6 %).
        same_conditions: the caller knows ``fm`` was last run with the same ``n`` and inflow;
            then only the yaws are set, skipping FLORIS's re-initialisation (most of the
            fixed cost of a small call). Results are identical either way.

    Returns:
        (n, n_turbines) powers [W].
    """
    yaw_sets = np.ascontiguousarray(yaw_sets, dtype=float)
    n = yaw_sets.shape[0]
    conditions = (n, float(wind_speed), float(wind_direction), float(turbulence_intensity))
    if same_conditions:
        fm.set_operation(yaw_angles=yaw_sets)
    else:
        fm.set(
            wind_speeds=np.full(n, conditions[1]),
            wind_directions=np.full(n, conditions[2]),
            turbulence_intensities=np.full(n, conditions[3]),
            yaw_angles=yaw_sets,
        )
    fm.run()
    return np.asarray(fm.get_turbine_powers(), dtype=float)


@register_evaluator("floris")
class FlorisEvaluator:
    """Evaluates a study fidelity with a FLORIS wake model, all yaw sets in one call."""

    name = "floris"
    cache_size = 16

    def __init__(self) -> None:
        self._models: OrderedDict[tuple[Any, ...], FlorisModel] = OrderedDict()
        # model key -> (n, wind speed, direction, TI) it was last run with
        self._last_conditions: dict[tuple[Any, ...], tuple[float, ...]] = {}
        self._lock = threading.Lock()

    def check_fidelity(self, spec: StudySpec, fidelity: FidelitySpec) -> list[tuple[str, str]]:
        """A FLORIS fidelity needs a known ``wake_model`` and no LES case."""
        problems: list[tuple[str, str]] = []
        if fidelity.wake_model is None:
            problems.append(
                ("wake_model", f"required for evaluator 'floris'; one of {', '.join(WAKE_MODELS)}")
            )
        elif fidelity.wake_model not in WAKE_MODELS:
            problems.append(
                (
                    "wake_model",
                    f"unknown FLORIS wake model {fidelity.wake_model!r}; "
                    f"expected one of {', '.join(WAKE_MODELS)}",
                )
            )
        if fidelity.case is not None:
            problems.append(("case", "only LES fidelities take a case file; remove it"))
        return problems

    @staticmethod
    def _key(spec: StudySpec, fidelity: FidelitySpec) -> tuple[Any, ...]:
        farm = spec.farm
        return (farm.turbine, tuple(farm.layout_x), tuple(farm.layout_y), fidelity.wake_model)

    def model_for(self, spec: StudySpec, fidelity: FidelitySpec) -> FlorisModel:
        """The cached FlorisModel for this study's farm and the fidelity's wake model.

        Callers that change the returned model's conditions themselves should take a
        ``copy()`` of it: the evaluator assumes it alone sets them.
        """
        key = self._key(spec, fidelity)
        fm = self._models.get(key)
        if fm is None:
            fm = build_model(spec.farm.turbine, key[1], key[2], str(fidelity.wake_model))
            self._models[key] = fm
            while len(self._models) > self.cache_size:
                old, _ = self._models.popitem(last=False)
                self._last_conditions.pop(old, None)
        else:
            self._models.move_to_end(key)
        return fm

    def evaluate(
        self, spec: StudySpec, fidelity: FidelitySpec, yaw_sets: np.ndarray
    ) -> list[EvaluationResult]:
        """Evaluate ``yaw_sets`` ((n, n_turbines) [deg]) in one FLORIS run.

        Returns:
            One :class:`EvaluationResult` per yaw set; the batch's wall time is shared equally.

        Raises:
            ValueError: ``yaw_sets`` is not (n, n_turbines) or holds non-finite angles.
        """
        yaw_sets = np.asarray(yaw_sets, dtype=float)
        if yaw_sets.ndim == 1:
            yaw_sets = yaw_sets[None, :]
        n_turbines = spec.n_turbines
        if yaw_sets.ndim != 2 or yaw_sets.shape[1] != n_turbines:
            raise ValueError(
                f"yaw_sets must be (n, {n_turbines}) for study {spec.name!r}, "
                f"got shape {yaw_sets.shape}"
            )
        if not np.isfinite(yaw_sets).all():
            raise ValueError("yaw_sets contain NaN or infinite angles")
        if len(yaw_sets) == 0:
            return []
        start, cpu_start = time.perf_counter(), time.process_time()
        inflow = spec.inflow
        conditions = (
            len(yaw_sets),
            float(inflow.wind_speed),
            float(inflow.wind_direction),
            float(inflow.turbulence_intensity),
        )
        with self._lock:
            key = self._key(spec, fidelity)
            fm = self.model_for(spec, fidelity)
            powers = turbine_powers(
                fm,
                yaw_sets,
                *conditions[1:],
                same_conditions=self._last_conditions.get(key) == conditions,
            )
            self._last_conditions[key] = conditions
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
        extra = {"wake_model": fidelity.wake_model, "batch_size": len(yaw_sets), "batch_wall": wall}
        return results_from_powers(powers, wall_time=wall, core_seconds=cpu, extra=extra)
