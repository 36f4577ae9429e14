"""What the loss rule (``time.loss_sigma``) would have saved, replayed on finished LES runs.

Every run directory holds the turbine powers of every batch member at every sample
(``power_timeseries.csv``) and the case it ran (``case.yaml``, as the service's LES worker
writes it, or ``--case``). This replays the run's block checks on that record: the baseline
rule (stop when every gain's paired SE is at most ``time.target_se`` of P0, at most
``time.average`` s) against the same rule plus the loss rule at each ``--sigma`` (a set more
than sigma SEs below zero yaw has converged too). Per run it prints where each rule stops,
the gains and SEs there, and the core-seconds at that point (the run's measured
``core_seconds`` pro rata to simulated time: the cost per step is constant), and in total the
core-seconds saved against the baseline rule, replayed on the same record.

    .venv/bin/python bench/les_early_stop.py var/study_sf/les_runs/study-1/evaluation-*
    .venv/bin/python bench/les_early_stop.py RUN_DIR... --sigma 2 3 --json bench/out/stop.json

The replay is exact for the rule (the same `paired_gains` and `converged_sets` the solver
calls at the same block boundaries); a run that the rule would have stopped earlier also
has, in the replay, the gain and SE it would have reported.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))

from _common import add_json_arg, report  # noqa: E402

from les_solver.config import CaseConfig  # noqa: E402
from les_solver.diagnostics.gains import converged_sets, paired_gains  # noqa: E402

COLUMN = re.compile(r"^set(\d+)_(?:member(\d+)_)?power_(\d+)$")


def read_powers(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(T,) times and (T, K, M, N) powers from a run's ``power_timeseries.csv``."""
    with open(path, newline="") as handle:
        rows = list(csv.reader(handle))
    header, data = rows[0], np.array(rows[1:], dtype=np.float64)
    index = {}
    for c, name in enumerate(header):
        match = COLUMN.match(name)
        if match:
            k, m, i = int(match[1]), int(match[2] or 0), int(match[3])
            index[(k, m, i)] = c
    if not index:
        raise SystemExit(
            f"{path}: no set<k>_..._power_<i> columns (a one-set run has no reference)"
        )
    shape = tuple(1 + max(key[j] for key in index) for j in range(3))
    power = np.empty((len(data), *shape))
    for (k, m, i), c in index.items():
        power[:, k, m, i] = data[:, c]
    return data[:, 0], power


def replay(
    times: np.ndarray,
    power: np.ndarray,
    *,
    reference: int,
    spinup: float,
    block: float,
    cap: float,
    target_se: float,
    min_blocks: int,
    loss_sigma: float | None,
    requested: int,
) -> dict[str, Any]:
    """Where the rule stops on this record, and the gains it reports there.

    The solver checks at the first sample at or past each block boundary, with every sample
    up to it (so a check sees its last block complete), and runs to the first sample at or
    past the cap: the replay cuts the record at the same samples.
    """

    def upto(t: float) -> np.ndarray:
        last = min(int(np.searchsorted(times, t - 1e-6)), len(times) - 1)
        return np.arange(len(times)) <= last

    end = min(times[-1], spinup + cap)
    check = spinup + min_blocks * block
    stop, lost = None, []
    while check <= end + 1e-6:
        cut = upto(check)
        g = paired_gains(times[cut], power[cut], reference=reference, t_start=spinup, block=block)
        p0 = g.farm_power[reference]
        done, by_loss = converged_sets(
            g.gain / p0, g.gain_se / p0, target_se=target_se, loss_sigma=loss_sigma
        )
        if done[:requested].all() and done.all():
            stop, lost = check, [int(k) for k in np.flatnonzero(by_loss[:requested])]
            break
        check += block
    cut = upto(end if stop is None else stop)
    at = float(times[cut][-1])
    g = paired_gains(times[cut], power[cut], reference=reference, t_start=spinup, block=block)
    p0 = g.farm_power[reference]
    return {
        # a record shorter than the cap that the rule does not stop (a run made with a laxer
        # rule than the one replayed) ends before the replay could: say so
        "stopped": "target"
        if stop is not None
        else ("cap" if times[-1] >= spinup + cap - 1e-6 else "record ended"),
        "simulated_time": float(at),
        "averaged_s": float(at - spinup),
        "converged_by_loss": lost,
        "gain_percent": [100 * float(x) for x in g.gain[:requested] / p0],
        "gain_se_percent": [100 * float(x) for x in g.gain_se[:requested] / p0],
    }


def run_one(directory: Path, case_path: Path | None, sigmas: list[float]) -> dict[str, Any]:
    result = json.loads((directory / "result.json").read_text())
    config = CaseConfig.from_yaml(case_path or directory / "case.yaml")
    timing = config.time
    if timing.target_se is None:
        raise SystemExit(f"{directory}: the case has no time.target_se; nothing to replay")
    times, power = read_powers(directory / result["files"]["power_timeseries"])
    requested = len(result["yaw_sets"])
    reference = result["reference_index"]
    reference = requested if reference is None else reference
    common = dict(
        reference=reference,
        spinup=timing.spinup,
        block=timing.block,
        cap=timing.average,
        target_se=timing.target_se,
        min_blocks=timing.min_blocks,
        requested=requested,
    )
    row: dict[str, Any] = {
        "run": directory.name,
        "yaw_sets": [s["yaw"] for s in result["yaw_sets"]],
        "core_seconds": result["core_seconds"],
        "simulated_time": result["simulated_time"],
        "reported_stopped": result["averaging"]["stopped"],
        "baseline": replay(times, power, loss_sigma=None, **common),
    }
    per_second = result["core_seconds"] / result["simulated_time"]
    row["baseline"]["core_seconds"] = per_second * row["baseline"]["simulated_time"]
    for sigma in sigmas:
        rule = replay(times, power, loss_sigma=sigma, **common)
        rule["core_seconds"] = per_second * rule["simulated_time"]
        row[f"loss_sigma_{sigma:g}"] = rule
    return row


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="finished run directories")
    parser.add_argument(
        "--case", type=Path, default=None, help="case file (default: RUN/case.yaml)"
    )
    parser.add_argument("--sigma", type=float, nargs="+", default=[2.0, 3.0])
    add_json_arg(parser)
    args = parser.parse_args(argv)
    rows = [
        run_one(d, args.case, args.sigma)
        for d in sorted(args.runs)
        if (d / "result.json").is_file()
    ]
    if not rows:
        raise SystemExit("no finished run (result.json) among the directories given")
    totals: dict[str, Any] = {"runs": len(rows)}
    base = sum(r["baseline"]["core_seconds"] for r in rows)
    totals["baseline_core_seconds"] = base
    for r in rows:
        b = r["baseline"]
        line = (
            f"{r['run']}: yaw {r['yaw_sets']}; baseline {b['stopped']} at {b['averaged_s']:.0f} s, "
            f"gain {b['gain_percent'][0]:+.3f} +- {b['gain_se_percent'][0]:.3f} %"
        )
        for sigma in args.sigma:
            s = r[f"loss_sigma_{sigma:g}"]
            line += (
                f"; sigma {sigma:g}: {s['stopped']} at {s['averaged_s']:.0f} s"
                + (" (loss)" if s["converged_by_loss"] else "")
                + f", {s['gain_percent'][0]:+.3f} +- {s['gain_se_percent'][0]:.3f} %"
            )
        print(line)
    print(f"baseline rule, replayed: {base:.0f} core-s over {len(rows)} runs")
    for sigma in args.sigma:
        key = f"loss_sigma_{sigma:g}"
        spent = sum(r[key]["core_seconds"] for r in rows)
        stopped = sum(1 for r in rows if r[key]["converged_by_loss"])
        totals[key] = {
            "core_seconds": spent,
            "saved_fraction": 1 - spent / base,
            "runs_stopped_by_loss": stopped,
        }
        print(
            f"loss rule sigma {sigma:g}: {spent:.0f} core-s ({100 * (1 - spent / base):.1f} % "
            f"saved against the baseline rule), {stopped} run(s) stopped by it"
        )
    results = {"runs": rows, "totals": totals}
    report(results, args.json, title="the loss rule replayed on finished LES runs")
    return results


if __name__ == "__main__":
    main()
