"""The Horns Rev row in LES at zero yaw: P_i / P_1 along the row beside FLORIS GCH (issue 13).

Runs `les_solver/examples/horns_rev_row_d8.yaml` (10 discs 7D apart, 74D x 7D x 500 m, D/8,
float32) once at zero yaw under ``mpirun -n RANKS`` (z-slabs, one thread per rank), then
prints per turbine the LES's mean power relative to the first turbine's, with its
batch-means SE (blocks of 300 s), beside FLORIS v4 GCH on the same inflow (the precursor's
hub speed and TI), and the run's wall time and core-hours. Plot:
`docs/validation/row_profile.png`.

    OMP_NUM_THREADS=1 .venv/bin/python bench/les_row_profile.py --ranks 2 \\
        --json bench/out/row_d8.json

`--reuse` reads the run's result.json (with `--partial` also its progress.json) from `--out`
and runs nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import add_json_arg, report, run_les_cli  # noqa: E402
from les_inflow_validation import WINDOW, measure  # noqa: E402

from les_solver.config import CaseConfig  # noqa: E402
from les_solver.io import PROGRESS_FILE, RESULT_FILE  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CASE = ROOT / "les_solver" / "examples" / "horns_rev_row_d8.yaml"


def run(case: Path, out: Path, cache: Path, ranks: int) -> None:
    """One zero-yaw run of ``case`` through the CLI under mpirun."""
    n = len(CaseConfig.from_yaml(case).turbines)
    run_les_cli(case, out, cache, [",".join(["0"] * n)], ranks)


def read(out: Path, partial: bool) -> dict | None:
    for name in (RESULT_FILE, PROGRESS_FILE) if partial else (RESULT_FILE,):
        path = out / name
        if path.is_file():
            result = json.loads(path.read_text())
            result["finished"] = name == RESULT_FILE
            return result
    return None


def gch_profile(x: list[float], y: list[float], speed: float, ti: float) -> list[float]:
    """FLORIS v4 GCH P_i / P_1 at zero yaw for turbines at (x, y) [m], wind from 270 deg."""
    from floris import FlorisModel

    config = FlorisModel.get_defaults()
    config["logging"]["console"]["enable"] = False
    config["farm"]["layout_x"] = list(x)
    config["farm"]["layout_y"] = list(y)
    config["farm"]["turbine_type"] = ["nrel_5MW"]
    model = FlorisModel(config)
    model.set(wind_speeds=[speed], wind_directions=[270.0], turbulence_intensities=[ti])
    model.run()
    power = model.get_turbine_powers()[0]
    return [float(p / power[0]) for p in power]


def profile(result: dict) -> list[dict]:
    """P_i / P_1 of the zero-yaw set with a first-order SE (the SEs of P_i and P_1 combined
    as if independent, an upper bound when they are positively correlated)."""
    turbines = result["yaw_sets"][0]["turbines"]
    p1, se1 = turbines[0]["power"], turbines[0]["power_se"]
    rows = []
    for t in turbines:
        ratio = t["power"] / p1
        se = None
        if t["power_se"] is not None and se1 is not None:
            se = ratio * math.hypot(t["power_se"] / t["power"], se1 / p1)
        rows.append(
            {"index": t["index"], "x": t["x"], "power": t["power"], "ratio": ratio, "se": se}
        )
    return rows


def plot(rows: list[dict], gch: list[float], path: Path, note: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    index = [r["index"] + 1 for r in rows]
    ax.errorbar(
        index,
        [r["ratio"] for r in rows],
        yerr=[2 * (r["se"] or 0.0) for r in rows],
        fmt="o",
        capsize=3,
        label="LES D/8 (2 SE)",
    )
    ax.plot(index, gch, "s-", label="FLORIS GCH, same inflow")
    ax.set_xlabel("turbine along the row (7D apart)")
    ax.set_ylabel("P_i / P_1")
    ax.set_xticks(index)
    ax.set_ylim(0.0, 1.1)
    ax.set_title(note, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--case", type=Path, default=CASE)
    parser.add_argument("--out", type=Path, default=ROOT / "var" / "row_d8")
    parser.add_argument("--cache", type=Path, default=ROOT / "var" / "precursors")
    parser.add_argument("--ranks", type=int, default=2)
    parser.add_argument("--reuse", action="store_true", help="read the result, run nothing")
    parser.add_argument("--partial", action="store_true", help="with --reuse: progress.json too")
    parser.add_argument(
        "--plot", type=Path, default=ROOT / "docs" / "validation" / "row_profile.png"
    )
    add_json_arg(parser)
    args = parser.parse_args(argv)
    if not args.reuse:
        run(args.case, args.out, args.cache, args.ranks)
    result = read(args.out, args.partial or not args.reuse)
    if result is None:
        raise SystemExit(f"no result under {args.out}")
    config = CaseConfig.from_yaml(args.case)
    settings = dataclasses.replace(config.inflow.precursor, cache_dir=str(args.cache))
    config = config.replace(inflow=dataclasses.replace(config.inflow, precursor=settings))
    inflow = measure(config, torch.float32, WINDOW)  # the cached precursor's hub speed and TI
    speed, ti = inflow["u_hub_mean"], inflow["hub_ti"]
    rows = profile(result)
    gch = gch_profile([t.x for t in config.turbines], [0.0] * len(rows), speed, ti)
    for r, g in zip(rows, gch, strict=True):
        r["gch"] = g
    core_h = result["core_seconds"] / 3600.0
    figures = {
        "finished": result["finished"],
        "ranks": result["ranks"],
        "cells": result["cells"],
        "steps": result["steps"],
        "dt_mean_s": result["dt"],
        "simulated_s": result["simulated_time"],
        "averaged_s": result["averaging"]["time"],
        "blocks": result["averaging"]["blocks"],
        "wall_h": result["wall_time"] / 3600.0,
        "core_h": core_h,
        "wall_s_per_step": result["wall_time"] / max(result["steps"], 1),
        "peak_rss_mb": result.get("peak_rss_mb"),
        "inflow": {"speed": speed, "ti": ti},
        "profile": rows,
        "les_p10_over_p1": rows[-1]["ratio"],
        "gch_p10_over_p1": gch[-1],
        "les_p2_over_p1": rows[1]["ratio"],
        "gch_p2_over_p1": gch[1],
    }
    state = "finished" if result["finished"] else "partial (running)"
    plot(
        rows,
        gch,
        args.plot,
        f"Horns Rev row, zero yaw, LES D/8 {state}, {figures['averaged_s']:.0f} s averaged; "
        f"U {speed:.2f} m/s, TI {100 * ti:.1f} %",
    )
    figures["plot"] = str(args.plot)
    report(figures, args.json, title="Horns Rev row at zero yaw: LES (D/8) against FLORIS GCH")
    return figures


if __name__ == "__main__":
    main()
