"""The paper's wake-steering experiments with FLORIS fidelities, run through ``run_local``.

Three experiments (subcommands), each printing a table and, with ``--json FILE``, writing it:

``two-turbines``
    Two turbines 7D apart, single-fidelity GCH BO for beta in {1, 4, 16}: iterations and best
    theta_1 against the global optimum of a dense FLORIS sweep (the curve has two peaks, one
    either side of 0 deg; the global one must be found). Target: within 0.5 deg at beta = 4.
``row``
    Horns Rev row (10 turbines), single-fidelity GCH BO (100 LHS, beta 4, lambda 1 deg, at
    most 300 evaluations) against FLORIS's own Serial-Refine optimiser (``YawOptimizationSR``)
    on the same FLORIS model, bounds [0, 40] and [-40, 40]: farm gain and evaluations for
    each seed (``--seeds``, default 0-3) and their mean, with the case's finishing phase and,
    for comparison, with the paper's rule (stop at lambda).
``mf``
    Multi-fidelity Gauss -> GCH and Jensen -> GCH against single-fidelity GCH, on two turbines
    and on the row: how many GCH evaluations each needs before its best GCH result reaches
    99 % of the single-fidelity GCH gain (eta - 1). ``--runs cc->gch`` adds a row run whose
    low fidelity (cumulative curl) has secondary steering like GCH.

    .venv/bin/python bench/wake_steering.py two-turbines [--json OUT]
    .venv/bin/python bench/wake_steering.py row [--seeds 0 1 2 3] [--json OUT]
    .venv/bin/python bench/wake_steering.py mf [--layouts two row] [--json OUT]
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

CASES = ROOT / "cases"


def _spec(case: str, **changes: Any):
    """Load ``cases/<case>.yaml`` with dotted-path overrides (``optimizer.beta=16``)."""
    from service.spec import load_spec

    data = load_spec(CASES / f"{case}.yaml").model_dump()
    for path, value in changes.items():
        node = data
        *parents, last = path.split("__")
        for p in parents:
            node = node[int(p)] if isinstance(node, list) else node[p]
        if isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value
    return load_spec(data)


def _run(spec, verbose: bool, max_iterations: int | None = None) -> dict[str, Any]:
    from service.runner import run_local, stderr_progress

    start = time.perf_counter()
    summary = run_local(
        spec, progress=stderr_progress if verbose else None, max_iterations=max_iterations
    )
    summary["bench_wall_s"] = time.perf_counter() - start
    return summary


def _hf_evals_to_reach(summary: dict[str, Any], target_gain: float) -> int | None:
    """Highest-fidelity evaluations (in creation order, initial ones included) until the best
    highest-fidelity gain so far reaches ``target_gain`` (a fraction, eta - 1)."""
    top = summary["fidelities"][-1]
    best, count = -np.inf, 0
    for record in summary["history"]:
        if record["fidelity"] != top:
            continue
        count += 1
        best = max(best, record["eta"] - 1.0)
        if best >= target_gain:
            return count
    return None


def _brief(summary: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in summary.items() if k not in ("history", "best_turbine_powers_w")}


# --------------------------------------------------------------------------- two turbines
def dense_sweep(spec, wake_model: str = "gch", step: float = 0.01) -> dict[str, float]:
    """Farm power over theta_1 on a uniform grid, in batched FLORIS calls.

    Returns the global optimum and the best point on each side of 0 deg (the two peaks).
    """
    from service.evaluators import get_evaluator

    ev = get_evaluator("floris")
    fidelity = spec.highest.model_copy(update={"wake_model": wake_model})
    bound = spec.controls.yaw_bound
    theta = np.round(np.arange(-bound, bound + step / 2, step), 10)
    powers = np.concatenate(
        [
            [r.farm_power for r in ev.evaluate(spec, fidelity, spec.full_yaw(chunk[:, None]))]
            for chunk in np.array_split(theta, max(1, len(theta) // 1000))
        ]
    )
    p0 = powers[np.argmin(np.abs(theta))]
    neg, pos = theta < 0, theta > 0
    i_neg = np.flatnonzero(neg)[np.argmax(powers[neg])]
    i_pos = np.flatnonzero(pos)[np.argmax(powers[pos])]
    best = int(np.argmax(powers))
    return {
        "points": int(len(theta)),
        "step_deg": step,
        "theta_opt_deg": float(theta[best]),
        "gain_opt_percent": float(100 * (powers[best] / p0 - 1)),
        "theta_neg_peak_deg": float(theta[i_neg]),
        "gain_neg_peak_percent": float(100 * (powers[i_neg] / p0 - 1)),
        "theta_pos_peak_deg": float(theta[i_pos]),
        "gain_pos_peak_percent": float(100 * (powers[i_pos] / p0 - 1)),
    }


def two_turbines(args) -> dict[str, Any]:
    spec = _spec("two_turbines")
    sweep = dense_sweep(spec)
    print(
        f"dense GCH sweep ({sweep['points']} points): global optimum theta_1 = "
        f"{sweep['theta_opt_deg']:.2f} deg ({sweep['gain_opt_percent']:+.3f} %); peaks at "
        f"{sweep['theta_neg_peak_deg']:.2f} ({sweep['gain_neg_peak_percent']:+.3f} %) and "
        f"{sweep['theta_pos_peak_deg']:.2f} deg ({sweep['gain_pos_peak_percent']:+.3f} %)"
    )
    rows = {}
    print(
        f"{'beta':>5} {'iterations':>10} {'GCH evals':>9} {'best theta_1':>12} "
        f"{'|err| deg':>9} {'gain %':>8} {'converged':>9}"
    )
    for beta in args.betas:
        s = _run(_spec("two_turbines", optimizer__beta=float(beta)), args.verbose)
        theta = s["best_controlled_yaw_deg"][0]
        rows[str(beta)] = {
            "iterations": s["iterations"],
            "gch_evaluations": s["evaluations"]["gch"],
            "best_theta_1_deg": theta,
            "error_deg": abs(theta - sweep["theta_opt_deg"]),
            "gain_percent": s["gain_percent"],
            "converged": s["converged"],
            "stop_reason": s["stop_reason"],
            "wall_s": s["bench_wall_s"],
        }
        r = rows[str(beta)]
        print(
            f"{beta:>5g} {r['iterations']:>10d} {r['gch_evaluations']:>9d} {theta:>12.2f} "
            f"{r['error_deg']:>9.2f} {r['gain_percent']:>8.3f} {str(r['converged']):>9}"
        )
    beta4 = rows.get("4.0") or rows.get("4")
    out = {"sweep": sweep, "bo": rows}
    if beta4 is not None:
        out["beta4_within_0.5_deg"] = bool(beta4["error_deg"] <= 0.5)
    return out


# --------------------------------------------------------------------------- Horns Rev row
def serial_refine(spec, lower: float, upper: float) -> dict[str, Any]:
    """FLORIS's Serial-Refine optimiser on the same FLORIS model the evaluator uses."""
    from floris.optimization.yaw_optimization.yaw_optimizer_sr import YawOptimizationSR

    from service.evaluators import get_evaluator

    ev = get_evaluator("floris")
    zero = np.zeros((1, spec.n_turbines))
    p0 = ev.evaluate(spec, spec.highest, zero)[0].farm_power  # leaves the model at this inflow
    fm = ev.model_for(spec, spec.highest).copy()  # the same FLORIS model, SR's own copy
    start = time.perf_counter()
    sr = YawOptimizationSR(fm, minimum_yaw_angle=lower, maximum_yaw_angle=upper)
    df = sr.optimize(print_progress=False)
    wall = time.perf_counter() - start
    yaw = np.array(df["yaw_angles_opt"].iloc[0], dtype=float)
    p = ev.evaluate(spec, spec.highest, yaw[None])[0].farm_power
    return {
        "bounds_deg": [lower, upper],
        "gain_percent": 100 * (p / p0 - 1),
        "yaw_deg": yaw.tolist(),
        # SR tries Ny_passes[k] angles per turbine in pass k (fewer when it can reuse one)
        "evaluations": int(sum(sr.Ny_passes) * spec.n_turbines),
        "wall_s": wall,
    }


def row(args) -> dict[str, Any]:
    base = {"optimizer__max_evaluations": {"gch": args.max_evaluations}}
    spec = _spec("horns_rev_row", **base)
    sr = {
        f"[{lo:g},{hi:g}]": serial_refine(spec, lo, hi) for lo, hi in ((0.0, 40.0), (-40.0, 40.0))
    }
    sr_best = max(v["gain_percent"] for v in sr.values())
    variants = {"finish": {}}  # the case's optimizer settings (finishing phase on by default)
    if not args.no_paper_rule:  # the paper's rule, stop at lambda, for comparison
        variants["stop_at_lambda"] = {"optimizer__finish": {"evaluations": 0}}
    runs: dict[str, dict[str, Any]] = {}
    for variant, changes in variants.items():
        per_seed = {}
        for seed in args.seeds:
            s = _run(
                _spec("horns_rev_row", seed=seed, **base, **changes),
                args.verbose,
                args.max_iterations,
            )
            per_seed[str(seed)] = _brief(s)
        gains = [v["gain_percent"] for v in per_seed.values()]
        evals = [v["evaluations"]["gch"] for v in per_seed.values()]
        runs[variant] = {
            "per_seed": per_seed,
            "gain_percent_mean": float(np.mean(gains)),
            "gain_percent_min": float(np.min(gains)),
            "evaluations_mean": float(np.mean(evals)),
            "evaluations_max": int(np.max(evals)),
        }
    labels = {"finish": "GCH BO + finish", "stop_at_lambda": "GCH BO, stop at lambda"}
    print(f"{'optimiser':<34} {'gain %':>8} {'evaluations':>11} {'wall s':>8}")
    for name, v in sr.items():
        print(
            f"{'FLORIS Serial-Refine ' + name:<34} {v['gain_percent']:>8.2f} "
            f"{v['evaluations']:>11d} {v['wall_s']:>8.1f}"
        )
    for variant, r in runs.items():
        for seed, v in r["per_seed"].items():
            print(
                f"{labels[variant] + ' seed ' + seed:<34} {v['gain_percent']:>8.2f} "
                f"{v['evaluations']['gch']:>11d} {v['bench_wall_s']:>8.1f}"
            )
        print(
            f"{labels[variant] + ' mean':<34} {r['gain_percent_mean']:>8.2f} "
            f"{r['evaluations_mean']:>11.1f}   (min gain {r['gain_percent_min']:.2f} %, "
            f"max evaluations {r['evaluations_max']})"
        )
    first = runs["finish"]["per_seed"][str(args.seeds[0])]
    print(f"BO best yaw, seed {args.seeds[0]} [deg]:", np.round(first["best_yaw_deg"], 1).tolist())
    print(
        f"BO + finish mean gain {runs['finish']['gain_percent_mean']:.2f} % vs Serial-Refine "
        f"best {sr_best:.2f} %: {'met' if runs['finish']['gain_percent_mean'] >= sr_best else 'NOT met'}"
    )
    return {
        "serial_refine": sr,
        "bo": runs,
        "seeds": args.seeds,
        "bo_mean_gain_minus_sr_best_percent": runs["finish"]["gain_percent_mean"] - sr_best,
        "bo_reaches_sr_on_mean": bool(runs["finish"]["gain_percent_mean"] >= sr_best),
        "bo_reaches_sr_every_seed": bool(runs["finish"]["gain_percent_min"] >= sr_best),
        "bo_within_300_evaluations": bool(runs["finish"]["evaluations_max"] <= 300),
    }


# --------------------------------------------------------------------------- multi-fidelity
MF_RUNS = {
    "two": {
        "sf": ("two_turbines", {}),
        "gauss->gch": ("two_turbines_mf", {}),
        "jensen->gch": ("two_turbines_mf_jensen", {}),
    },
    "row": {
        "sf": ("horns_rev_row", {}),
        "gauss->gch": ("horns_rev_row_mf", {}),
        "jensen->gch": (
            "horns_rev_row_mf",
            {
                "fidelities__0__name": "jensen",
                "fidelities__0__wake_model": "jensen",
                "optimizer__max_evaluations": {"jensen": 600, "gch": 150},
            },
        ),
        # Not in the paper: a low fidelity that, like GCH, has secondary steering (FLORIS's
        # cumulative-curl model). On the row, plain Gauss loses power at GCH's optimum.
        "cc->gch": (
            "horns_rev_row_mf",
            {
                "fidelities__0__name": "cc",
                "fidelities__0__wake_model": "cc",
                "optimizer__max_evaluations": {"cc": 600, "gch": 150},
            },
        ),
    },
}


def mf(args) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for layout in args.layouts:
        runs = {}
        for name, (case, changes) in MF_RUNS[layout].items():
            if name != "sf" and name not in args.runs:
                continue
            if name != "sf" and args.gamma is not None:
                changes = {**changes, "optimizer__gamma": [args.gamma]}
            if name != "sf" and args.tolerance is not None:
                changes = {**changes, "optimizer__tolerance_deg": args.tolerance}
            runs[name] = _run(_spec(case, **changes), args.verbose, args.max_iterations)
        target = 0.99 * runs["sf"]["gain_percent"] / 100.0
        table = {}
        for name, s in runs.items():
            table[name] = {
                "gch_evals_to_99pct_of_sf": _hf_evals_to_reach(s, target),
                "gch_evaluations": s["evaluations"]["gch"],
                "lf_evaluations": sum(v for k, v in s["evaluations"].items() if k != "gch"),
                "gain_percent": s["gain_percent"],
                "best_controlled_yaw_deg": s["best_controlled_yaw_deg"],
                "iterations": s["iterations"],
                "converged": s["converged"],
                "stop_reason": s["stop_reason"],
                "wall_s": s["bench_wall_s"],
            }
        sf_need = table["sf"]["gch_evals_to_99pct_of_sf"]
        print(f"\n{layout}: target = 99 % of SF GCH gain {runs['sf']['gain_percent']:.3f} %")
        print(
            f"{'run':<12} {'GCH evals to 99%':>16} {'ratio to SF':>11} {'GCH evals':>9} "
            f"{'LF evals':>8} {'gain %':>8}"
        )
        for name, r in table.items():
            need = r["gch_evals_to_99pct_of_sf"]
            r["ratio_to_sf"] = (need / sf_need) if (need and sf_need) else None
            ratio = f"{r['ratio_to_sf']:.2f}" if r["ratio_to_sf"] is not None else "-"
            print(
                f"{name:<12} {str(need):>16} {ratio:>11} {r['gch_evaluations']:>9d} "
                f"{r['lf_evaluations']:>8d} {r['gain_percent']:>8.3f}"
            )
        out[layout] = table
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="experiment", required=True)
    for name, fn in (("two-turbines", two_turbines), ("row", row), ("mf", mf)):
        p = sub.add_parser(name)
        p.set_defaults(fn=fn)
        p.add_argument("--verbose", action="store_true", help="print every BO iteration")
        p.add_argument("--max-iterations", type=int, default=None, help="cap BO iterations")
        add_json_arg(p)
    sub.choices["two-turbines"].add_argument("--betas", type=float, nargs="+", default=[1, 4, 16])
    sub.choices["row"].add_argument("--max-evaluations", type=int, default=300)
    sub.choices["row"].add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    sub.choices["row"].add_argument(
        "--no-paper-rule",
        action="store_true",
        help="skip the comparison runs that stop at lambda (optimizer.finish.evaluations = 0)",
    )
    sub.choices["mf"].add_argument("--layouts", nargs="+", choices=["two", "row"], default=["two"])
    sub.choices["mf"].add_argument(
        "--gamma", type=float, default=None, help="override the MF cases' gamma_LF (paper: 8)"
    )
    sub.choices["mf"].add_argument(
        "--tolerance", type=float, default=None, help="override the MF cases' lambda [deg]"
    )
    sub.choices["mf"].add_argument(
        "--runs",
        nargs="+",
        choices=["gauss->gch", "jensen->gch", "cc->gch"],
        default=["gauss->gch", "jensen->gch"],
        help="MF runs to compare with single-fidelity GCH (always run)",
    )
    args = parser.parse_args(argv)
    limit_threads(1)
    results = args.fn(args)
    report(results, args.json, title=f"wake steering: {args.experiment}")
    return results


if __name__ == "__main__":
    main()
