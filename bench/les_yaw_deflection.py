"""How far a yawed disc's wake moves sideways, against grid resolution (issue 12).

On the D/8 HF level the steered wake's deficit centroid lies about half as far off the axis as
FLORIS GCH's (docs/validation.md, item 5), which is why its yaw gains are small. This bench
separates the numerics from the turbulence: one disc (C_T' = 4/3) in a uniform laminar inflow
(slip walls, no ABL), yawed by 0, 15 and 25 deg in one batch, at several resolutions
(``--resolutions 6 8 12``: points per diameter; the kernel width follows the grid, sigma =
1.5 h), and reports per resolution and yaw:

* the wake's deficit centroid (time-mean hub-height u, within 1.5D of the axis, against the
  inflow speed) at 2, 3 and 5D behind the disc, in D;
* the lateral velocity the disc imparts, the disc-kernel average of the time-mean v just
  behind it (1D), against momentum theory's far-wake value v_w = C_T' u_d sin(yaw) / 2 (the
  lateral force F sin(yaw) over the mass flux rho A u_d through the disc);
* the disc's power ratio P(yaw) / P(0).

If the centroids agree across resolutions, the D/8 grid does not under-resolve the
deflection of a laminar wake, and the difference from GCH lies in the turbulence (or in GCH).

    OMP_NUM_THREADS=1 .venv/bin/python bench/les_yaw_deflection.py --resolutions 8 12 \\
        --json bench/out/yaw_deflection.json
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import add_json_arg, limit_threads, report  # noqa: E402
from les_disc_validation import CT_PRIME, SPEED, D, disc_case  # noqa: E402

from les_solver.config import CaseConfig  # noqa: E402
from les_solver.physics.turbines import ActuatorDiscs  # noqa: E402
from les_solver.simulation import Simulation, grid_from_config  # noqa: E402

STATIONS_D = (2.0, 3.0, 5.0)
YAWS = (0.0, 15.0, 25.0)


def case_at(points_per_d: float) -> CaseConfig:
    """One disc 1.5D behind the inlet of a 9D x 5D x 5D uniform-inflow box (fringe: last 20 %)."""
    return disc_case(points_per_d, length_d=9.0, cross_d=5.0, x_d=1.5)


def centroid(u: np.ndarray, y: np.ndarray, axis: float) -> float:
    """Lateral centroid [m] of the deficit ``SPEED - u`` within 1.5D of ``axis``."""
    near = np.abs(y - axis) <= 1.5 * D
    deficit = np.clip(SPEED - u[near], 0.0, None)
    return float((deficit * y[near]).sum() / deficit.sum())


def run(points_per_d: float, t_end: float, average_from: float) -> dict:
    case = case_at(points_per_d)
    grid = grid_from_config(case, dtype=torch.float32)
    discs = ActuatorDiscs(case.turbines, grid, yaw_deg=[[y] for y in YAWS], rho=1.0)
    sim = Simulation(case, [discs], batch=len(YAWS), dtype=torch.float32)
    turbine = case.turbines[0]
    k = int(np.argmin(np.abs(grid.zc.cpu().numpy() - turbine.hub_height)))
    sums = {"u": None, "v": None, "n": 0, "power": np.zeros(len(YAWS))}

    def accumulate(s: Simulation) -> bool:
        if s.t < average_from:
            return False
        state = s.state
        u = state.u[:, :, :, k].double()
        v = state.v[:, :, :, k].double()
        sums["u"] = u if sums["u"] is None else sums["u"] + u
        sums["v"] = v if sums["v"] is None else sums["v"] + v
        sums["n"] += 1
        sums["power"] += discs.power[:, 0].double().cpu().numpy()
        return False

    started = time.perf_counter()
    sim.run(t_end, callback=accumulate)
    wall = time.perf_counter() - started
    n = max(sums["n"], 1)
    u = (sums["u"] / n).cpu().numpy()  # (B, nx, ny) at hub height
    v = (sums["v"] / n).cpu().numpy()
    power = sums["power"] / n
    x = grid.x.cpu().double().numpy()
    y = grid.y.cpu().double().numpy()
    u_d = discs.disc_velocity[:, 0].double().cpu().numpy()
    rows = {}
    for b, yaw in enumerate(YAWS):
        offsets = []
        for xd in STATIONS_D:
            i = int(np.argmin(np.abs(x - (turbine.x + xd * D))))
            offsets.append((centroid(u[b, i], y, turbine.y) - turbine.y) / D)
        i1 = int(np.argmin(np.abs(x - (turbine.x + D))))
        disc_span = np.abs(y - turbine.y) <= 0.5 * D
        v_behind = float(v[b, i1, disc_span].mean())
        v_theory = 0.5 * CT_PRIME * float(u_d[b]) * math.sin(math.radians(yaw))
        rows[f"{yaw:g}"] = {
            "offset_d": offsets,
            "v_behind_1d_over_u": v_behind / SPEED,
            "v_far_wake_theory_over_u": -v_theory / SPEED,
            "power_ratio": float(power[b] / power[0]),
        }
    return {
        "points_per_d": points_per_d,
        "grid": [grid.nx, grid.ny, grid.nz],
        "steps": sim.steps,
        "samples": sums["n"],
        "wall_s": wall,
        "yaws": rows,
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--resolutions", type=float, nargs="+", default=[8.0, 12.0])
    parser.add_argument("--t-end", type=float, default=360.0, help="simulated time [s]")
    parser.add_argument("--average-from", type=float, default=240.0, help="[s]")
    add_json_arg(parser)
    args = parser.parse_args(argv)
    limit_threads()
    figures: dict = {"stations_d": list(STATIONS_D), "yaws_deg": list(YAWS)}
    for ppd in args.resolutions:
        figures[f"D/{ppd:g}"] = run(ppd, args.t_end, args.average_from)
    report(figures, args.json, title="yawed disc wake offset against resolution (laminar)")
    return figures


if __name__ == "__main__":
    main()
