"""Inflow without locked streaks: spanwise uniformity and TI of a case's precursor (issue 12).

Computes (or loads from the cache) the precursor of a case and measures, from its recorded
inflow planes at x = 0:

* the spanwise spread of the 20-minute mean hub-height u, (max_y - min_y) / mean (target:
  below 5 % of U; the plain periodic D/5 precursor gave 21 %), as recorded and averaged over
  the case's inflow members (what a yaw set's power is averaged over);
* the correlation in y of the two consecutive 10-minute means (0.88 for the plain periodic
  box: the streaks stay where they are);
* the hub TI, std of u over t and y over its mean (target 8.6 +- 1 % for the HF level).

`--shift` overrides `inflow.precursor.shift` (0: the plain periodic box, the "before"),
`--spinup` the precursor's spin-up and `--record` the recorded time; the results are keyed
like any precursor, so a later run of the same case reuses them.

    nice -n 10 .venv/bin/python bench/les_inflow_validation.py \\
        --case les_solver/examples/two_turbines_coarse.yaml --shift 0 --json bench/out/x.json
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import add_json_arg, limit_threads, report  # noqa: E402

from les_solver.config import CaseConfig  # noqa: E402
from les_solver.physics.inflow import InflowMembers  # noqa: E402
from les_solver.precursor import ensure_precursor, precursor_path  # noqa: E402
from les_solver.simulation import grid_from_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SPREAD_TARGET = 0.05
TI_BAND = (0.076, 0.096)
WINDOW = 1200.0  # s: the 20-minute mean of the issue


def hub_statistics(times: np.ndarray, u_hub: np.ndarray, window: float) -> dict[str, float]:
    """Spread and half-window correlation of the mean of u_hub (T, ny) over [0, window]."""
    inside = times <= window + 1e-9
    mean_y = u_hub[inside].mean(axis=0)
    half = times <= 0.5 * window + 1e-9
    first, second = u_hub[inside & half].mean(axis=0), u_hub[inside & ~half].mean(axis=0)
    return {
        "spread": float((mean_y.max() - mean_y.min()) / mean_y.mean()),
        "u_min": float(mean_y.min()),
        "u_max": float(mean_y.max()),
        "half_correlation": float(np.corrcoef(first, second)[0, 1]),
    }


def measure(config: CaseConfig, dtype: torch.dtype, window: float) -> dict[str, object]:
    """The figures of `config`'s precursor (computed first if it is not cached)."""
    started = time.perf_counter()
    cpu = time.process_time()
    cached = precursor_path(config, dtype=dtype).is_file()
    record = ensure_precursor(config, dtype=dtype)
    grid = grid_from_config(config, dtype=torch.float64)
    zc = grid.zc.numpy()
    hub = float(np.mean([t.hub_height for t in config.turbines])) if config.turbines else 90.0
    k = int(np.searchsorted(zc, hub))
    weight = (hub - zc[k - 1]) / grid.dz
    planes = record.planes.to(torch.float64)  # (T, 3, ny, nz)
    times = record.times.numpy()
    u_hub = ((1 - weight) * planes[:, 0, :, k - 1] + weight * planes[:, 0, :, k]).numpy()
    stats = hub_statistics(times, u_hub, window)
    members = InflowMembers(grid, config.inflow.members)
    member_planes = members.apply(torch.from_numpy(u_hub).T[None].expand(3, -1, -1), y_dim=1)
    member_mean = member_planes[:, 0].mean(dim=0).T.numpy()  # (T, ny): members averaged
    averaged = hub_statistics(times, member_mean, window)
    return {
        "precursor": str(precursor_path(config, dtype=dtype)),
        "cached": cached,
        "shift_m": config.inflow.precursor.shift,
        "spinup_s": config.inflow.precursor.spinup,
        "recorded_s": float(times[-1]),
        "window_s": window,
        "u_hub_mean": float(u_hub[times <= window + 1e-9].mean()),
        "spread": stats["spread"],
        "u_min": stats["u_min"],
        "u_max": stats["u_max"],
        "half_correlation": stats["half_correlation"],
        "members": len(config.inflow.members),
        "spread_members_averaged": averaged["spread"],
        "hub_ti": float(u_hub.std() / u_hub.mean()),
        "spread_target": SPREAD_TARGET,
        "ti_band": TI_BAND,
        "wall_s": time.perf_counter() - started,
        "cpu_s": time.process_time() - cpu,
    }


def main(argv: list[str] | None = None) -> dict[str, object]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--case", type=Path, default=ROOT / "les_solver/examples/two_turbines_d8.yaml"
    )
    parser.add_argument("--shift", type=float, default=None, help="precursor shift [m]")
    parser.add_argument("--spinup", type=float, default=None, help="precursor spin-up [s]")
    parser.add_argument("--record", type=float, default=None, help="recorded time [s]")
    parser.add_argument("--cache", type=Path, default=ROOT / "var" / "precursors")
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    add_json_arg(parser)
    args = parser.parse_args(argv)
    limit_threads()
    config = CaseConfig.from_yaml(args.case)
    settings = dataclasses.replace(config.inflow.precursor, cache_dir=str(args.cache))
    if args.shift is not None:
        settings = dataclasses.replace(settings, shift=args.shift)
    if args.spinup is not None:
        settings = dataclasses.replace(settings, spinup=args.spinup)
    config = config.replace(inflow=dataclasses.replace(config.inflow, precursor=settings))
    if args.record is not None:  # the precursor records spin-up + average of the turbine run
        config = config.replace(
            time=dataclasses.replace(config.time, spinup=0.0, average=args.record)
        )
    results = measure(config, getattr(torch, args.dtype), WINDOW)
    results["case"] = str(args.case)
    report(results, args.json, title="precursor inflow: spanwise spread and TI")
    return results


if __name__ == "__main__":
    main()
