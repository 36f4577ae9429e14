"""Turbine wakes in the neutral ABL: Gaussian wake growth rate k* and P2/P1 at 7D.

Runs the coarse two-turbine case (`les_solver/examples/two_turbines_coarse.yaml`, D/5, dt 1 s)
behind its cached ABL precursor, through the same `run_case` as the CLI:

1. a single turbine (the first of the case): the mean hub-height deficit
   ``u_ref(y) - u(x, y)`` is fitted at each x with a Gaussian in y plus a constant,
   ``A exp(-(y - y_c)^2 / (2 sigma^2)) + b``; a straight-line fit of its width,
   ``sigma / D = k* x / D + eps`` over 4 <= x/D <= 10, gives k* (target 0.02 - 0.05; at TI
   8.6 % the Gaussian wake model's k* is about 0.03 - 0.04). The reference ``u_ref(y)`` is the
   run's own mean hub-height profile 2D upstream of the disc, not a uniform U_inf: a 20-minute
   mean of the ABL is not uniform in y (streaks stay put for longer than that; at D/8 the
   upstream profile spans 0.7 m/s, at D/5 the uniform-reference fit needed a constant of
   -0.5 m/s), and against a uniform U_inf the fitted width follows those streaks. The
   constant b takes what is left (the faster bypass flow of a 7D-wide periodic domain).
   Two fits against the uniform U_inf of the precursor are reported beside it
   (``k_star_uniform_offset`` with the constant, ``k_star_uniform_no_offset`` without, the
   fit of the first version of this benchmark);
2. both turbines 7D apart at zero yaw: P2 / P1 (target 0.35 - 0.7).

``U_inf(z_hub)`` is the mean of the precursor's recorded inflow planes at hub height.

    nice -n 10 .venv/bin/python bench/les_wake_validation.py --json var/wake.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from scipy.optimize import curve_fit

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import add_json_arg, limit_threads, report  # noqa: E402

from les_solver.cli import run_case  # noqa: E402
from les_solver.config import CaseConfig, config_key  # noqa: E402
from les_solver.precursor import ensure_precursor, precursor_path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CASE = ROOT / "les_solver" / "examples" / "two_turbines_coarse.yaml"
K_BAND = (0.02, 0.05)
RATIO_BAND = (0.35, 0.7)


def gaussian(y: np.ndarray, amplitude: float, centre: float, sigma: float) -> np.ndarray:
    return amplitude * np.exp(-0.5 * ((y - centre) / sigma) ** 2)


def gaussian_offset(
    y: np.ndarray, amplitude: float, centre: float, sigma: float, offset: float
) -> np.ndarray:
    return gaussian(y, amplitude, centre, sigma) + offset


def wake_widths(
    x: np.ndarray,
    y: np.ndarray,
    u: np.ndarray,
    u_inf: float,
    x_turbine: float,
    diameter: float,
    y_turbine: float,
    ly: float,
    offset: bool = True,
    reference: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Gaussian fits of the deficit at each x behind the turbine.

    Args:
        x, y: slice coordinates [m], (nx,), (ny,).
        u: mean streamwise velocity on the hub-height slice [m/s], (nx, ny).
        u_inf: free-stream hub-height speed [m/s].
        x_turbine, y_turbine: the turbine position [m].
        diameter: rotor diameter [m].
        ly: spanwise period [m] (the deficit is centred on the turbine before fitting).
        offset: fit a constant background b with the Gaussian (False: b = 0).
        reference: the undisturbed mean profile u_ref(y) [m/s], (ny,); None: uniform u_inf.

    Returns:
        (x/D behind the turbine, sigma/D, amplitude/u_inf, b/u_inf), one entry per fitted x.
    """
    shifted = (y - y_turbine + ly / 2) % ly - ly / 2  # turbine at 0, periodic
    order = np.argsort(shifted)
    ys = shifted[order]
    out = []
    for i, xi in enumerate(x):
        distance = (xi - x_turbine) / diameter
        if distance <= 0.5:
            continue
        deficit = (u_inf if reference is None else reference[order]) - u[i, order]
        guess = [max(float(deficit.max()), 1e-3), 0.0, 0.5 * diameter]
        model = gaussian_offset if offset else gaussian
        try:
            params, _ = curve_fit(
                model, ys, deficit, p0=guess + [0.0] if offset else guess, maxfev=5000
            )
        except RuntimeError:
            continue
        background = params[3] if offset else 0.0
        out.append((distance, abs(params[2]) / diameter, params[0] / u_inf, background / u_inf))
    arr = np.asarray(out)
    return arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3]


def run_or_reuse(
    config: CaseConfig, yaw: list[list[float]], out: Path, dtype: torch.dtype, reuse: bool
) -> dict:
    """`run_case`, or with `reuse` the result already in `out` when it is of the same case."""
    result_path = out / "result.json"
    if reuse and result_path.is_file():
        result = json.loads(result_path.read_text())
        if result.get("case_hash") == config_key(config) and result.get("dtype") == str(
            dtype
        ).removeprefix("torch."):
            print(f"reusing {result_path}", file=sys.stderr)
            return result
    return run_case(config, yaw, out, dtype=dtype)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", type=Path, default=CASE)
    parser.add_argument("--spinup", type=float, default=None, help="override time.spinup [s]")
    parser.add_argument("--average", type=float, default=None, help="override time.average [s]")
    parser.add_argument(
        "--precursor-spinup", type=float, default=None, help="override the precursor spin-up [s]"
    )
    parser.add_argument(
        "--precursor-seed",
        type=int,
        default=None,
        help="override the precursor's seed (another realisation of the same inflow)",
    )
    parser.add_argument("--cache", type=Path, default=ROOT / "var" / "precursors")
    parser.add_argument("--out", type=Path, default=ROOT / "var" / "wake_validation")
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    parser.add_argument(
        "--single-only", action="store_true", help="only the single-turbine run (k*), no P2/P1"
    )
    parser.add_argument(
        "--reuse-runs",
        action="store_true",
        help="take a run's result from --out when it is of the same case and dtype (refit only)",
    )
    add_json_arg(parser)
    args = parser.parse_args(argv)
    limit_threads(1)
    dtype = getattr(torch, args.dtype)
    config = CaseConfig.from_yaml(args.case)
    time_cfg = dataclasses.replace(
        config.time,
        spinup=config.time.spinup if args.spinup is None else args.spinup,
        average=config.time.average if args.average is None else args.average,
    )
    precursor = dataclasses.replace(
        config.inflow.precursor,
        cache_dir=str(args.cache),
        spinup=config.inflow.precursor.spinup
        if args.precursor_spinup is None
        else args.precursor_spinup,
        seed=config.inflow.precursor.seed if args.precursor_seed is None else args.precursor_seed,
    )
    config = config.replace(
        time=time_cfg, inflow=dataclasses.replace(config.inflow, precursor=precursor)
    )
    if len(config.turbines) < 2:
        raise SystemExit(f"{args.case}: needs two turbines (the second 7D behind the first)")
    first, second = config.turbines[0], config.turbines[1]
    diameter = first.diameter

    start = time.perf_counter()
    record = ensure_precursor(config, dtype=dtype)
    precursor_s = time.perf_counter() - start
    zc = (np.arange(config.grid.nz) + 0.5) * config.domain.lz / config.grid.nz
    planes_u = record.planes[:, 0].double().numpy()  # (T, ny, nz)
    profile = planes_u.mean(axis=(0, 1))
    u_inf = float(np.interp(first.hub_height, zc, profile))
    hub_ti = float(np.interp(first.hub_height, zc, planes_u.std(axis=(0, 1))) / u_inf)

    single = run_or_reuse(
        config.replace(turbines=(first,)), [[0.0]], args.out / "single", dtype, args.reuse_runs
    )
    with np.load(args.out / "single" / "hub_slice.npz") as data:
        x, y, u = data["x"], data["y"], data["u"][0]
        u_std = data["u_std"][0] if "u_std" in data else None
    # the turbulence the turbine sees: hub TI in the turbine domain 2D upstream of the disc
    upstream = int(np.argmin(np.abs(x - (first.x - 2 * diameter))))
    turbine_ti = float(u_std[upstream].mean() / u[upstream].mean()) if u_std is not None else None
    ly = config.domain.ly

    def fit(**options: object) -> tuple[float, float, tuple[np.ndarray, ...], np.ndarray]:
        result = wake_widths(x, y, u, u_inf, first.x, diameter, first.y, ly, **options)
        window = (result[0] >= 4.0) & (result[0] <= 10.0)
        if window.sum() < 3:
            raise SystemExit(
                f"only {int(window.sum())} fitted wake stations in 4 <= x/D <= 10; "
                "the domain is too short behind the first turbine"
            )
        slope, intercept = np.polyfit(result[0][window], result[1][window], 1)
        return float(slope), float(intercept), result, window

    k_star, epsilon, fits, window = fit(reference=u[upstream])
    distance, sigma, amplitude, background = fits
    k_uniform, _, uniform, uniform_window = fit()
    k_plain, _, plain, plain_window = fit(offset=False)

    spacing = (second.x - first.x) / diameter
    two = None
    if not args.single_only:
        two = run_or_reuse(config, [[0.0, 0.0]], args.out / "two", dtype, args.reuse_runs)
    results = {
        "case": str(args.case.relative_to(ROOT) if args.case.is_relative_to(ROOT) else args.case),
        "grid": f"{config.grid.nx} x {config.grid.ny} x {config.grid.nz}",
        "dt_s": config.time.dt,
        "spinup_s": config.time.spinup,
        "average_s": config.time.average,
        "precursor_spinup_s": config.inflow.precursor.spinup,
        "precursor_seed": config.inflow.precursor.seed,
        "precursor_cache": str(precursor_path(config, dtype=dtype)),
        "precursor_wall_s": precursor_s,
        "inflow_hub_speed": u_inf,
        "inflow_hub_ti": hub_ti,
        "turbine_hub_speed": float(u[upstream].mean()),
        "turbine_hub_ti": turbine_ti,
        "k_star": float(k_star),
        "k_star_target": list(K_BAND),
        "k_star_in_band": bool(K_BAND[0] <= k_star <= K_BAND[1]),
        "epsilon_sigma0_over_D": float(epsilon),
        "k_star_uniform_offset": k_uniform,
        "k_star_uniform_no_offset": k_plain,
        "wake_fit": {
            "x_over_D": [round(float(v), 3) for v in distance[window]],
            "sigma_over_D": [round(float(v), 4) for v in sigma[window]],
            "deficit_over_U": [round(float(v), 4) for v in amplitude[window]],
            "background_over_U": [round(float(v), 4) for v in background[window]],
            "all_x_over_D": [round(float(v), 3) for v in distance],
            "all_sigma_over_D": [round(float(v), 4) for v in sigma],
            "uniform_offset_sigma_over_D": [round(float(v), 4) for v in uniform[1][uniform_window]],
            "uniform_no_offset_sigma_over_D": [round(float(v), 4) for v in plain[1][plain_window]],
        },
        "single_hub_slice": str(args.out / "single" / "hub_slice.npz"),
        "spacing_D": spacing,
        "single_turbine_power_W": single["turbines"][0]["power"],
        "run_wall_s": {"single": single["wall_time"]},
        "cells": single["cells"],
        "steps": single["steps"],
    }
    if two is not None:
        p1, p2 = (t["power"] for t in two["turbines"])
        results.update(
            {
                "p1_W": p1,
                "p2_W": p2,
                "p2_over_p1": p2 / p1,
                "p2_over_p1_target": list(RATIO_BAND),
                "p2_over_p1_in_band": bool(RATIO_BAND[0] <= p2 / p1 <= RATIO_BAND[1]),
            }
        )
        results["run_wall_s"]["two"] = two["wall_time"]
    report(results, args.json, title="turbine wakes in the neutral ABL (coarse case)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
