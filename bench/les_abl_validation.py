"""Neutral ABL precursor validation: log law at hub height, hub TI, linear total stress.

Runs the periodic precursor (u* = 0.442 m/s, delta = 504 m, z0 = 0.05 m, Smagorinsky C_s =
0.14 with Mason-Thomson n = 3, log-law wall, slip top) on a coarse grid, spins it up,
averages, and prints each figure next to its target:

* U(90 m) within 5 % of the log law u*/kappa ln(90/z0) = 8.28 m/s,
* hub-height TI = sigma_u / U in 6-11 % (paper 8.6 %),
* resolved + SGS shear stress within 10 % of u*^2 (1 - z/delta) below 0.8 delta.

    nice -n 10 .venv/bin/python bench/les_abl_validation.py --json var/abl.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import torch

from les_solver.config import CaseConfig
from les_solver.operators import c2f
from les_solver.simulation import Simulation

USTAR, DELTA, Z0, KAPPA, HUB = 0.442, 504.0, 0.05, 0.4, 90.0


def build_case(args: argparse.Namespace) -> CaseConfig:
    return CaseConfig.from_dict(
        {
            "domain": {"lx": args.lx, "ly": args.ly, "lz": DELTA},
            "grid": {"nx": args.nx, "ny": args.ny, "nz": args.nz},
            "time": {"cfl": args.cfl, "spinup": args.spinup, "average": args.average},
            "physics": {
                "ustar": USTAR,
                "delta": DELTA,
                "z0": Z0,
                "cs": 0.14,
                "filter_factor": args.filter_factor,
                "wall_sample_cell": args.wall_sample_cell,
            },
            "inflow": {"kind": "periodic", "precursor": {"seed": args.seed}},
        }
    )


def interpolate(z: torch.Tensor, values: torch.Tensor, at: float) -> float:
    """Linear interpolation of a profile (nz,) at height `at`."""
    i = int(torch.searchsorted(z, torch.tensor(at, dtype=z.dtype))) - 1
    i = min(max(i, 0), len(z) - 2)
    weight = (at - float(z[i])) / float(z[i + 1] - z[i])
    return float((1 - weight) * values[i] + weight * values[i + 1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nx", type=int, default=48)
    parser.add_argument("--ny", type=int, default=24)
    parser.add_argument("--nz", type=int, default=32)
    parser.add_argument("--lx", type=float, default=2016.0)
    parser.add_argument("--ly", type=float, default=1008.0)
    parser.add_argument("--cfl", type=float, default=0.4)
    parser.add_argument("--spinup", type=float, default=12000.0, help="simulated seconds")
    parser.add_argument("--average", type=float, default=8000.0, help="simulated seconds")
    parser.add_argument("--sample-every", type=int, default=5, help="steps between samples")
    parser.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--filter-factor", type=float, default=1.5, help="physics.filter_factor")
    parser.add_argument("--wall-sample-cell", type=int, default=2, help="physics.wall_sample_cell")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    case = build_case(args)
    sim = Simulation(case, dtype=getattr(torch, args.dtype))
    grid = sim.grid
    started = time.perf_counter()
    last = [started]

    def progress(s: Simulation) -> None:
        now = time.perf_counter()
        if now - last[0] > 30:
            last[0] = now
            u = s.state.u
            wall_stress = -float(s.sgs_shear_stress()[0][..., 0].mean()) / USTAR**2
            print(
                f"t = {s.t:8.0f} s  steps {s.steps}  dt {s.dt:.2f} s  U(top) "
                f"{float(u[..., -1].mean()):.2f} m/s  wall stress {wall_stress:.2f} u*^2  "
                f"rms w {float(s.state.w.std()):.3f} m/s  wall {now - started:.0f} s",
                file=sys.stderr,
                flush=True,
            )

    sim.run(args.spinup, callback=progress)
    spun_up = time.perf_counter()
    sums: dict[str, torch.Tensor] = {}
    samples = 0

    def accumulate(s: Simulation) -> None:
        nonlocal samples
        progress(s)
        if s.steps % args.sample_every:
            return
        st = s.state
        u_plane = st.u.mean(dim=(1, 2), keepdim=True)
        fluctuation = st.u - u_plane
        tau_xz = s.sgs_shear_stress()[0]
        values = {
            "u": st.u.mean(dim=(0, 1, 2)),
            "uu": (fluctuation**2).mean(dim=(0, 1, 2)),
            "uw": (c2f(fluctuation) * st.w).mean(dim=(0, 1, 2)),
            "sgs": tau_xz.mean(dim=(0, 1, 2)),
        }
        for key, value in values.items():
            sums[key] = sums.get(key, 0.0) + value.to(torch.float64)
        samples += 1

    sim.run(args.spinup + args.average, callback=accumulate)
    finished = time.perf_counter()
    mean = {k: v / samples for k, v in sums.items()}
    zc = grid.zc.to(torch.float64)
    zf = grid.zf.to(torch.float64)
    # u' includes the slow drift of the plane mean in time: add it for the TI
    u_hub = interpolate(zc, mean["u"], HUB)
    sigma_hub = math.sqrt(interpolate(zc, mean["uu"], HUB))
    ti_hub = sigma_hub / u_hub
    total = -(mean["uw"] + mean["sgs"]) / USTAR**2
    target = 1.0 - zf / DELTA
    below = (zf < 0.8 * DELTA) & (zf > 0)
    stress_error = float((total[below] - target[below]).abs().max())
    log_law_hub = USTAR / KAPPA * math.log(HUB / Z0)
    results = {
        "grid": [args.nx, args.ny, args.nz],
        "domain_m": [args.lx, args.ly, DELTA],
        "dtype": args.dtype,
        "filter_factor": args.filter_factor,
        "wall_sample_cell": args.wall_sample_cell,
        "spinup_s": args.spinup,
        "average_s": args.average,
        "steps": sim.steps,
        "samples": samples,
        "wall_time_s": finished - started,
        "spinup_wall_time_s": spun_up - started,
        "u_hub_m_s": u_hub,
        "u_hub_log_law_m_s": log_law_hub,
        "u_hub_error": u_hub / log_law_hub - 1.0,
        "ti_hub": ti_hub,
        "wall_stress_over_ustar2": float(-mean["sgs"][0]) / USTAR**2,
        "max_stress_error_below_0.8delta": stress_error,
        "profile_z_m": zc.tolist(),
        "profile_u_m_s": mean["u"].tolist(),
        "stress_z_m": zf.tolist(),
        "stress_total_over_ustar2": total.tolist(),
        "stress_resolved_over_ustar2": (-mean["uw"] / USTAR**2).tolist(),
    }
    ok_u = abs(results["u_hub_error"]) <= 0.05
    ok_ti = 0.06 <= ti_hub <= 0.11
    ok_stress = stress_error <= 0.10
    print(
        f"grid {args.nx} x {args.ny} x {args.nz}, {args.dtype}, {sim.steps} steps, "
        f"{samples} samples, wall {finished - started:.0f} s"
    )
    print(
        f"U(90 m)      {u_hub:6.3f} m/s   target {log_law_hub:.2f} +- 5 %   "
        f"({100 * results['u_hub_error']:+.1f} %)  {'PASS' if ok_u else 'FAIL'}"
    )
    print(
        f"TI(90 m)     {100 * ti_hub:6.2f} %     target 6-11 % (paper 8.6 %)   "
        f"{'PASS' if ok_ti else 'FAIL'}"
    )
    print(f"wall stress  {results['wall_stress_over_ustar2']:6.3f} u*^2  target 1")
    print(
        f"total stress max |error| below 0.8 delta {stress_error:.3f} u*^2  target <= 0.10   "
        f"{'PASS' if ok_stress else 'FAIL'}"
    )
    print("   z [m]   U [m/s]  total/u*^2  target")
    for k in range(grid.nz):
        print(
            f"{float(zc[k]):8.1f}  {float(mean['u'][k]):7.3f}  "
            f"{float(total[k]):9.3f}  {float(target[k]):7.3f}   (stress at z = {float(zf[k]):.1f})"
        )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
