"""Actuator disc in a uniform laminar inflow: C_P against momentum theory, power against yaw.

One batched LES run advances B yaw sets of a single disc with C_T' = 4/3 (a = 1/4) in a
uniform inflow (slip bottom and top, periodic sides; the fringe restores the inflow), and
prints, each beside its reference:

* C_P = P / (1/2 rho A U^3) at zero yaw, with the Shapiro et al. (2019) smoothing correction
  (see `les_solver.physics.turbines`), against momentum theory's 0.5625 (target: within 5 %);
* the exponent p of a least-squares fit P(yaw) / P(0) = cos(yaw)^p over the yaws, against the
  target band [1.5, 2.2] (FLORIS uses 1.88 for the NREL 5MW; a disc whose induction does not
  respond to yaw gives 3);
* optionally (--uncorrected) the same run without the correction, to show what it does.

    nice -n 10 .venv/bin/python bench/les_disc_validation.py --json var/disc.json
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import add_json_arg, limit_threads, report  # noqa: E402

from les_solver.config import CaseConfig  # noqa: E402
from les_solver.physics.turbines import (  # noqa: E402
    ActuatorDiscs,
    momentum_theory_power_coefficient,
)
from les_solver.simulation import Simulation, grid_from_config  # noqa: E402

D = 126.0
CT_PRIME = 4.0 / 3.0
SPEED = 8.0
P_BAND = (1.5, 2.2)


def disc_case(points_per_d: float, length_d: float, cross_d: float, x_d: float) -> CaseConfig:
    """A single disc at hub = mid-height in a uniform-inflow box (sizes in diameters)."""
    nx = 2 * round(length_d * points_per_d / 2)
    nyz = 2 * round(cross_d * points_per_d / 2)
    return CaseConfig.from_dict(
        {
            "domain": {"lx": length_d * D, "ly": cross_d * D, "lz": cross_d * D},
            "grid": {"nx": nx, "ny": nyz, "nz": nyz},
            "time": {"cfl": 0.4},
            "physics": {"sgs": "smagorinsky", "bottom": "slip", "pressure_gradient": False},
            "inflow": {"kind": "uniform", "speed": SPEED, "fringe_start": 0.8},
            "turbines": [
                {
                    "x": x_d * D,
                    "y": cross_d * D / 2,
                    "hub_height": cross_d * D / 2,
                    "ct_prime": CT_PRIME,
                }
            ],
        }
    )


def fit_cos_exponent(yaws_deg: list[float], ratios: list[float]) -> float:
    """Least-squares p of ln(P/P0) = p ln(cos(yaw)) over the yawed members (yaw != 0)."""
    pairs = [
        (math.log(math.cos(math.radians(y))), math.log(r))
        for y, r in zip(yaws_deg, ratios, strict=True)
        if abs(y) > 1e-9
    ]
    return sum(x * y for x, y in pairs) / sum(x * x for x, _ in pairs)


def run_disc(
    case: CaseConfig,
    yaws_deg: list[float],
    t_end: float,
    dtype: torch.dtype,
    correct: bool = True,
) -> dict[str, object]:
    """Run the batched disc case to ``t_end`` [s]; C_P per yaw from the last 20 % of samples."""
    grid = grid_from_config(case, dtype=dtype)
    discs = ActuatorDiscs(
        case.turbines, grid, yaw_deg=[[y] for y in yaws_deg], rho=1.0, correct_filtering=correct
    )
    sim = Simulation(case, [discs], batch=len(yaws_deg), dtype=dtype)
    reference = 0.5 * 1.0 * math.pi * D**2 / 4 * SPEED**3
    samples: list[tuple[float, list[float]]] = []
    start = time.perf_counter()
    sim.run(
        t_end, callback=lambda s: samples.append((s.t, (discs.power[:, 0] / reference).tolist()))
    )
    wall = time.perf_counter() - start
    window = [cp for t, cp in samples if t >= 0.8 * t_end]
    cp = [sum(c[b] for c in window) / len(window) for b in range(len(yaws_deg))]
    half = [cp for t, cp in samples if 0.6 * t_end <= t < 0.8 * t_end]
    drift = abs(sum(c[0] for c in half) / len(half) - cp[0]) / cp[0] if half else float("nan")
    ratios = [c / cp[0] for c in cp]
    return {
        "cp": cp,
        "ratios": ratios,
        "p": fit_cos_exponent(yaws_deg, ratios) if len(yaws_deg) > 1 else float("nan"),
        "drift": drift,
        "correction_M": discs.correction[:, 0].tolist(),
        "filter_width_over_D": discs.filter_width / D,
        "cells": grid.cells,
        "steps": sim.steps,
        "wall_s": wall,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points-per-d", type=float, default=8.0, help="grid points per D")
    parser.add_argument("--length", type=float, default=8.0, help="domain length [D]")
    parser.add_argument("--cross", type=float, default=5.0, help="cross-section side [D]")
    parser.add_argument("--x", type=float, default=2.5, help="disc position [D]")
    parser.add_argument("--t-end", type=float, default=60.0, help="simulated time [s]")
    parser.add_argument("--yaws", default="0,10,20,30", help="yaw angles [deg]")
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    parser.add_argument("--uncorrected", action="store_true", help="also run without M")
    add_json_arg(parser)
    args = parser.parse_args(argv)
    limit_threads(1)
    dtype = getattr(torch, args.dtype)
    yaws = [float(y) for y in args.yaws.split(",")]
    case = disc_case(args.points_per_d, args.length, args.cross, args.x)
    corrected = run_disc(case, yaws, args.t_end, dtype)
    theory = momentum_theory_power_coefficient(CT_PRIME)
    cp0 = corrected["cp"][0]  # type: ignore[index]
    results: dict[str, object] = {
        "grid": f"D/{args.points_per_d:g}, {args.length:g}D x {args.cross:g}D x {args.cross:g}D",
        "yaws_deg": yaws,
        "cp_les": cp0,
        "cp_momentum_theory": theory,
        "cp_error_percent": 100 * (cp0 - theory) / theory,
        "cp_within_5_percent": abs(cp0 - theory) <= 0.05 * theory,
        "cos_exponent_p": corrected["p"],
        "p_target_band": list(P_BAND),
        "p_floris_nrel5mw": 1.88,
        "p_in_band": P_BAND[0] <= corrected["p"] <= P_BAND[1],  # type: ignore[operator]
        "power_ratio_vs_yaw": corrected["ratios"],
        "cos3_ratio_vs_yaw": [math.cos(math.radians(y)) ** 3 for y in yaws],
        "corrected_run": corrected,
    }
    if args.uncorrected:
        plain = run_disc(case, yaws, args.t_end, dtype, correct=False)
        results["cp_les_uncorrected"] = plain["cp"][0]  # type: ignore[index]
        results["cos_exponent_p_uncorrected"] = plain["p"]
        results["uncorrected_run"] = plain
    report(results, args.json, title="actuator disc in uniform laminar inflow (C_T' = 4/3)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
