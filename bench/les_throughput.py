"""LES throughput on the paper's two-turbine grid (170 x 70 x 40 cells), one core.

Prints cell-steps per core-second of a full RK3 step (Smagorinsky + Mason-Thomson, log-law
wall, pressure gradient, fringe relaxing toward precursor-like planes, the two actuator discs)
next to the references: the paper's Winc3d run, 1.9e5 per core (170 x 40 x 70 cells,
36 000 steps, 12 min on 126 cores), and the target, twice that (3.8e5). Both dtypes are
measured in the same run, interleaved, with the medians of CPU time (robust on a shared
machine: other processes do not count) and of wall time. `--profile` adds where the time goes.

    nice -n 10 .venv/bin/python bench/les_throughput.py --json var/les_throughput.json
"""

from __future__ import annotations

import argparse
import collections
import json
import statistics
import time
from pathlib import Path

import torch

from les_solver.config import CaseConfig
from les_solver.physics.inflow import PlaneSequence
from les_solver.simulation import Simulation

PAPER_PER_CORE = 1.9e5  # 170 * 40 * 70 cells * 36000 steps / (12 min * 60 s * 126 cores)
TARGET_PER_CORE = 2 * PAPER_PER_CORE
CASE = Path(__file__).resolve().parents[1] / "les_solver" / "examples" / "two_turbines.yaml"


def build(dtype: torch.dtype, turbines: bool) -> Simulation:
    """The two-turbine case with a synthetic recorded inflow (same cost as a precursor's)."""
    config = CaseConfig.from_yaml(CASE)
    grid = config.grid
    generator = torch.Generator().manual_seed(0)
    times = torch.arange(50, dtype=torch.float64) * config.time.dt
    planes = 8.0 + torch.randn(50, 3, grid.ny, grid.nz, generator=generator, dtype=torch.float64)
    forcings = []
    if turbines:
        from les_solver.physics.turbines import ActuatorDiscs
        from les_solver.simulation import grid_from_config

        g = grid_from_config(config, dtype=dtype)
        forcings.append(ActuatorDiscs(config.turbines, g, rho=config.physics.rho))
    sim = Simulation(
        config,
        forcings,
        dtype=dtype,
        inflow_target=PlaneSequence(times, planes, grid_from_config(config, dtype=dtype)),
        initial=(
            torch.full((1, 1, 1, 1), 8.0),
            torch.zeros(1, 1, 1, 1),
            torch.zeros(1, 1, 1, 1),
        ),
    )
    sim.step()  # warm-up (allocations, first forcing evaluation)
    return sim


def fft_floor(sim: Simulation) -> float:
    """CPU seconds of the transforms alone in one step (9 forward + 8 inverse per stage)."""
    sp = sim.spectral
    shape = sim.state.u.shape
    physical = sp.empty(9, shape, spectral=False).normal_()
    hat = sp.forward(physical)
    start = time.process_time()
    for _ in range(sim.scheme.stages):
        sp.forward(physical)
        sp.inverse(hat[:5])
        sp.inverse(hat[:3])
    return time.process_time() - start


def profile_sections(sim: Simulation, steps: int) -> dict[str, float]:
    """CPU ms per step in the main parts of a step (wrapping the instance's methods)."""
    totals: dict[str, float] = collections.defaultdict(float)

    def wrap(owner: object, name: str, label: str) -> None:
        inner = getattr(owner, name)

        def timed(*args, **kwargs):
            start = time.process_time()
            result = inner(*args, **kwargs)
            totals[label] += time.process_time() - start
            return result

        setattr(owner, name, timed)

    wrap(sim.spectral, "forward", "FFT forward (9 fields/stage)")
    wrap(sim.spectral, "inverse", "FFT inverse (5 strain + 3 velocity fields/stage)")
    wrap(sim, "_eddy_viscosity", "strain + |S| + nu_t (incl. its 5 inverse FFTs)")
    wrap(sim, "_forcing", "forcings (turbines, pressure gradient, fringe)")
    wrap(sim.projection, "project", "pressure projection")
    wrap(sim, "_rhs", "right-hand side total")
    start = time.process_time()
    for _ in range(steps):
        sim.step()
    totals["step total"] = time.process_time() - start
    return {k: 1e3 * v / steps for k, v in totals.items()}


OP_GROUPS = (
    ("FFTs", ("fft",)),
    ("pressure solve (z eigenvector products)", ("matmul", "mm", "bmm")),
    ("copies and layout", ("copy_", "clone", "contiguous", "cat", "stack", "empty", "index")),
)


def torch_profile(sim: Simulation, steps: int) -> dict[str, object]:
    """torch.profiler over ``steps`` steps: self CPU ms per step by operator and by group.

    Self time of each aten operator (so nothing is counted twice), summed over the steps and
    divided by their number; the groups gather the FFTs, the matrix products of the pressure
    solve and the copies; everything else is elementwise work on the fluxes and stresses.
    """
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(steps):
            sim.step()
    events = [e for e in prof.key_averages() if e.key.startswith("aten::")]
    by_op = {e.key: e.self_cpu_time_total / 1e3 / steps for e in events}
    by_op = dict(sorted(by_op.items(), key=lambda kv: -kv[1]))
    groups: dict[str, float] = collections.defaultdict(float)
    for name, ms in by_op.items():
        op = name.removeprefix("aten::").lstrip("_")
        label = next(
            (g for g, keys in OP_GROUPS if any(op.startswith(k) for k in keys)),
            "elementwise (fluxes, strain, nu_t, forcing)",
        )
        groups[label] += ms
    total = sum(by_op.values())
    return {
        "ms_per_step_total_self": total,
        "groups_ms_per_step": dict(sorted(groups.items(), key=lambda kv: -kv[1])),
        "top_ops_ms_per_step": dict(list(by_op.items())[:15]),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3, help="steps per measurement")
    parser.add_argument("--repeats", type=int, default=5, help="interleaved measurements")
    parser.add_argument("--no-turbines", action="store_true")
    parser.add_argument("--profile", action="store_true", help="time the parts of a step")
    parser.add_argument(
        "--torch-profile", action="store_true", help="torch.profiler: self CPU time per operator"
    )
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)

    dtypes = {"float64": torch.float64, "float32": torch.float32}
    sims = {name: build(dtype, not args.no_turbines) for name, dtype in dtypes.items()}
    cells = sims["float64"].grid.cells
    cpu: dict[str, list[float]] = {name: [] for name in sims}
    wall: dict[str, list[float]] = {name: [] for name in sims}
    floor: dict[str, list[float]] = {name: [] for name in sims}
    for _ in range(args.repeats):
        for name, sim in sims.items():
            c0, w0 = time.process_time(), time.perf_counter()
            for _ in range(args.steps):
                sim.step()
            cpu[name].append((time.process_time() - c0) / args.steps)
            wall[name].append((time.perf_counter() - w0) / args.steps)
            floor[name].append(fft_floor(sim))
    g = sims["float64"].grid
    print(
        f"grid {g.nx} x {g.ny} x {g.nz} = {cells} cells, RK3 (3 stages), one thread, "
        f"turbines {'off' if args.no_turbines else 'on'}, {args.repeats} x {args.steps} steps"
    )
    print(
        f"reference: paper Winc3d {PAPER_PER_CORE:.2e} cell-steps/s/core, "
        f"target {TARGET_PER_CORE:.2e}"
    )
    results: dict[str, object] = {
        "cells": cells,
        "reference_paper_per_core": PAPER_PER_CORE,
        "target_per_core": TARGET_PER_CORE,
        "turbines": not args.no_turbines,
    }
    for name in sims:
        step_cpu = statistics.median(cpu[name])
        step_wall = statistics.median(wall[name])
        rate = cells / step_cpu
        fft = statistics.median(floor[name])
        print(
            f"{name}: {step_cpu * 1e3:7.1f} ms/step CPU ({step_wall * 1e3:.1f} ms wall) -> "
            f"{rate:.3g} cell-steps/s/core = {rate / PAPER_PER_CORE:.2f} x paper, "
            f"{rate / TARGET_PER_CORE:.2f} x target "
            f"({'PASS' if rate >= TARGET_PER_CORE else 'FAIL'}); FFTs alone "
            f"{fft * 1e3:.0f} ms/step ({100 * fft / step_cpu:.0f} %)"
        )
        results[name] = {
            "step_cpu_s": step_cpu,
            "step_wall_s": step_wall,
            "cell_steps_per_core_s": rate,
            "cell_steps_per_wall_s": cells / step_wall,
            "ratio_to_paper": rate / PAPER_PER_CORE,
            "fft_only_s": fft,
            "samples_cpu_s": cpu[name],
        }
    if args.profile:
        for name, sim in sims.items():
            sections = profile_sections(sim, args.steps)
            print(f"where the time goes ({name}, CPU ms per step; nested parts overlap):")
            for label, ms in sections.items():
                print(f"  {label:55s} {ms:8.1f}")
            results[name]["profile_ms_per_step"] = sections  # type: ignore[index]
    if args.torch_profile:
        for name, sim in sims.items():
            prof = torch_profile(sim, args.steps)
            print(
                f"torch.profiler ({name}, self CPU ms per step, "
                f"total {prof['ms_per_step_total_self']:.1f}):"
            )
            for label, ms in prof["groups_ms_per_step"].items():  # type: ignore[union-attr]
                print(f"  {label:55s} {ms:8.1f}")
            print("  top operators:")
            for label, ms in prof["top_ops_ms_per_step"].items():  # type: ignore[union-attr]
                print(f"    {label:53s} {ms:8.1f}")
            results[name]["torch_profile"] = prof  # type: ignore[index]
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
