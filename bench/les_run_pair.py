"""Two batched LES runs on one precursor that differ in one setting (e.g. the disc's C_T):
each run's paired gains, and the difference between the runs' gains with a block-paired SE.

Both runs must hold the same yaw sets, on the same inflow members of the same precursor (the
result's ``precursor_digest``), with the same spin-up and block length. They then see the same
inflow at the same times, so the block means of one run's gain series and of the other's move
together with the inflow; the SE of their difference is the batch-means SE of the block-by-block
difference (blocks of ``time.block``, from the end of the spin-up), which leaves out the part
of each gain's error the two runs share.

Printed per yaw set: each run's gain (% of its own P0) with its paired SE, the first disc's
power ratio P1(theta)/P1(0) and the second's P2(theta)/P2(0); the difference B - A with its
block-paired SE and the correlation of the two runs' block gains; per run P0 and P2/P1 at zero
yaw.

    .venv/bin/python bench/les_run_pair.py var/gain_ct750/probe var/gain_ct787/probe \\
        --labels ct0.75 ct0.787 --json bench/records/thrust_pair_session17.json

``--pair I J`` compares set I of A with set J of B whatever their yaw angles: two studies'
picks, each a one-set run of the service on the same precursor and the same stored
reference, differenced block by block (is one pick better than the other, beyond the noise
they share?).

    .venv/bin/python bench/les_run_pair.py RUN_A RUN_B --pair 0 0 --labels mf sf
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))

from _common import add_json_arg, report  # noqa: E402
from les_early_stop import read_powers  # noqa: E402

from les_solver.diagnostics.gains import block_means  # noqa: E402


def load_run(directory: Path) -> dict[str, Any]:
    """A finished run's result, its block-mean gains per yaw set and its turbine powers."""
    result = json.loads((directory / "result.json").read_text())
    times, power = read_powers(directory / "power_timeseries.csv")  # (T, K, M, N)
    index = result.get("reference_index")
    reference = power.shape[1] - 1 if index is None else int(index)
    farm = power.mean(axis=2).sum(axis=-1)  # (T, K): member-mean farm power
    p0 = float(result["reference"]["farm_power"])
    gains = (farm - farm[:, [reference]]) / p0
    spinup = float(result["spinup"])
    block = float(result["averaging"]["block"])
    blocks = block_means(times, gains, spinup, block)  # (n, K)
    turbines = block_means(times, power.mean(axis=2), spinup, block).mean(axis=0)  # (K, N)
    sets = [ys["yaw"] for ys in result["yaw_sets"]]
    if len(sets) != power.shape[1] - 1 or index is not None:
        # the sets of the time series follow yaw_sets, the reference appended last
        raise SystemExit(f"{directory}: expected the reference as the last set of the series")
    return {
        "result": result,
        "p0": p0,
        "blocks": blocks,
        "turbines": turbines,
        "reference": reference,
        "sets": sets,
        "spinup": spinup,
        "block": block,
    }


def batch_se(values: np.ndarray) -> float:
    """Batch-means SE of the mean of ``values`` (one value per block)."""
    return float(values.std(ddof=1) / math.sqrt(len(values))) if len(values) > 1 else math.nan


def compare(
    a: dict[str, Any],
    b: dict[str, Any],
    labels: tuple[str, str],
    pair: tuple[int, int] | None = None,
) -> dict[str, Any]:
    """Per yaw set figures of runs ``a`` and ``b`` and their block-paired difference: every
    positive yaw set the two runs share, or with ``pair = (i, j)`` set i of ``a`` against set
    j of ``b``."""
    for key in ("spinup", "block"):
        if a[key] != b[key]:
            raise SystemExit(f"the runs differ in {key}: {a[key]} against {b[key]}")
    digest = (a["result"].get("precursor_digest"), b["result"].get("precursor_digest"))
    if digest[0] != digest[1]:
        raise SystemExit(f"the runs are on different precursors ({digest[0]} / {digest[1]})")
    n = min(len(a["blocks"]), len(b["blocks"]))
    out: dict[str, Any] = {
        "precursor_digest": digest[0],
        "blocks_compared": n,
        "block_s": a["block"],
    }
    for label, run in zip(labels, (a, b), strict=True):
        zero = run["turbines"][run["reference"]]
        out[f"{label}_p0_mw"] = run["p0"] / 1e6
        out[f"{label}_p2_over_p1"] = float(zero[1] / zero[0]) if len(zero) > 1 else None
        out[f"{label}_averaged_s"] = run["result"]["averaging"]["time"]
    rows = []
    if pair is not None:
        for run, i in zip((a, b), pair, strict=True):
            if not 0 <= i < len(run["sets"]):
                raise SystemExit(f"--pair: set {i} is not among the run's {len(run['sets'])}")
        pairs = [pair]
    else:  # the negative sets are the mirror images of the positive ones
        pairs = [
            (k, b["sets"].index(yaw))
            for k, yaw in enumerate(a["sets"])
            if yaw in b["sets"] and yaw[0] >= 0
        ]
    for k, j in pairs:
        ga, gb = a["blocks"][:n, k], b["blocks"][:n, j]
        yaw = a["sets"][k]
        row: dict[str, Any] = {"yaw": yaw} if b["sets"][j] == yaw else {"yaw": [yaw, b["sets"][j]]}
        for label, run, g, i in ((labels[0], a, ga, k), (labels[1], b, gb, j)):
            zero, yawed = run["turbines"][run["reference"]], run["turbines"][i]
            row[f"{label}_gain_percent"] = 100.0 * float(g.mean())
            row[f"{label}_se_percent"] = 100.0 * batch_se(g)
            row[f"{label}_p1_ratio"] = float(yawed[0] / zero[0])
            row[f"{label}_p2_ratio"] = float(yawed[1] / zero[1]) if len(zero) > 1 else None
        diff = gb - ga
        row["difference_percent"] = 100.0 * float(diff.mean())
        row["difference_se_percent"] = 100.0 * batch_se(diff)
        row["unpaired_se_percent"] = 100.0 * math.hypot(batch_se(ga), batch_se(gb))
        row["block_correlation"] = float(np.corrcoef(ga, gb)[0, 1]) if n > 2 else None
        rows.append(row)
    out["sets"] = rows
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path, help="run directory A (result.json, power_timeseries.csv)")
    parser.add_argument("b", type=Path, help="run directory B, on the same precursor")
    parser.add_argument("--labels", nargs=2, default=["A", "B"], metavar=("A", "B"))
    parser.add_argument(
        "--pair",
        nargs=2,
        type=int,
        default=None,
        metavar=("I", "J"),
        help="compare set I of A with set J of B, whatever their yaw (default: the sets they "
        "share)",
    )
    add_json_arg(parser)
    args = parser.parse_args(argv)
    pair = tuple(args.pair) if args.pair else None
    figures = compare(load_run(args.a), load_run(args.b), tuple(args.labels), pair)
    report(
        figures, args.json, title=f"two LES runs on one precursor: {' against '.join(args.labels)}"
    )
    return figures


if __name__ == "__main__":
    main()
