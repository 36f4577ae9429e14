"""Multi-fidelity GCH -> LES against single-fidelity LES BO, on a stand-in for the LES.

The issue's target (MF reaches at least 95 % of the single-fidelity LES gain with at most half
its LES runs) was measured once on the real LES (bench/les_study_service.py, hours per arm).
One pair of studies on one precursor realisation says little about a rule of the engine, so
this runs many pairs on a stand-in that has what makes the LES hard for MF:

* it is mirror-symmetric, as the LES with mirrored inflow members is, where GCH is not (its
  secondary steering: +0.675 % at +12.5 deg, +0.268 % at -12.5 deg on two turbines 7D
  apart), so it is built on GCH's mirror average ``m(x) = (g_GCH(x) + g_GCH(-x)) / 2``;
* its optimum is not GCH's, and it loses more than GCH at large yaw: its gain is
  ``a * m(s x) - c * sum_i max(0, |s x_i| - k) ** 2`` (``--scale a``, ``--warp s``,
  ``--tail c``, ``--knee k``). The defaults are a fit (within about one SE everywhere) to the
  D/8 LES's measured gains: +0.33, +0.40, +0.40, +0.007 and -1.10 % at 10, 12.5, 15, 20 and
  25 deg (bench/records/gain_d8_session13.json) and -2.35 and -5.31 % at 28.3 and 35.8 deg
  (session 10's MF arm). Its two-turbine peak is then 13.75 deg at +0.426 %, against GCH's
  12.48 deg at +0.675 %, and it is -8.7 % at 40 deg (GCH: -7.7 %);
* it is a paired gain over a zero-yaw reference, with a known standard error growing with the
  yaw like the D/8 LES's (``se(x) = 0.066 % * (|x| / 10 deg) ** 1.58``: 0.066 % at 10 deg,
  0.28 % at 25 deg; measured: 0.066, 0.125, 0.19 and 0.28 % at 10, 15, 20 and 25 deg), reported as ``gain_se_relative``;
* its error is one realisation: a smooth random function of the yaw set (random Fourier
  features, length scale ``--length`` deg), mirror-symmetric (the LES with mirrored inflow
  members) and the same at every run of a point, so a re-run is a repeat;
* it declares the mirror symmetry (``mirror_turbines``) and has the LES's repeat tolerance.

Per realisation (``--realisations``; the study seed follows it) and case, both arms run
through ``service.runner.run_local`` with the specs of the real arms (bench/records/
study_mf_session10.json and study_sf_session14.json: GCH 6 initial points, LES 3 and the
baseline, at most 7 LES evaluations for MF and 20 for SF). Each arm's result is the
noise-free gain of its recommendation (``service.loop.recommend``), the evaluations and the
LES runs (evaluations less repeats) it spent. Printed: per case the median and worst MF / SF
gain ratio, how many realisations reach 0.95, and the runs ratio.

    .venv/bin/python bench/mf_vs_sf.py [--realisations 0 1 2 3 4 5] [--cases row2 row3] \
        [--set finish.beta=4] [--json OUT]
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))

from _common import add_json_arg, limit_threads, report  # noqa: E402

D = 126.0
CASES = {  # name: (turbines, spacing [D], controlled turbines, MF and SF LES budgets)
    "row2": (2, 7.0, [0], 7, 20),
    "row2_5d": (2, 5.0, [0], 7, 20),  # the same stand-in law on a closer pair (not fitted)
    "row3": (3, 7.0, [0, 1], 10, 30),
}
P0 = 3.35e6  # the stand-in's zero-yaw farm power [W] (the D/8 LES's, about)
SETTINGS = {
    "scale": 0.914,
    "warp": 0.850,
    "tail": 9.15e-5,  # [1 / deg^2]
    "knee": 11.13,  # [deg]
    "length": 8.0,  # [deg]
    "realisation": 0,
}
N_FEATURES = 64
OPTIONS: dict[str, Any] = {}  # optimizer settings for both arms (--set)


def _se(x: np.ndarray) -> float:
    """The stand-in's relative standard error at controlled yaws ``x`` [deg]."""
    rms = float(np.linalg.norm(x) / math.sqrt(x.size))
    return 0.00066 * (rms / 10.0) ** 1.58


def _error(x: np.ndarray) -> float:
    """The realisation's standard-normal error at ``x``: smooth, equal at ``x`` and ``-x``."""
    rng = np.random.default_rng([SETTINGS["realisation"], x.size])
    w = rng.normal(0.0, 1.0 / SETTINGS["length"], (N_FEATURES, x.size))
    b = rng.uniform(0.0, 2.0 * math.pi, N_FEATURES)

    def z(v: np.ndarray) -> float:
        return float(math.sqrt(2.0 / N_FEATURES) * np.cos(w @ v + b).sum())

    return (z(x) + z(-x)) / math.sqrt(2.0)


def _gch_gains(spec: Any, yaw_sets: np.ndarray) -> np.ndarray:
    """GCH's gain ``P(yaw) / P(0) - 1`` for full yaw sets."""
    from service.evaluators import get_evaluator
    from service.spec import FidelitySpec

    gch = FidelitySpec(name="gch", evaluator="floris", wake_model="gch")
    zero = np.zeros((1, yaw_sets.shape[1]))
    powers = get_evaluator("floris").evaluate(spec, gch, np.vstack([zero, yaw_sets]))
    p = np.array([r.farm_power for r in powers])
    return p[1:] / p[0] - 1.0


def _gains(spec: Any, yaw_sets: np.ndarray) -> np.ndarray:
    """The stand-in's noise-free gains for full yaw sets (module docstring)."""
    warped = np.atleast_2d(yaw_sets) * SETTINGS["warp"]
    controlled = warped[:, list(spec.controls.turbines)]
    tail = (np.maximum(0.0, np.abs(controlled) - SETTINGS["knee"]) ** 2).sum(axis=1)
    # the layouts here are rows along the wind: the mirror image of a yaw set is its negative
    mirrored = 0.5 * (_gch_gains(spec, warped) + _gch_gains(spec, -warped))
    return SETTINGS["scale"] * mirrored - SETTINGS["tail"] * tail


def true_gain(spec: Any, x: np.ndarray) -> float:
    """The stand-in's noise-free gain at controlled yaws ``x``."""
    return float(_gains(spec, spec.full_yaw(np.atleast_2d(x)))[0])


def _register() -> None:
    from service.evaluators import EvaluationResult, Runs, register_evaluator

    @register_evaluator("bench_les_standin", runs=Runs.BATCH, queue="floris")
    class LesStandIn:
        """The LES stand-in: a paired gain with the LES's kind of error (module docstring)."""

        name = "bench_les_standin"

        def evaluate(self, spec: Any, fidelity: Any, yaw_sets: Any) -> list[Any]:
            yaw_sets = np.atleast_2d(np.asarray(yaw_sets, dtype=float))
            gains = _gains(spec, yaw_sets)
            controlled = list(spec.controls.turbines)
            out = []
            for yaw, g in zip(yaw_sets, gains, strict=True):
                x = yaw[controlled]
                se = _se(x)
                observed = float(g + se * _error(x))
                total = P0 * (1.0 + observed)
                n = spec.n_turbines
                out.append(
                    EvaluationResult(
                        farm_power=total,
                        turbine_powers=[total / n] * n,
                        wall_time=0.0,
                        core_seconds=0.0,
                        extra={
                            "gain_relative": observed,
                            "gain_se_relative": se,
                            "mirror_turbines": list(range(n)),
                        },
                    )
                )
            return out

        def check_fidelity(self, spec: Any, fidelity: Any) -> list[Any]:
            return []


def _records_spec(name: str) -> dict[str, Any]:
    path = ROOT / "bench" / "records" / name
    return json.loads(path.read_text())["study"]["spec"]


def specs(case: str, seed: int) -> dict[str, Any]:
    """The MF and SF specs of ``case``: the real arms' settings, on the stand-in."""
    from service.spec import load_spec

    n, spacing, controlled, mf_budget, sf_budget = CASES[case]
    farm = {
        "turbine": "nrel_5MW",
        "layout_x": [i * spacing * D for i in range(n)],
        "layout_y": [0.0] * n,
    }
    out = {}
    for arm, record, budget in (
        ("mf", "study_mf_session10.json", mf_budget),
        ("sf", "study_sf_session14.json", sf_budget),
    ):
        doc = copy.deepcopy(_records_spec(record))
        doc.update(name=f"{case}-{arm}", seed=seed, farm=farm)
        doc["controls"] = {"turbines": controlled, "yaw_bound": 40.0}
        for f in doc["fidelities"]:
            if f["evaluator"] == "les":
                f.update(evaluator="bench_les_standin", case=None, options={})
                f["repeat_tolerance_deg"] = 0.01
                f["initial_points"] = 2 * len(controlled) + 1
            else:
                f["initial_points"] = 4 * len(controlled) + 2
        doc["optimizer"]["max_evaluations"] = {"les": budget}
        for path, value in OPTIONS.items():  # --set: the same settings for both arms
            *parents, last = path.split(".")
            node = doc["optimizer"]
            for name in parents:
                node = node.setdefault(name, {})
            node[last] = value
        out[arm] = load_spec(doc)
    return out


def _pick(spec: Any, history: list[dict[str, Any]]) -> list[float]:
    from service import loop
    from service.runner import _record

    pick = loop.recommend(spec, [_record(r) for r in history], seed=spec.seed)
    return pick["x"]


def _finite(value: float) -> float | None:
    """``value``, or None for an unbounded ratio (JSON has no infinity)."""
    return value if math.isfinite(value) else None


def _ratio(value: float | None) -> str:
    return "unbounded" if value is None else f"{value:.3f}"


def run_case(case: str, realisations: list[int], verbose: bool) -> dict[str, Any]:
    from scipy.optimize import minimize_scalar

    from service.runner import run_local

    out: dict[str, Any] = {"realisations": {}}
    probe = specs(case, 0)["sf"]
    d = probe.dim
    if d == 1:  # the stand-in's optimum, for reference
        res = minimize_scalar(
            lambda t: -true_gain(probe, np.array([t])), bounds=(0.0, 40.0), method="bounded"
        )
        out["optimum"] = {"x": [float(res.x)], "gain_pct": -100.0 * float(res.fun)}
    for r in realisations:
        SETTINGS["realisation"] = r
        row: dict[str, Any] = {}
        pair = specs(case, r)
        for arm in ("mf", "sf"):
            start = time.perf_counter()
            spec = pair[arm]
            summary = run_local(spec)
            history = summary["history"]
            les = [h for h in history if h["fidelity"] == "les"]
            x = _pick(spec, history)
            row[arm] = {
                "les_evaluations": len(les),
                "les_runs": sum(1 for h in les if h.get("repeat_of") is None),
                "pick_x": x,
                "gain_pct": 100.0 * true_gain(spec, np.array(x)),
                "stop_reason": summary["stop_reason"],
                "wall_s": time.perf_counter() - start,
            }
        # SF may recommend a point no better than zero yaw: the ratio is then unbounded
        sf_gain = row["sf"]["gain_pct"]
        row["gain_ratio"] = row["mf"]["gain_pct"] / sf_gain if sf_gain > 0 else None
        row["runs_ratio"] = row["mf"]["les_runs"] / row["sf"]["les_runs"]
        if verbose:
            print(f"  {case} realisation {r}: {json.dumps(row)}", flush=True)
        out["realisations"][str(r)] = row
    rows = list(out["realisations"].values())
    ratios = [math.inf if row["gain_ratio"] is None else row["gain_ratio"] for row in rows]
    out.update(
        median_gain_ratio=_finite(statistics.median(ratios)),
        worst_gain_ratio=_finite(min(ratios)),
        reached_095=sum(q >= 0.95 for q in ratios),
        median_runs_ratio=statistics.median(row["runs_ratio"] for row in rows),
        median_mf_runs=statistics.median(row["mf"]["les_runs"] for row in rows),
        median_sf_runs=statistics.median(row["sf"]["les_runs"] for row in rows),
        median_mf_gain_pct=statistics.median(row["mf"]["gain_pct"] for row in rows),
        median_sf_gain_pct=statistics.median(row["sf"]["gain_pct"] for row in rows),
    )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--realisations", type=int, nargs="+", default=[0, 1, 2, 3, 4, 5])
    parser.add_argument("--cases", nargs="+", choices=sorted(CASES), default=["row2"])
    for name in ("scale", "warp", "tail", "knee", "length"):
        parser.add_argument(f"--{name}", type=float, default=SETTINGS[name])
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an optimizer setting for both arms, e.g. finish.beta=4 (JSON value)",
    )
    parser.add_argument("--verbose", action="store_true")
    add_json_arg(parser)
    args = parser.parse_args()
    limit_threads(1)
    for name in ("scale", "warp", "tail", "knee", "length"):
        SETTINGS[name] = getattr(args, name)
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep:
            parser.error(f"--set {item!r}: expected KEY=VALUE")
        OPTIONS[key] = json.loads(value)
    _register()
    results: dict[str, Any] = {"settings": dict(SETTINGS), "optimizer": OPTIONS, "cases": {}}
    print(
        f"{'case':5} | {'MF / SF gain':>22} | {'>= 0.95':>7} | {'LES runs MF / SF':>17} | "
        f"{'gain %, median':>15}"
    )
    print(f"{'':5} | {'median':>10} {'worst':>11} | {'':>7} | {'':>17} | {'MF':>7} {'SF':>7}")
    for case in args.cases:
        r = run_case(case, args.realisations, args.verbose)
        results["cases"][case] = r
        print(
            f"{case:5} | {_ratio(r['median_gain_ratio']):>10} {_ratio(r['worst_gain_ratio']):>11} | "
            f"{r['reached_095']:>3}/{len(args.realisations):<3} | "
            f"{r['median_mf_runs']:>7.1f} / {r['median_sf_runs']:<7.1f} | "
            f"{r['median_mf_gain_pct']:7.3f} {r['median_sf_gain_pct']:7.3f}",
            flush=True,
        )
    report(results, args.json, title="MF GCH -> LES stand-in against SF LES stand-in")


if __name__ == "__main__":
    main()
