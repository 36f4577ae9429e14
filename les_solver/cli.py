"""Command line: ``python -m les_solver precursor|run CASE.yaml ...``.

    python -m les_solver precursor CASE.yaml [--cache DIR]
    python -m les_solver run CASE.yaml --yaw 20,0 --out DIR [--device cpu|cuda]
                                       [--dtype float32|float64] [--cache DIR]

``run`` validates the case, spins the flow up for ``time.spinup`` seconds, then averages over
``time.average`` seconds, reporting progress on stderr, and writes into DIR:

* ``power_timeseries.csv``: time, power [W], thrust [N] and u_d [m/s] of every turbine, every
  ``output.sample_every`` steps (the values of the step's last Runge-Kutta stage);
* ``hub_slice.npz``: the mean velocity on the plane at the (mean) hub height, its coordinates,
  and ``u_std``, the standard deviation in time of u there (hub TI = u_std / u);
* ``result.json`` (last, atomically): per turbine mean power [W], thrust [N], u_d [m/s] and
  yaw [deg], and the run's wall_time [s], core_seconds, cells, steps, dt [s], version and
  case_hash. This is what the service's LES worker harvests.

``--yaw`` takes one angle per turbine [deg]; repeat it to run several yaw sets in one batched
run (they share the inflow; ``result.json`` then also lists ``yaw_sets``).

Exit codes: 0 success, 2 bad case or arguments, 3 simulation error (non-finite values, CFL).

Under ``mpirun -n N`` with N > 1 the domain is not yet decomposed: rank 0 runs the case and
the other ranks exit at once (0), so that the service's launcher works unchanged.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

import les_solver
from les_solver.config import CaseConfig, ConfigError, config_key
from les_solver.diagnostics import HubSliceAverage, TurbineRecorder
from les_solver.io import (
    RESULT_FILE,
    SLICE_FILE,
    TIMESERIES_FILE,
    write_hub_slice,
    write_json_atomic,
    write_power_timeseries,
)

EXIT_OK = 0
EXIT_BAD_CASE = 2
EXIT_SIMULATION = 3

DTYPES = {"float32": torch.float32, "float64": torch.float64}


class UsageError(ValueError):
    """Arguments that do not fit the case (exit code 2)."""


class RunError(RuntimeError):
    """A run whose averaged results are not finite (exit code 3, like `SimulationError`)."""


def _world() -> tuple[int, int]:
    """(rank, size) of an MPI launch, read from the launcher's environment (no MPI import)."""
    for rank_var, size_var in (
        ("OMPI_COMM_WORLD_RANK", "OMPI_COMM_WORLD_SIZE"),
        ("PMI_RANK", "PMI_SIZE"),
        ("PMIX_RANK", "PMIX_SIZE"),
    ):
        if rank_var in os.environ:
            return int(os.environ[rank_var]), int(os.environ.get(size_var, "1"))
    return 0, 1


def _log(message: str) -> None:
    print(f"les_solver: {message}", file=sys.stderr, flush=True)


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}h{minutes:02d}m{secs:02d}s" if hours else f"{minutes}m{secs:02d}s"


def parse_yaw_sets(values: Sequence[str] | None, config: CaseConfig) -> list[list[float]]:
    """Yaw sets [deg] from ``--yaw`` strings such as ``"20,0"`` (one angle per turbine).

    Without ``--yaw`` the case's own ``turbines[].yaw_deg`` form the single set.
    """
    n = len(config.turbines)
    if not values:
        return [[t.yaw_deg for t in config.turbines]]
    sets = []
    for text in values:
        try:
            angles = [float(a) for a in text.split(",") if a.strip() != ""]
        except ValueError:
            raise UsageError(
                f"--yaw {text!r}: expected comma-separated angles in degrees, e.g. --yaw 20,0"
            ) from None
        if len(angles) != n:
            raise UsageError(
                f"--yaw {text!r} gives {len(angles)} angle(s) but the case has {n} turbine(s); "
                "give one angle per turbine, in the order of the case's turbines list"
            )
        bad = [a for a in angles if not (math.isfinite(a) and -90.0 < a < 90.0)]
        if bad:
            raise UsageError(f"--yaw {text!r}: angles must be within (-90, 90) deg, got {bad}")
        sets.append(angles)
    return sets


def _with_cache(config: CaseConfig, cache: Path | None) -> CaseConfig:
    if cache is None:
        return config
    precursor = dataclasses.replace(config.inflow.precursor, cache_dir=str(cache))
    return config.replace(inflow=dataclasses.replace(config.inflow, precursor=precursor))


class Progress:
    """Throttled progress lines on stderr: simulated time, steps/s, ETA."""

    def __init__(self, spinup: float, t_end: float, every: float) -> None:
        self.spinup = spinup
        self.t_end = t_end
        self.every = every
        self.start = time.perf_counter()
        self.last = self.start

    def __call__(self, t: float, steps: int, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self.last < self.every:
            return
        self.last = now
        elapsed = now - self.start
        rate = steps / elapsed if elapsed > 0 else float("nan")
        eta = elapsed * (self.t_end - t) / t if t > 0 else float("nan")
        phase = "averaging" if t > self.spinup else "spin-up"
        _log(
            f"t = {t:.1f} / {self.t_end:.1f} s ({100 * t / self.t_end:.1f} %, {phase}), "
            f"{steps} steps, {rate:.2f} steps/s, ETA {_duration(eta)}"
        )


def run_case(
    config: CaseConfig,
    yaw_sets: list[list[float]],
    out: Path,
    *,
    device: str = "cpu",
    dtype: torch.dtype = torch.float64,
    case_name: str = "",
) -> dict[str, Any]:
    """Run a case for all yaw sets at once and write the output files into ``out``.

    Args:
        config: the validated case.
        yaw_sets: B lists of N yaw angles [deg].
        out: output directory (created).
        device: torch device ("cpu" or "cuda").
        dtype: float64 or float32.
        case_name: shown in result.json.

    Returns:
        The dictionary written to ``out/result.json``.
    """
    from les_solver.physics.turbines import ActuatorDiscs
    from les_solver.simulation import Simulation, grid_from_config

    out.mkdir(parents=True, exist_ok=True)
    (out / RESULT_FILE).unlink(missing_ok=True)
    wall_start, cpu_start = time.perf_counter(), time.process_time()
    batch = len(yaw_sets)
    grid = grid_from_config(config, device=device, dtype=dtype)
    discs = (
        ActuatorDiscs(config.turbines, grid, yaw_deg=yaw_sets, rho=config.physics.rho)
        if config.turbines
        else None
    )
    if config.inflow.kind == "precursor":  # compute a missing precursor on this device/dtype
        from les_solver.precursor import ensure_precursor

        ensure_precursor(config, device=device, dtype=dtype)
    sim = Simulation(config, [discs] if discs else [], device=device, dtype=dtype, batch=batch)
    spinup, average = config.time.spinup, config.time.average
    t_end = spinup + average
    hub = float(np.mean([t.hub_height for t in config.turbines])) if config.turbines else 90.0
    hub = min(max(hub, float(grid.zc[0])), float(grid.zc[-1]))
    every = config.output.sample_every
    expected_steps = int(t_end / config.time.dt) + 2 if config.time.dt else 1024
    recorder = TurbineRecorder(t_start=spinup, capacity=expected_steps // every + 1)
    slice_average = HubSliceAverage(grid, hub)
    progress = Progress(spinup, t_end, config.output.progress_every)

    def callback(s: Simulation) -> None:
        if s.steps % every:
            return
        if discs is not None:
            recorder.record(s.t, discs.power, discs.thrust, discs.disc_velocity)
        if s.t > spinup:
            state = s.state
            slice_average.add(state.u, state.v, state.w)
        progress(s.t, s.steps)

    _log(
        f"{case_name or 'case'}: {grid.nx} x {grid.ny} x {grid.nz} = {grid.cells} cells, "
        f"{batch} yaw set(s), spin-up {spinup} s + averaging {average} s, device {device}, {dtype}"
    )
    sim.run(t_end, callback=callback)
    progress(sim.t, sim.steps, force=True)
    if slice_average.count == 0:  # averaging shorter than one sample interval
        state = sim.state
        slice_average.add(state.u, state.v, state.w)

    turbines_out: list[list[dict[str, float]]] = [[] for _ in range(batch)]
    times = np.zeros(0)
    if discs is not None:
        times, power, thrust, u_d = recorder.series()
        means = recorder.means()
        for b in range(batch):
            for i, t in enumerate(config.turbines):
                values = {
                    "index": i,
                    "x": t.x,
                    "y": t.y,
                    "yaw": yaw_sets[b][i],
                    "power": float(means["power"][b, i]),
                    "thrust": float(means["thrust"][b, i]),
                    "u_d": float(means["u_d"][b, i]),
                }
                bad = [k for k, v in values.items() if not math.isfinite(float(v))]
                if bad:
                    raise RunError(f"mean {bad[0]} of turbine {i} is not finite")
                turbines_out[b].append(values)
        write_power_timeseries(out / TIMESERIES_FILE, times, power, thrust, u_d)
    else:
        write_power_timeseries(
            out / TIMESERIES_FILE,
            [],
            np.zeros((0, batch, 0)),
            np.zeros((0, batch, 0)),
            np.zeros((0, batch, 0)),
        )
    u_mean, v_mean, w_mean = slice_average.mean()
    if not np.isfinite(u_mean).all():
        raise RunError("the mean hub-height velocity is not finite")
    write_hub_slice(
        out / SLICE_FILE,
        x=grid.x.cpu().double().numpy(),
        y=grid.y.cpu().double().numpy(),
        z=slice_average.height,
        u=u_mean,
        v=v_mean,
        w=w_mean,
        yaw_deg=np.asarray(yaw_sets, dtype=np.float64).reshape(batch, len(config.turbines)),
        u_std=slice_average.u_std(),
    )
    wall = time.perf_counter() - wall_start
    cpu = time.process_time() - cpu_start
    result: dict[str, Any] = {
        "version": les_solver.__version__,
        "case": case_name,
        "case_hash": config_key(config),
        "yaw": yaw_sets[0],
        "turbines": turbines_out[0],
        "farm_power": float(sum(t["power"] for t in turbines_out[0])),
        "yaw_sets": [
            {
                "yaw": yaw_sets[b],
                "turbines": turbines_out[b],
                "farm_power": float(sum(t["power"] for t in turbines_out[b])),
            }
            for b in range(batch)
        ],
        "wall_time": wall,
        "core_seconds": cpu,
        "threads": torch.get_num_threads(),
        "cells": grid.cells,
        "steps": sim.steps,
        "dt": sim.t / sim.steps if sim.steps else config.time.dt,
        "simulated_time": sim.t,
        "spinup": spinup,
        "average": average,
        "samples": int(recorder.means()["samples"]) if discs is not None else 0,
        "device": str(device),
        "dtype": str(dtype).removeprefix("torch."),
        "files": {"hub_slice": SLICE_FILE, "power_timeseries": TIMESERIES_FILE},
    }
    write_json_atomic(out / RESULT_FILE, result)
    return result


def _load(path: str, cache: Path | None) -> CaseConfig:
    return _with_cache(CaseConfig.from_yaml(Path(path)), cache)


def _check_device(device: str) -> None:
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise UsageError(f"--device {device}: no CUDA device is available here")
    if not (device == "cpu" or device.startswith("cuda")):
        raise UsageError(f"--device {device!r}: expected cpu or cuda[:k]")


def _cmd_run(args: argparse.Namespace) -> int:
    config = _load(args.case, args.cache)
    yaw_sets = parse_yaw_sets(args.yaw, config)
    _check_device(args.device)
    result = run_case(
        config,
        yaw_sets,
        Path(args.out),
        device=args.device,
        dtype=DTYPES[args.dtype],
        case_name=Path(args.case).name,
    )
    powers = ", ".join(f"{t['power'] / 1e6:.4g}" for t in result["turbines"])
    _log(
        f"done: {result['steps']} steps in {result['wall_time']:.1f} s; power [MW] {powers}; "
        f"wrote {Path(args.out) / RESULT_FILE}"
    )
    return EXIT_OK


def _cmd_precursor(args: argparse.Namespace) -> int:
    config = _load(args.case, args.cache)
    if config.inflow.kind != "precursor":
        raise UsageError(
            f"{args.case}: inflow.kind is {config.inflow.kind!r}; only cases with "
            "inflow.kind: precursor have a precursor to compute"
        )
    from les_solver.precursor import ensure_precursor, precursor_path

    _check_device(args.device)
    start = time.perf_counter()
    path = precursor_path(config, dtype=DTYPES[args.dtype])
    cached = path.is_file()
    record = ensure_precursor(config, device=args.device, dtype=DTYPES[args.dtype])
    _log(
        f"precursor {'found in the cache' if cached else 'computed'} in "
        f"{time.perf_counter() - start:.1f} s: {path} ({len(record.times)} inflow planes)"
    )
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m les_solver``."""
    parser = argparse.ArgumentParser(
        prog="python -m les_solver", description="Wind-farm LES (actuator discs in an ABL)."
    )
    parser.add_argument("--version", action="version", version=les_solver.__version__)
    commands = parser.add_subparsers(dest="command", required=True)
    pre = commands.add_parser("precursor", help="compute (or find cached) the ABL precursor")
    pre.add_argument("case", help="case file (YAML)")
    pre.add_argument("--cache", type=Path, default=None, help="precursor cache directory")
    pre.add_argument("--device", default="cpu", help="torch device: cpu or cuda[:k]")
    pre.add_argument("--dtype", choices=sorted(DTYPES), default="float64")
    pre.set_defaults(func=_cmd_precursor)
    run = commands.add_parser("run", help="run a case and write result.json into --out")
    run.add_argument("case", help="case file (YAML)")
    run.add_argument(
        "--yaw",
        action="append",
        default=None,
        metavar="DEG,DEG,...",
        help="one yaw angle [deg] per turbine; repeat for several yaw sets in one run",
    )
    run.add_argument("--out", required=True, help="output directory")
    run.add_argument("--device", default="cpu", help="torch device: cpu or cuda[:k]")
    run.add_argument("--dtype", choices=sorted(DTYPES), default="float64")
    run.add_argument("--cache", type=Path, default=None, help="precursor cache directory")
    run.set_defaults(func=_cmd_run)
    return parser


def _attach_yaw_values(argv: Sequence[str]) -> list[str]:
    """``--yaw -20,0`` as ``--yaw=-20,0``: argparse would read ``-20,0`` as an option."""
    out: list[str] = []
    tokens = iter(argv)
    for token in tokens:
        if token == "--yaw":
            value = next(tokens, None)
            out.append(token if value is None else f"--yaw={value}")
        else:
            out.append(token)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (0 ok, 2 bad case/arguments, 3 simulation error)."""
    parser = build_parser()
    try:
        args = parser.parse_args(_attach_yaw_values(sys.argv[1:] if argv is None else argv))
    except SystemExit as exc:  # argparse exits 2 on bad arguments, 0 on --help
        return int(exc.code or 0)
    rank, size = _world()
    if size > 1 and rank > 0:
        _log(f"rank {rank} of {size}: the domain is not decomposed yet; rank 0 runs the case")
        return EXIT_OK
    from les_solver.simulation import SimulationError

    try:
        return args.func(args)
    except (ConfigError, UsageError) as exc:
        _log(f"error: {exc}")
        return EXIT_BAD_CASE
    except (SimulationError, RunError) as exc:
        _log(f"simulation error: {exc}")
        return EXIT_SIMULATION
