"""A yaw set's LES gain with the zero-yaw reference stored once per precursor, against the same
set with the reference simulated in its own batch: cost per yaw set, gain, SE, and how well
the stored reference stands in for the one in the batch.

Three runs of the case (``les_solver run``, float32, ``mpirun -n RANKS``), one after another:

1. the baseline: the yaw set with its zero-yaw reference in the batch (``time.reference:
   batch``, today's runs: 3 simulated members at D/8, the reference being its own mirror);
2. zero yaw alone with ``time.reference: cached``: it simulates the stored reference (one
   member, to the cap), once per precursor, and answers from it;
3. the yaw set with ``time.reference: cached``: 2 simulated members, paired with the stored
   series.

Printed: per run, the core-seconds, core-minutes per yaw set, the averaging and why it
stopped, and the gain with its paired SE; the stored reference's cost, and per run spread
over ``--runs`` runs of a study (it is paid once per precursor); the gain of run 3 minus run
1; and the in-batch reference of run 1 against the stored one over run 1's blocks (the mean
and RMS of the block-mean differences, in % of P0: what pairing with the stored run instead
of the batch's own adds to a gain's error).

    OMP_NUM_THREADS=1 .venv/bin/python bench/les_reference_cache.py --yaw 12.5,0 --ranks 2 \\
        --out var/refcache --json bench/out/les_reference_cache.json

``--reuse`` reads the finished runs in ``--out`` instead of running them; ``--resume`` runs only
those without a ``result.json`` there (a bench stopped half-way goes on).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))

from _common import add_json_arg, case_with_time, report, run_les_cli  # noqa: E402
from les_early_stop import read_powers  # noqa: E402

from les_solver.diagnostics.gains import block_means  # noqa: E402

CASE = ROOT / "les_solver" / "examples" / "two_turbines_d8.yaml"
TARGET_CORE_MIN = 15.0  # the cost target per yaw set, on one core


def summary(directory: Path) -> dict[str, Any]:
    """Cost, averaging and the first set's gain of a finished run."""
    result = json.loads((directory / "result.json").read_text())
    first = result["yaw_sets"][0]
    averaging = result["averaging"]
    return {
        "run": str(directory),
        "yaw_deg": first["yaw"],
        "core_seconds": result["core_seconds"],
        "core_minutes_per_yaw_set": result["core_seconds_per_yaw_set"] / 60.0,
        "wall_s": result["wall_time"],
        "simulated_batch": result["simulated_batch"],
        "averaged_s": averaging["time"],
        "stopped": averaging["stopped"],
        "blocks": averaging["blocks"],
        "gain_percent": 100.0 * first["gain_relative"],
        "gain_se_percent": None
        if first.get("gain_se_relative") is None
        else 100.0 * first["gain_se_relative"],
        "p0_w": result["reference"]["farm_power"],
        "peak_rss_mb": result["peak_rss_mb"],
        "reference_run": result.get("reference_run"),
    }


def reference_agreement(batch: Path, stored: Path, t_start: float, block: float) -> dict:
    """The in-batch reference of run ``batch`` against the stored reference, block by block.

    Both are zero yaw on the same members; the stored series is interpolated in time onto
    the batch run's samples, as a cached run pairs with it.
    """
    result = json.loads((batch / "result.json").read_text())
    index = result.get("reference_index")
    times, power = read_powers(batch / "power_timeseries.csv")
    reference = power.shape[1] - 1 if index is None else int(index)
    in_batch = power[:, reference].mean(axis=1).sum(axis=-1)  # farm power, member mean
    stored_times, stored_power = read_powers(stored / "power_timeseries.csv")
    farm = stored_power[:, 0].mean(axis=1).sum(axis=-1)
    inside = times <= stored_times[-1]
    interpolated = np.interp(times[inside], stored_times, farm)
    diff = block_means(times[inside], in_batch[inside] - interpolated, t_start, block)
    p0 = float(result["reference"]["farm_power"])
    return {
        "blocks": int(diff.shape[0]),
        "mean_block_difference_percent": 100.0 * float(diff.mean()) / p0 if diff.size else None,
        "rms_block_difference_percent": 100.0 * math.sqrt(float((diff**2).mean())) / p0
        if diff.size
        else None,
        "max_abs_block_difference_percent": 100.0 * float(np.abs(diff).max()) / p0
        if diff.size
        else None,
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", type=Path, default=CASE, help="LES case file")
    parser.add_argument("--yaw", default="12.5,0", help="the yaw set, one angle per turbine")
    parser.add_argument("--ranks", type=int, default=1, help="MPI ranks (mpirun)")
    parser.add_argument("--runs", type=int, default=20, help="runs that share one reference")
    parser.add_argument("--out", type=Path, default=ROOT / "var" / "refcache")
    parser.add_argument("--cache", type=Path, default=ROOT / "var" / "precursors")
    parser.add_argument("--reuse", action="store_true", help="read finished runs in --out")
    parser.add_argument(
        "--resume", action="store_true", help="run only the runs --out has no result of"
    )
    add_json_arg(parser)
    args = parser.parse_args(argv)
    batch_case = case_with_time(args.case, args.out, "batch", reference="batch")
    cached_case = case_with_time(args.case, args.out, "cached", reference="cached")
    zero = ",".join("0" for _ in args.yaw.split(","))
    runs = {
        "batch": (batch_case, args.yaw),
        "stored_reference": (cached_case, zero),
        "cached": (cached_case, args.yaw),
    }
    if not args.reuse:
        for name, (case, yaw) in runs.items():
            if args.resume and (args.out / name / "result.json").is_file():
                print(f"== {name}: finished before, read from {args.out / name}", flush=True)
                continue
            print(f"== {name}: {case.name} --yaw {yaw}", flush=True)
            run_les_cli(case, args.out / name, args.cache, [yaw], args.ranks)
    rows = {name: summary(args.out / name) for name in runs}
    stored_info = rows["cached"]["reference_run"] or {}
    if stored_info.get("source") != "cached":
        raise SystemExit(f"{args.out / 'cached'}: not paired with a stored reference")
    stored_dir = Path(stored_info["directory"])
    build = float(stored_info["core_seconds"])
    timing = yaml.safe_load(args.case.read_text())["time"]
    agreement = reference_agreement(
        args.out / "batch", stored_dir, float(timing["spinup"]), float(timing.get("block", 300))
    )
    batch, cached = rows["batch"], rows["cached"]
    per_set = {
        "batch_core_min": batch["core_minutes_per_yaw_set"],
        "cached_core_min": cached["core_minutes_per_yaw_set"],
        "cached_with_share_of_reference_core_min": cached["core_minutes_per_yaw_set"]
        + build / 60.0 / args.runs,
        "target_core_min": TARGET_CORE_MIN,
    }
    per_set["cached_over_batch"] = per_set["cached_core_min"] / per_set["batch_core_min"]
    # at equal averaging: cost per simulated second of the whole run (spin-up included)
    results = {
        "yaw": args.yaw,
        "runs": rows,
        "stored_reference": {
            "directory": str(stored_dir),
            "core_seconds": build,
            "spread_over_runs": args.runs,
        },
        "per_yaw_set": per_set,
        "gain_cached_minus_batch_percent": cached["gain_percent"] - batch["gain_percent"],
        "reference_agreement": agreement,
    }
    for name, row in rows.items():
        se = row["gain_se_percent"]
        print(
            f"{name}: {row['core_seconds']:.0f} core-s ({row['core_minutes_per_yaw_set']:.1f} "
            f"core-min per yaw set), {row['simulated_batch']} simulated member(s), averaged "
            f"{row['averaged_s']:.0f} s ({row['stopped']}), gain {row['gain_percent']:+.3f}"
            + ("" if se is None else f" +- {se:.3f}")
            + " % of P0"
        )
    print(
        f"per yaw set: batch {per_set['batch_core_min']:.1f} core-min, cached "
        f"{per_set['cached_core_min']:.1f} ({per_set['cached_over_batch']:.2f} x), with 1/"
        f"{args.runs} of the stored reference's {build:.0f} core-s: "
        f"{per_set['cached_with_share_of_reference_core_min']:.1f} core-min "
        f"(target {TARGET_CORE_MIN:g})"
    )
    print(
        f"gain cached - batch: {results['gain_cached_minus_batch_percent']:+.3f} % of P0; "
        f"in-batch reference - stored, over {agreement['blocks']} blocks: mean "
        f"{agreement['mean_block_difference_percent']:+.3f} %, RMS "
        f"{agreement['rms_block_difference_percent']:.3f} % of P0"
    )
    report(results, args.json, title="Stored zero-yaw reference against one in the batch")
    return results


if __name__ == "__main__":
    main()
