"""FLORIS evaluator throughput on the Horns Rev row: one batched call vs one call per yaw set.

For N random yaw sets (N = 1, 10, 100, 500) it times the project's FLORIS evaluator in its
batched form (all N sets in one ``set``/``run``, one findex per set) against the baseline of
one evaluator call per set, on the same model, in the same run, and reports yaw sets per
second (median of repeats), the time of a one-set call [ms], and the fixed and per-set parts of a
batched call's time (a straight-line fit of time against N).

    .venv/bin/python bench/floris_throughput.py [--wake-model gch] [--repeats 3] [--json OUT]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import add_json_arg, limit_threads, median_time, report  # noqa: E402


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--wake-model", default="gch")
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 10, 100, 500])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--max-single", type=int, default=100, help="time at most this many one-by-one calls"
    )
    add_json_arg(parser)
    args = parser.parse_args(argv)
    limit_threads(1)

    from service.evaluators import get_evaluator
    from service.spec import load_spec

    spec = load_spec(Path(__file__).resolve().parents[1] / "cases" / "horns_rev_row.yaml")
    fidelity = spec.highest.model_copy(update={"wake_model": args.wake_model})
    ev = get_evaluator("floris")
    rng = np.random.default_rng(0)
    ev.evaluate(spec, fidelity, np.zeros((1, spec.n_turbines)))  # build and cache the model

    rows = {}
    for n in args.sizes:
        yaw = rng.uniform(-40.0, 40.0, size=(n, spec.n_turbines))
        t_batch = median_time(lambda y=yaw: ev.evaluate(spec, fidelity, y), repeats=args.repeats)
        m = min(n, args.max_single)  # one-by-one time is linear in n: time m calls, scale
        t_single = median_time(
            lambda y=yaw[:m]: [ev.evaluate(spec, fidelity, row[None]) for row in y],
            repeats=args.repeats,
        ) * (n / m)
        rows[n] = {
            "batched_sets_per_s": n / t_batch,
            "one_by_one_sets_per_s": n / t_single,
            "batched_s": t_batch,
            "one_by_one_s": t_single,
            "speedup": t_single / t_batch,
        }
        print(
            f"N={n:4d}: batched {rows[n]['batched_sets_per_s']:9.1f} sets/s   one call per set "
            f"{rows[n]['one_by_one_sets_per_s']:7.1f} sets/s   speedup {rows[n]['speedup']:6.1f}x"
        )
    one = np.zeros((1, spec.n_turbines))
    overhead = median_time(lambda: ev.evaluate(spec, fidelity, one), repeats=max(args.repeats, 5))
    sizes = np.array(list(rows), dtype=float)
    times = np.array([r["batched_s"] for r in rows.values()])
    per_set, fixed = np.polyfit(sizes, times, 1) if len(sizes) > 1 else (np.nan, np.nan)
    results = {
        "case": "horns_rev_row",
        "wake_model": args.wake_model,
        "single_call_ms": 1e3 * overhead,
        "fixed_overhead_ms_fit": 1e3 * float(fixed),
        "marginal_ms_per_set_fit": 1e3 * float(per_set),
        "by_n": {str(k): v for k, v in rows.items()},
    }
    report(results, args.json, title="FLORIS evaluator throughput (Horns Rev row)")
    return results


if __name__ == "__main__":
    main()
