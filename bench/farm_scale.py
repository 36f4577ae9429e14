"""Whole farms: the engine's optimiser against FLORIS's own Serial-Refine, in one run.

Both optimise the same FLORIS model (the evaluator's), bounds -40..40 deg, Serial-Refine with
``Ny_passes=[11, 10, 10]`` and ``exclude_downstream_turbines=False``. Ours runs through
``run_local`` (the path a user takes) with the case's fidelity and ``optimizer.strategy``
(``auto`` by default: the wake sweep for 12 or more yaws) and no Latin-hypercube points.
Figures: gain against evaluations for both, evaluations each needs to reach 95 % and 100 % of
Serial-Refine's gain, and wall time.

``farm``
    ``cases/horns_rev.yaml`` (80 turbines, GCH); ``--mf`` adds ``cases/horns_rev_mf.yaml``
    (Gauss -> GCH) with its GCH gain and GCH evaluations.
``mf``
    Horns Rev row: multi-fidelity (each of ``--low`` -> GCH) against single-fidelity GCH at
    an equal GCH budget (``--budget``): final GCH gain, and GCH evaluations until the best GCH
    gain reaches 99 % of the single-fidelity gain (the best of the SF runs: the ``gp``
    strategy, what ``auto`` gives 10 yaws, and the wake sweep).
``two``
    The paper's two turbines: each ``--low`` -> GCH against single-fidelity GCH at an equal
    GCH budget (``--budget``, 20 by default), the cases' own settings.
``layouts``
    Farms built here (4 to 80 turbines: grids, staggered rows, other spacings, wind
    directions and TI): gain and evaluations against Serial-Refine's, one table.

    OMP_NUM_THREADS=1 .venv/bin/python bench/farm_scale.py farm [--mf] [--json OUT]
    OMP_NUM_THREADS=1 .venv/bin/python bench/farm_scale.py mf [--budget 300] [--json OUT]
    OMP_NUM_THREADS=1 .venv/bin/python bench/farm_scale.py two [--budget 20] [--json OUT]
    OMP_NUM_THREADS=1 .venv/bin/python bench/farm_scale.py layouts [--only NAME ...] [--json OUT]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))

from _common import add_json_arg, limit_threads, report  # noqa: E402

CHECKPOINTS = (50, 100, 200, 300, 500, 1000, 1500, 2000, 2500)
SR_PASSES = [11, 10, 10]


def serial_refine(spec) -> dict[str, Any]:
    """FLORIS Serial-Refine on the highest fidelity's model, recording the best farm power
    after every grid it evaluates (its gain against evaluations)."""
    from floris.optimization.yaw_optimization.yaw_optimizer_sr import YawOptimizationSR

    from service.evaluators import get_evaluator

    ev = get_evaluator("floris")
    zero = np.zeros((1, spec.n_turbines))
    p0 = ev.evaluate(spec, spec.highest, zero)[0].farm_power  # leaves the model at this inflow
    trace: list[tuple[int, float]] = []

    class Traced(YawOptimizationSR):
        def _process_evaluation_grid(self):  # noqa: ANN202 - FLORIS's own signature
            powers = super()._process_evaluation_grid()
            done = (trace[-1][0] if trace else 0) + powers.shape[0]
            best = max(float(np.nanmax(powers)), trace[-1][1] if trace else -np.inf)
            trace.append((done, best))
            return powers

    fm = ev.model_for(spec, spec.highest).copy()
    start = time.perf_counter()
    sr = Traced(
        fm,
        minimum_yaw_angle=-40.0,
        maximum_yaw_angle=40.0,
        Ny_passes=SR_PASSES,
        exclude_downstream_turbines=False,
    )
    df = sr.optimize(print_progress=False)
    wall = time.perf_counter() - start
    yaw = np.array(df["yaw_angles_opt"].iloc[0], dtype=float)
    p = ev.evaluate(spec, spec.highest, yaw[None])[0].farm_power  # checked in our evaluator
    scale = p0 / float(sr.farm_power_baseline[0])  # SR's internal power units -> W
    curve = [(n, 100 * (best * scale / p0 - 1)) for n, best in trace]
    return {
        "gain_percent": 100 * (p / p0 - 1),
        "evaluations": curve[-1][0],
        "wall_s": wall,
        "curve": curve,
        "yaw_deg": yaw.tolist(),
    }


def ours(spec) -> dict[str, Any]:
    """The engine through ``run_local``; gain against highest-fidelity evaluations."""
    from service.engine.strategies import resolve_strategy
    from service.runner import run_local

    start = time.perf_counter()
    summary = run_local(spec)
    wall = time.perf_counter() - start
    top = spec.highest.name
    curve, best, n = [], -np.inf, 0
    for record in summary["history"]:
        if record["fidelity"] != top:
            continue
        n += 1
        if record["eta"] > best:
            best = record["eta"]
            curve.append((n, 100 * (best - 1)))
    return {
        "strategy": resolve_strategy(spec.to_problem()),
        "gain_percent": summary["gain_percent"],
        "evaluations": summary["evaluations"],
        "hf_evaluations": n,
        "wall_s": wall,
        "converged": summary["converged"],
        "stop_reason": summary["stop_reason"],
        "curve": curve,
        "yaw_deg": summary["best_yaw_deg"],
    }


def gain_at(curve: list[tuple[int, float]], n: int) -> float | None:
    """Best gain [%] after ``n`` evaluations (None before the first point)."""
    values = [g for k, g in curve if k <= n]
    return max(values) if values else None


def evals_to(curve: list[tuple[int, float]], target: float) -> int | None:
    """Evaluations until the best gain reaches ``target`` [%] (None if never)."""
    return next((k for k, g in curve if g >= target - 1e-9), None)


def _with(spec, budget: dict[str, int] | None = None, **optimizer: Any):
    """The spec with no Latin-hypercube points (one below the highest fidelity, the spec's
    minimum), 2,500 evaluations per fidelity (or ``budget``), batched."""
    from service.spec import load_spec

    data = spec.model_dump()
    for f in data["fidelities"]:
        f["initial_points"] = 0 if f is data["fidelities"][-1] else 1  # the spec's minimum
        f["max_in_flight"] = 64
    data["optimizer"]["max_evaluations"] = {
        f["name"]: (budget or {}).get(f["name"], 2500) for f in data["fidelities"]
    }
    data["optimizer"].update({"mode": "async", "batch_size": 64, **optimizer})
    return load_spec(data)


def compare(name: str, spec, strategy: str = "auto") -> dict[str, Any]:
    spec = _with(spec, strategy=strategy)
    sr = serial_refine(spec)
    us = ours(spec)
    target = sr["gain_percent"]
    row = {
        "turbines": spec.n_turbines,
        "serial_refine": sr,
        "ours": us,
        "sr_gain_percent": target,
        "sr_evaluations": sr["evaluations"],
        "sr_wall_s": sr["wall_s"],
        "ours_gain_percent": us["gain_percent"],
        "ours_hf_evaluations": us["hf_evaluations"],
        "ours_wall_s": us["wall_s"],
        "ours_gain_at_sr_fifth": gain_at(us["curve"], sr["evaluations"] // 5),
        "ours_evals_to_95pct_sr": evals_to(us["curve"], 0.95 * target),
        "ours_evals_to_100pct_sr": evals_to(us["curve"], target),
        "sr_evals_to_95pct_sr": evals_to(sr["curve"], 0.95 * target),
    }
    print(
        f"{name:<28} {spec.n_turbines:>4} {target:>8.3f} {sr['evaluations']:>6} "
        f"{sr['wall_s']:>7.1f} | {us['gain_percent']:>8.3f} {us['hf_evaluations']:>6} "
        f"{us['wall_s']:>7.1f} {_fmt(row['ours_evals_to_95pct_sr']):>6} "
        f"{_fmt(row['ours_evals_to_100pct_sr']):>6}  {us['strategy']}",
        flush=True,
    )
    return row


def _fmt(v: Any) -> str:
    return "-" if v is None else str(v)


HEADER = (
    f"{'farm':<28} {'n':>4} {'SR gain%':>8} {'SR ev':>6} {'SR s':>7} | {'our gain%':>8} "
    f"{'our ev':>6} {'our s':>7} {'ev95%':>6} {'ev100%':>6}  strategy"
)


def farm(args) -> dict[str, Any]:
    from service.spec import load_spec

    spec = load_spec(ROOT / "cases" / "horns_rev.yaml")
    print(HEADER)
    row = compare("horns_rev (80, GCH)", spec, args.strategy)
    sr, us = row["serial_refine"], row["ours"]
    print(f"\n{'evaluations':>11} {'SR gain %':>10} {'ours gain %':>12}")
    for n in CHECKPOINTS:
        a, b = gain_at(sr["curve"], n), gain_at(us["curve"], n)
        print(f"{n:>11} {_fmt(a and round(a, 3)):>10} {_fmt(b and round(b, 3)):>12}")
    target = row["sr_gain_percent"]
    met_full = us["gain_percent"] >= target and us["hf_evaluations"] <= sr["evaluations"]
    fifth = row["ours_gain_at_sr_fifth"]
    met_fifth = fifth is not None and fifth >= 0.95 * target
    print(
        f"\nours {us['gain_percent']:.3f} % in {us['hf_evaluations']} evaluations vs SR "
        f"{target:.3f} % in {sr['evaluations']}: {'met' if met_full else 'NOT met'}; "
        f"at SR/5 = {sr['evaluations'] // 5} evaluations ours {_fmt(fifth and round(fifth, 3))} % "
        f"(>= 95 % of SR: {'met' if met_fifth else 'NOT met'}); stop: {us['stop_reason']}"
    )
    out: dict[str, Any] = {
        "horns_rev": row,
        "target_full_met": met_full,
        "target_fifth_met": met_fifth,
    }
    if args.mf:
        mf_spec = _with(load_spec(ROOT / "cases" / "horns_rev_mf.yaml"), strategy=args.strategy)
        mf = ours(mf_spec)
        print(
            f"MF {' -> '.join(mf_spec.to_problem().fidelities[m].name for m in range(2))}: "
            f"GCH gain {mf['gain_percent']:.3f} % with {mf['evaluations']} evaluations; "
            f"GCH evaluations to 95 % / 100 % of SR: {_fmt(evals_to(mf['curve'], 0.95 * target))}"
            f" / {_fmt(evals_to(mf['curve'], target))}; wall {mf['wall_s']:.1f} s; "
            f"stop: {mf['stop_reason']}"
        )
        out["horns_rev_mf"] = mf
    return out


# --------------------------------------------------------------------------- multi-fidelity
def mf(args) -> dict[str, Any]:
    from service.spec import load_spec

    row = load_spec(ROOT / "cases" / "horns_rev_row.yaml")
    row_mf = load_spec(ROOT / "cases" / "horns_rev_row_mf.yaml")
    budget = args.budget
    runs: dict[str, dict[str, Any]] = {}
    # SF with the gp strategy keeps the case's 100 LHS points (the paper's setting)
    data = row.model_dump()
    data["optimizer"]["max_evaluations"] = {"gch": budget}
    runs["sf gp"] = ours(load_spec(data))
    runs["sf wake_sweep"] = ours(_with(row, {"gch": budget}, strategy="wake_sweep"))
    for low in args.low:
        data = row_mf.model_dump()
        data["fidelities"][0].update({"name": low, "wake_model": low})
        data["optimizer"]["max_evaluations"] = {}
        spec = _with(load_spec(data), {"gch": budget}, strategy=args.strategy)
        runs[f"{low}->gch"] = ours(spec)
    sf_gain = max(runs["sf gp"]["gain_percent"], runs["sf wake_sweep"]["gain_percent"])
    table, worst = _mf_table(runs, sf_gain, f"row, GCH budget {budget}")
    return {"row": table, "sf_gain_percent": sf_gain, "budget": budget, "worst_mf_ratio": worst}


def two(args) -> dict[str, Any]:
    """Two turbines 7D apart (the paper's case): single-fidelity GCH (``two_turbines.yaml``)
    against each ``--low`` -> GCH (``two_turbines_mf.yaml``, its Latin-hypercube points and
    settings), both at an equal GCH budget (``--budget``, initial points included), the
    engine's ``auto`` strategy (NARGP + MFUCB for one yaw), sequential as in the paper."""
    from service.spec import load_spec

    budget = args.budget
    runs: dict[str, dict[str, Any]] = {}
    data = load_spec(ROOT / "cases" / "two_turbines.yaml").model_dump()
    data["optimizer"]["max_evaluations"] = {"gch": budget}
    runs["sf gp"] = ours(load_spec(data))
    for low in args.low:
        data = load_spec(ROOT / "cases" / "two_turbines_mf.yaml").model_dump()
        data["fidelities"][0].update({"name": low, "wake_model": low})
        data["optimizer"]["max_evaluations"] = {low: 10 * budget, "gch": budget}
        runs[f"{low}->gch"] = ours(load_spec(data))
    sr = serial_refine(load_spec(ROOT / "cases" / "two_turbines.yaml"))
    sf_gain = runs["sf gp"]["gain_percent"]
    ratio = sf_gain / sr["gain_percent"]
    print(
        f"two turbines: Serial-Refine {sr['gain_percent']:.5f} % in {sr['evaluations']} "
        f"evaluations; SF GCH {sf_gain:.5f} % in {runs['sf gp']['hf_evaluations']} "
        f"({ratio:.5f} of SR's gain)"
    )
    table, worst = _mf_table(runs, sf_gain, f"two turbines, GCH budget {budget}")
    return {
        "two": table,
        "sf_gain_percent": sf_gain,
        "serial_refine_gain_percent": sr["gain_percent"],
        "serial_refine_evaluations": sr["evaluations"],
        "budget": budget,
        "worst_mf_ratio": worst,
    }


def _mf_table(
    runs: dict[str, dict[str, Any]], sf_gain: float, title: str
) -> tuple[dict[str, Any], float]:
    """Print and return the MF-against-SF table; and the worst MF / SF gain ratio."""
    target = 0.99 * sf_gain
    print(f"{title}: SF gain {sf_gain:.3f} % (best SF run), target 99 %")
    print(
        f"{'run':<16} {'GCH gain %':>10} {'/ SF':>6} {'GCH ev':>6} {'LF ev':>6} "
        f"{'GCH ev to 99%':>13} {'wall s':>7}  stop"
    )
    table = {}
    for name, r in runs.items():
        need = evals_to(r["curve"], target)
        lf = sum(v for k, v in r["evaluations"].items() if k != "gch")
        table[name] = {
            "gain_percent": r["gain_percent"],
            "ratio_to_sf": r["gain_percent"] / sf_gain,
            "gch_evaluations": r["hf_evaluations"],
            "lf_evaluations": lf,
            "gch_evals_to_99pct_sf": need,
            "wall_s": r["wall_s"],
            "converged": r["converged"],
            "stop_reason": r["stop_reason"],
            "strategy": r["strategy"],
        }
        print(
            f"{name:<16} {r['gain_percent']:>10.3f} {r['gain_percent'] / sf_gain:>6.3f} "
            f"{r['hf_evaluations']:>6} {lf:>6} {_fmt(need):>13} {r['wall_s']:>7.1f}  "
            f"{r['stop_reason'][:90]}",
            flush=True,
        )
    worst = min(v["ratio_to_sf"] for k, v in table.items() if "->" in k)
    print(f"worst MF / SF gain: {worst:.4f} ({'met' if worst >= 0.99 else 'NOT met'} >= 0.99)")
    return table, worst


# --------------------------------------------------------------------------- layouts
def _grid(rows: int, cols: int, sx: float, sy: float, stagger: float = 0.0):
    d = 126.0
    xs, ys = [], []
    for r in range(rows):
        for c in range(cols):
            xs.append((c * sx + (stagger * sx if r % 2 else 0.0)) * d)
            ys.append(r * sy * d)
    return xs, ys


def _jittered(n: int, spacing: float, seed: int):
    """A roughly square irregular farm: a grid of ``spacing`` D with +-1.5 D jitter."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    xs, ys = _grid(side, side, spacing, spacing)
    jitter = rng.uniform(-1.5, 1.5, size=(2, len(xs))) * 126.0
    return (np.array(xs) + jitter[0])[:n].tolist(), (np.array(ys) + jitter[1])[:n].tolist()


LAYOUTS: dict[str, dict[str, Any]] = {
    "grid 2x2 5D": {"layout": _grid(2, 2, 5, 5), "wd": 270.0, "ti": 0.06},
    "row 6 at 6D, wind 275": {"layout": _grid(1, 6, 6, 6), "wd": 275.0, "ti": 0.086},
    "grid 3x4 6x4D": {"layout": _grid(3, 4, 6, 4), "wd": 270.0, "ti": 0.086},
    "staggered 4x5 7x5D": {"layout": _grid(4, 5, 7, 5, stagger=0.5), "wd": 270.0, "ti": 0.086},
    "grid 5x5 5D, wind 225": {"layout": _grid(5, 5, 5, 5), "wd": 225.0, "ti": 0.10},
    "irregular 30, 6D, wind 250": {"layout": _jittered(30, 6, 3), "wd": 250.0, "ti": 0.07},
    "staggered 6x8 6D, TI 5%": {"layout": _grid(6, 8, 6, 6, stagger=0.5), "wd": 270.0, "ti": 0.05},
    "grid 8x10 7D, wind 260": {"layout": _grid(8, 10, 7, 7), "wd": 260.0, "ti": 0.086},
}


def layout_spec(name: str, entry: dict[str, Any]):
    from service.spec import load_spec

    xs, ys = entry["layout"]
    n = len(xs)
    return load_spec(
        {
            "name": name.replace(" ", "-").replace(",", "").replace("%", "pct"),
            "farm": {"turbine": "nrel_5MW", "layout_x": list(xs), "layout_y": list(ys)},
            "inflow": {
                "wind_speed": 8.2,
                "wind_direction": entry["wd"],
                "turbulence_intensity": entry["ti"],
            },
            "controls": {"turbines": list(range(n)), "yaw_bound": 40.0},
            "fidelities": [{"name": "gch", "evaluator": "floris", "wake_model": "gch"}],
            "optimizer": {"beta": 4.0, "tolerance_deg": 1.0},
        }
    )


def layouts(args) -> dict[str, Any]:
    print(HEADER)
    rows = {}
    for name, entry in LAYOUTS.items():
        if args.only and name not in args.only:
            continue
        rows[name] = compare(name, layout_spec(name, entry), args.strategy)
    ratios = [
        r["ours_gain_percent"] / r["sr_gain_percent"]
        for r in rows.values()
        if r["sr_gain_percent"] > 0
    ]
    evals = [r["ours_hf_evaluations"] / r["sr_evaluations"] for r in rows.values()]
    print(
        f"\nours / SR gain: min {min(ratios):.4f}, median {float(np.median(ratios)):.4f}; "
        f"ours / SR evaluations: median {float(np.median(evals)):.3f}, max {max(evals):.3f}"
    )
    return {"layouts": rows, "gain_ratio_min": min(ratios), "evaluation_ratio_max": max(evals)}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="experiment", required=True)
    for name, fn in (("farm", farm), ("mf", mf), ("two", two), ("layouts", layouts)):
        p = sub.add_parser(name)
        p.set_defaults(fn=fn)
        p.add_argument(
            "--strategy",
            default="wake_sweep",
            choices=["auto", "gp", "wake_sweep"],
            help="the engine's strategy (default wake_sweep, what auto picks for >= 12 yaws)",
        )
        add_json_arg(p)
    sub.choices["farm"].add_argument("--mf", action="store_true", help="add horns_rev_mf")
    sub.choices["mf"].add_argument("--budget", type=int, default=300, help="GCH evaluations")
    sub.choices["two"].add_argument("--budget", type=int, default=20, help="GCH evaluations")
    for name in ("mf", "two"):
        sub.choices[name].add_argument(
            "--low",
            nargs="+",
            default=["gauss", "jensen", "cc", "turbopark"],
            help="low fidelities",
        )
    sub.choices["layouts"].add_argument("--only", nargs="+", default=None, help="layout names")
    args = parser.parse_args(argv)
    limit_threads(1)
    results = args.fn(args)
    report(
        {k: v for k, v in results.items()},
        args.json,
        title=f"farm scale: {args.experiment}",
    )
    return results


if __name__ == "__main__":
    main()
