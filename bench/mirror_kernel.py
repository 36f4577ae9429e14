"""What a mirror-symmetric surrogate saves: the same study with ``optimizer.mirror`` auto and off.

An evaluator that declares a mirror symmetry (the LES on a case with mirrored inflow members
whose layout maps onto itself: ``les_solver.symmetry``) gives the yaw set ``Y'[pi(i)] = -Y[i]``
exactly what it gives ``Y``. With ``optimizer.mirror: auto`` (the default) the study's GP is
then symmetric under that map (``service.engine.gp.MirrorKernel``), so every evaluation
informs its mirror image; with ``off`` it learns each side by itself, and only the repeat
rule keeps it from evaluating a mirror image exactly.

The LES costs hours per run, so this measures on its stand-in: FLORIS's Gauss wake without
GCH's added terms, which has the symmetry on a row aligned with the wind (checked here to
1e-12 on every case, else the bench stops), declaring ``mirror_turbines`` as the LES does
(evaluator ``bench_floris_mirror``). Rows of 2, 3 and 4 NREL 5MW turbines (1, 2 and 3
controlled yaws), single fidelity, several seeds; against each case's optimum (multi-start
L-BFGS-B on the same model). Per seed and arm: evaluations until the study stopped, the
evaluations until its best gain came within 1 % of the optimum's, and the best gain found.

``--noise REL`` makes it noisy as the LES is: each yaw set's power times ``1 + REL z``, ``z``
a standard normal drawn from the yaw set (a run of it again, or of its mirror image, gives
the same draw: one precursor, one realisation), with ``REL P`` its known noise
(``extra.farm_power_se``). The best gain is then the noise-free gain of the study's
recommendation (``service.loop.recommend``: the surrogate's pick among its evaluations), not
its largest noisy observation; "to 99 %" counts noise-free gains.

    .venv/bin/python bench/mirror_kernel.py [--seeds 0 1 2 3] [--cases row2 row3 row4] \
        [--noise 0.002] [--json OUT]
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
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
CASES = {  # name: (turbines, spacing [D], turbulence intensity, controlled turbines, budget)
    "row2": (2, 5.0, 0.06, [0], 40),
    "row3": (3, 6.0, 0.086, [0, 1], 60),
    "row4": (4, 5.0, 0.06, [0, 1, 2], 80),
}


NOISE = [0.0]  # relative noise of the evaluator (--noise)


def _draw(yaw: np.ndarray) -> float:
    """A standard normal fixed by the yaw set up to its mirror image (-yaw on a row)."""
    key = min(tuple(np.round(yaw, 9) + 0.0), tuple(np.round(-yaw, 9) + 0.0))
    digest = hashlib.sha256(repr(key).encode()).digest()
    return float(np.random.default_rng(int.from_bytes(digest[:8], "little")).normal())


def _register() -> None:
    from service.evaluators import Runs, get_evaluator, register_evaluator

    @register_evaluator("bench_floris_mirror", runs=Runs.BATCH, queue="floris")
    class FlorisWithMirror:
        """FLORIS (the fidelity's wake model) declaring the row's mirror symmetry, with the
        LES's kind of noise where ``NOISE[0] > 0``."""

        name = "bench_floris_mirror"

        def evaluate(self, spec: Any, fidelity: Any, yaw_sets: Any) -> list[Any]:
            results = get_evaluator("floris").evaluate(spec, fidelity, yaw_sets)
            pi = list(range(spec.n_turbines))  # every turbine is on the mirror line
            out = []
            for yaw, r in zip(np.atleast_2d(yaw_sets), results, strict=True):
                extra = {**r.extra, "mirror_turbines": pi}
                if NOISE[0] > 0:
                    factor = 1.0 + NOISE[0] * _draw(np.asarray(yaw, dtype=float))
                    powers = [p * factor for p in r.turbine_powers]
                    extra["farm_power_se"] = NOISE[0] * r.farm_power
                    r = dataclasses.replace(r, turbine_powers=powers, farm_power=math.fsum(powers))
                out.append(dataclasses.replace(r, extra=extra))
            return out

        def check_fidelity(self, spec: Any, fidelity: Any) -> Any:
            return get_evaluator("floris").check_fidelity(spec, fidelity)


def _spec(case: str, seed: int, mirror: str) -> Any:
    from service.spec import load_spec

    n, spacing, ti, controlled, budget = CASES[case]
    return load_spec(
        {
            "name": f"{case}-{mirror}",
            "seed": seed,
            "farm": {
                "turbine": "nrel_5MW",
                "layout_x": [i * spacing * D for i in range(n)],
                "layout_y": [0.0] * n,
            },
            "inflow": {"wind_speed": 8.0, "wind_direction": 270.0, "turbulence_intensity": ti},
            "controls": {"turbines": controlled, "yaw_bound": 40.0},
            "fidelities": [
                {
                    "name": "gauss",
                    "evaluator": "bench_floris_mirror",
                    "wake_model": "gauss",
                    "initial_points": 2 * len(controlled) + 1,
                }
            ],
            "optimizer": {
                "beta": 4.0,
                "tolerance_deg": 0.5,
                "max_evaluations": {"gauss": budget},
                "mirror": mirror,
            },
        }
    )


def _farm_power(spec: Any, xs: np.ndarray) -> np.ndarray:
    from service.evaluators import get_evaluator

    yaw = spec.full_yaw(np.atleast_2d(xs))
    results = get_evaluator("floris").evaluate(spec, spec.fidelities[0], yaw)
    return np.array([r.farm_power for r in results])


def _check_symmetry(spec: Any, rng: np.random.Generator) -> float:
    """Largest |P(x) - P(-x)| / P(0) over random yaw sets: the symmetry the evaluator claims."""
    xs = rng.uniform(-40.0, 40.0, (64, spec.dim))
    p0 = float(_farm_power(spec, np.zeros((1, spec.dim)))[0])
    return float(np.max(np.abs(_farm_power(spec, xs) - _farm_power(spec, -xs))) / p0)


def _optimum(spec: Any) -> tuple[float, list[float]]:
    """The case's best gain (eta - 1) and yaw set: L-BFGS-B from a grid's best points."""
    from scipy.optimize import minimize

    d = spec.dim
    p0 = float(_farm_power(spec, np.zeros((1, d)))[0])
    axis = np.linspace(0.0, 40.0, 9 if d < 3 else 6)  # one side: the other is its image
    grid = np.stack(np.meshgrid(*[axis] * d, indexing="ij"), axis=-1).reshape(-1, d)
    powers = _farm_power(spec, grid)
    best_x, best = grid[int(np.argmax(powers))], -np.inf
    for start in grid[np.argsort(-powers)[:4]]:
        res = minimize(
            lambda x: -float(_farm_power(spec, x[None, :])[0]) / p0,
            start,
            method="L-BFGS-B",
            bounds=[(-40.0, 40.0)] * d,
        )
        if -res.fun > best:
            best, best_x = -res.fun, res.x
    return best - 1.0, [float(v) for v in best_x]


def _true_gains(spec: Any, history: list[dict[str, Any]], p0: float) -> list[float]:
    """The noise-free gain of each evaluated yaw set."""
    xs = np.array([h["x"] for h in history], dtype=float)
    return list(_farm_power(spec, xs) / p0 - 1.0)


def _evals_to_reach(gains: list[float], gain: float) -> int | None:
    best = -np.inf
    for i, g in enumerate(gains, start=1):
        best = max(best, g)
        if best >= gain:
            return i
    return None


def _picked_gain(spec: Any, history: list[dict[str, Any]], p0: float) -> float:
    """The noise-free gain of the study's recommendation (``loop.recommend``)."""
    from service import loop
    from service.runner import _record

    # as the service reads them: the noise, the mirror map, and which ones are copies
    pick = loop.recommend(spec, [_record(h) for h in history], seed=spec.seed)
    return float(_farm_power(spec, np.array([pick["x"]]))[0] / p0 - 1.0)


def run_case(case: str, seeds: list[int], verbose: bool) -> dict[str, Any]:
    from service.runner import run_local

    spec0 = _spec(case, 0, "auto")
    asymmetry = _check_symmetry(spec0, np.random.default_rng(0))
    if asymmetry > 1e-12:
        raise SystemExit(f"{case}: the model is not mirror-symmetric ({asymmetry:.1e} of P0)")
    opt_gain, opt_x = _optimum(spec0)
    p0 = float(_farm_power(spec0, np.zeros((1, spec0.dim)))[0])
    out: dict[str, Any] = {
        "turbines": CASES[case][0],
        "controlled": spec0.dim,
        "asymmetry_rel": asymmetry,
        "optimum_gain_pct": 100 * opt_gain,
        "optimum_x_deg": opt_x,
        "seeds": {},
    }
    for seed in seeds:
        row: dict[str, Any] = {}
        for mirror in ("auto", "off"):
            start = time.perf_counter()
            spec = _spec(case, seed, mirror)
            summary = run_local(spec)
            history = summary["history"]
            gains = _true_gains(spec, history, p0)
            best = _picked_gain(spec, history, p0) if NOISE[0] > 0 else max(gains)
            row[mirror] = {
                "evaluations": len(history),
                "to_99pct": _evals_to_reach(gains, 0.99 * opt_gain),
                "best_gain_pct": 100 * best,
                "mirror_repeats": sum(bool(h.get("repeat_mirrored")) for h in history),
                "wall_s": time.perf_counter() - start,
            }
            if verbose:
                print(f"  {case} seed {seed} {mirror}: {row[mirror]}", flush=True)
        out["seeds"][str(seed)] = row
    for mirror in ("auto", "off"):
        runs = [out["seeds"][str(s)][mirror] for s in seeds]
        reached = [r["to_99pct"] for r in runs]
        out[mirror] = {
            "median_evaluations": statistics.median(r["evaluations"] for r in runs),
            "median_to_99pct": statistics.median(r if r is not None else 10**6 for r in reached),
            "reached_99pct": sum(r is not None for r in reached),
            "median_best_gain_pct": statistics.median(r["best_gain_pct"] for r in runs),
            "worst_best_gain_pct": min(r["best_gain_pct"] for r in runs),
        }
    out["evaluations_ratio"] = out["auto"]["median_evaluations"] / out["off"]["median_evaluations"]
    out["to_99pct_ratio"] = out["auto"]["median_to_99pct"] / out["off"]["median_to_99pct"]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    parser.add_argument("--cases", nargs="+", choices=sorted(CASES), default=sorted(CASES))
    parser.add_argument(
        "--noise", type=float, default=0.0, help="relative noise of each evaluation (0.002: 0.2 %%)"
    )
    parser.add_argument("--verbose", action="store_true")
    add_json_arg(parser)
    args = parser.parse_args()
    limit_threads(1)
    NOISE[0] = args.noise
    _register()
    results: dict[str, Any] = {"seeds": args.seeds, "noise": args.noise, "cases": {}}
    print(
        f"{'case':6} {'d':>2} {'optimum':>8} | {'evaluations':>17} | {'to 99 % of optimum':>19} | "
        f"{'best gain, median':>18} | {'worst':>13}"
    )
    print(
        f"{'':6} {'':>2} {'gain %':>8} | {'mirror':>8} {'off':>8} | {'mirror':>9} {'off':>9} | "
        f"{'mirror':>8} {'off':>9} | {'mirror':>6} {'off':>6}"
    )
    for case in args.cases:
        r = run_case(case, args.seeds, args.verbose)
        results["cases"][case] = r
        a, o = r["auto"], r["off"]
        print(
            f"{case:6} {r['controlled']:>2} {r['optimum_gain_pct']:8.3f} | "
            f"{a['median_evaluations']:8.1f} {o['median_evaluations']:8.1f} | "
            f"{a['median_to_99pct']:9.1f} {o['median_to_99pct']:9.1f} | "
            f"{a['median_best_gain_pct']:8.3f} {o['median_best_gain_pct']:9.3f} | "
            f"{a['worst_best_gain_pct']:6.3f} {o['worst_best_gain_pct']:6.3f}",
            flush=True,
        )
    report(results, args.json, title="mirror-symmetric surrogate against the plain one")


if __name__ == "__main__":
    main()
