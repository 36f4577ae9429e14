"""A seconds-cheap stand-in for ``python -m les_solver run CASE --yaw A,B [--yaw ...] --out DIR``.

It takes the same arguments as the real LES command line and writes ``DIR/result.json`` in the
documented format (docs/architecture.md section 6), so that the service's real launcher path
(command template, detached process, harvest) is tested without running an LES. Powers follow
a smooth two-turbine wake-steering shape: the yawed front turbine loses cos^1.88 of its power,
the one behind gains as the wake is deflected. ``fail: true`` in the case makes it exit with
code 3 and no result, like a diverged run; ``fail_above: DEG`` does so when some yaw of the
batch is larger than DEG in magnitude. With ``STAND_IN_START_LOG`` set, every start appends
its ``--out`` folder to that file (one line per run started). ``status: {...}`` is written
as ``status.json`` at the start, as the real solver reports its progress.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import yaml

P_RATED = 1.9e6  # [W] at 8.2 m/s, about the NREL 5MW's


def powers(yaw_deg: list[float]) -> list[float]:
    """Per-turbine power [W] of a row of turbines for their yaw angles [deg]."""
    out = []
    for i, yaw in enumerate(yaw_deg):
        own = P_RATED * math.cos(math.radians(yaw)) ** 1.88
        if i > 0:  # in the wake of the turbine in front, less so when it is steered away
            deflection = math.sin(math.radians(yaw_deg[i - 1]))
            own *= 1.0 - 0.55 * math.exp(-((deflection / 0.35) ** 2))
        out.append(own)
    return out


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("command", choices=["run"])
    parser.add_argument("case")
    parser.add_argument("--yaw", action="append", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--dtype", default="float64")
    args = parser.parse_args()
    rank = int(os.environ.get("OMPI_COMM_WORLD_RANK", "0"))
    if rank != 0:
        return 0
    log = os.environ.get("STAND_IN_START_LOG")
    if log:
        with open(log, "a") as starts:
            starts.write(f"{args.out}\n")
    case = yaml.safe_load(Path(args.case).read_text())
    if "status" in case:  # what the real solver writes while it runs
        (Path(args.out) / "status.json").write_text(json.dumps(case["status"]))
    time.sleep(float(case.get("sleep", 0.0)))
    yaws = [abs(float(v)) for yaw in args.yaw for v in yaw.split(",")]
    if case.get("fail") or max(yaws) > float(case.get("fail_above", math.inf)):
        print("stand-in LES: CFL exceeded at step 17 (as asked by the case)", file=sys.stderr)
        return 3
    reference = sum(powers([0.0] * len(args.yaw[0].split(","))))

    def entry(yaw: list[float]) -> dict:
        p = powers(yaw)
        return {
            "yaw": yaw,
            "turbines": [{"power": v, "thrust": 0.0, "u_d": 0.0} for v in p],
            "farm_power": sum(p),
            "farm_power_se": 0.0,
            "gain": sum(p) - reference,
            "gain_se": 0.0,
            "members": 1,
        }

    sets = [entry([float(v) for v in yaw.split(",")]) for yaw in args.yaw]
    result = {
        "version": "stand-in",
        "yaw_sets": sets,
        "turbines": sets[0]["turbines"],  # the first set again, as the solver writes it
        "farm_power": sets[0]["farm_power"],
        "precursor_key": None,
        "wall_time": 0.01,
        "core_seconds": 0.01 * len(sets),
        "cells": 1,
        "steps": 1,
    }
    out = Path(args.out)
    tmp = out / ".result.json.tmp"
    tmp.write_text(json.dumps(result))
    os.replace(tmp, out / "result.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
