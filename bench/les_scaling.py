"""LES strong scaling over z-slab ranks: 1 rank against 2 ranks, in one run.

The paper's two-turbine grid (170 x 70 x 40 cells, ``les_solver/examples/two_turbines.yaml``)
with its two discs, the ABL physics and the fringe fed by a recorded (synthetic) inflow, as
in ``bench/les_throughput.py``. For each dtype (float64, float32) and rank count the run is
launched under ``mpirun`` and times ``--windows`` windows of ``--steps`` steps after one
warm-up step, between barriers: wall clock, because ranks only pay off in wall time. Rank
counts and dtypes are interleaved over ``--rounds`` rounds, and every figure is the median of
all its windows. Figures: cell-steps per wall second, the 2-rank / 1-rank ratio (target
1.7), the float64 rate per core (target 3.8e5 cell-steps/s: twice the paper's Winc3d 1.9e5),
and the seconds per step, beside the machine's load average (the machine is shared).

    OMP_NUM_THREADS=1 .venv/bin/python bench/les_scaling.py [--json var/les_scaling.json]
    OMP_NUM_THREADS=1 .venv/bin/python bench/les_scaling.py \\
        --case les_solver/examples/horns_rev_row.yaml --ranks 2 --dtypes float32 --steps 2
    .venv/bin/python bench/les_scaling.py --ranks 1 2 --threads 1 2 --dtypes float32

``--threads`` adds hybrid layouts (each rank count with that many torch threads per rank) beside
the one-thread runs, with their speed-up over 1 rank x 1 thread: what threads add where the
z cells cap the ranks (nz / 2).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))

from _common import add_json_arg, report  # noqa: E402

CASE = ROOT / "les_solver" / "examples" / "two_turbines.yaml"
TARGET_RATIO = 1.7
TARGET_PER_CORE = 3.8e5
MPIRUN = Path(sys.executable).parent / "mpirun"


class MPITimer:
    """Sums the CPU time spent inside the MPI calls of a `les_solver.parallel` communicator
    (messages, and the busy waiting for a rank that is late or descheduled)."""

    def __init__(self, communicator) -> None:
        self.cpu = 0.0
        inner, waitall = communicator.comm, communicator._waitall
        timer = self

        class Timed:
            def __getattr__(self, name):
                method = getattr(inner, name)
                return timer.wrap(method) if callable(method) else method

        communicator.comm = Timed()
        communicator._waitall = self.wrap(waitall)

    def wrap(self, method):
        def timed(*args, **kwargs):
            start = time.process_time()
            try:
                return method(*args, **kwargs)
            finally:
                self.cpu += time.process_time() - start

        return timed


def worker(args: argparse.Namespace) -> None:
    """One launch: build the case on this rank's slab, time the windows, rank 0 prints them."""
    import torch

    from les_solver.config import CaseConfig
    from les_solver.parallel import as_communicator
    from les_solver.physics.inflow import PlaneSequence
    from les_solver.physics.turbines import ActuatorDiscs
    from les_solver.simulation import Simulation, grid_from_config

    torch.set_num_threads(args.threads[0])
    comm, timer = None, None
    if int(os.environ.get("OMPI_COMM_WORLD_SIZE", "1")) > 1:
        from mpi4py import MPI

        comm = MPI.COMM_WORLD
        communicator = as_communicator(comm)  # one, shared by the grid, the discs and the run
        timer = MPITimer(communicator)
    dtype = getattr(torch, args.dtype)
    config = CaseConfig.from_yaml(args.case)
    grid = grid_from_config(config, dtype=dtype, comm=communicator if comm else None)
    generator = torch.Generator().manual_seed(0)
    shape = (50, 3, grid.ny, grid.nz)
    planes = 8.0 + torch.randn(shape, generator=generator, dtype=torch.float64)
    spacing = config.time.dt or 1.0  # a CFL-stepped case: planes 1 s apart
    target = PlaneSequence(torch.arange(50, dtype=torch.float64) * spacing, planes, grid)
    discs = ActuatorDiscs(config.turbines, grid, rho=config.physics.rho)
    uniform = torch.full((1, 1, 1, 1), 8.0), torch.zeros(1, 1, 1, 1), torch.zeros(1, 1, 1, 1)
    sim = Simulation(
        config, [discs], dtype=dtype, comm=grid.comm, inflow_target=target, initial=uniform
    )
    sim.step()  # warm-up: allocations, first forcing evaluation
    barrier = comm.Barrier if comm is not None else (lambda: None)
    windows, cpu, compute = [], [], []
    for _ in range(args.windows):
        barrier()
        start, cpu_start = time.perf_counter(), time.process_time()
        mpi_start = timer.cpu if timer else 0.0
        for _ in range(args.steps):
            sim.step()
        barrier()
        windows.append((time.perf_counter() - start) / args.steps)
        cpu.append((time.process_time() - cpu_start) / args.steps)
        compute.append(cpu[-1] - ((timer.cpu - mpi_start) / args.steps if timer else 0.0))
    sim.check()
    rank = 0 if comm is None else comm.Get_rank()
    gathered = [(cpu, compute)] if comm is None else comm.gather((cpu, compute), root=0)
    if rank == 0:
        result = {
            "step_wall_s": windows,
            "step_cpu_s": [c for c, _ in gathered],
            "step_compute_cpu_s": [c for _, c in gathered],
        }
        print("RESULT " + json.dumps(result))


def launch(case: Path, ranks: int, dtype: str, steps: int, windows: int, threads: int = 1) -> dict:
    """Run `worker` on `ranks` ranks of `threads` threads each and return its timings."""
    command = [
        sys.executable,
        __file__,
        "--worker",
        "--case",
        str(case),
        "--dtypes",
        dtype,
        "--steps",
        str(steps),
        "--windows",
        str(windows),
        "--threads",
        str(threads),
    ]
    if ranks > 1:
        command = [str(MPIRUN), "--oversubscribe", "-n", str(ranks), *command]
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    if os.geteuid() == 0:
        env |= {"OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1"}
    done = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True)
    lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
    if done.returncode != 0 or not lines:
        raise RuntimeError(
            f"{ranks}-rank x {threads}-thread {dtype} run failed:\n{done.stderr[-3000:]}"
        )
    return json.loads(lines[-1].removeprefix("RESULT "))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", type=Path, default=CASE)
    parser.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--dtypes", nargs="+", default=["float64", "float32"])
    parser.add_argument("--steps", type=int, default=3, help="steps per timed window")
    parser.add_argument("--windows", type=int, default=3, help="timed windows per launch")
    parser.add_argument("--rounds", type=int, default=2, help="interleaved launches of each")
    parser.add_argument(
        "--threads",
        type=int,
        nargs="+",
        default=[1],
        help="torch threads per rank; every rank count runs with each (e.g. --ranks 1 2 "
        "--threads 1 2: 1x1, 2x1, 1x2, 2x2)",
    )
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    add_json_arg(parser)
    args = parser.parse_args()
    if args.worker:
        args.dtype = args.dtypes[0]
        worker(args)
        return 0

    import yaml

    grid = yaml.safe_load(args.case.read_text())["grid"]
    cells = grid["nx"] * grid["ny"] * grid["nz"]
    samples: dict[tuple[str, int], list[float]] = {}
    cpu: dict[tuple[str, int], list[float]] = {}
    compute: dict[tuple[str, int], list[float]] = {}
    loads = [os.getloadavg()]
    hybrid_threads = sorted(set(args.threads) - {1})
    hybrid: dict[tuple[str, int, int], list[float]] = {}
    for _ in range(args.rounds):
        for dtype in args.dtypes:
            for ranks in args.ranks:
                timing = launch(args.case, ranks, dtype, args.steps, args.windows)
                samples.setdefault((dtype, ranks), []).extend(timing["step_wall_s"])
                per_rank = [statistics.median(c) for c in timing["step_cpu_s"]]
                cpu.setdefault((dtype, ranks), []).append(sum(per_rank))
                slowest = max(statistics.median(c) for c in timing["step_compute_cpu_s"])
                compute.setdefault((dtype, ranks), []).append(slowest)
                loads.append(os.getloadavg())
                for threads in hybrid_threads:  # the same ranks, several threads each
                    timing = launch(args.case, ranks, dtype, args.steps, args.windows, threads)
                    hybrid.setdefault((dtype, ranks, threads), []).extend(timing["step_wall_s"])
                    loads.append(os.getloadavg())
    results: dict[str, object] = {
        "case": str(args.case.relative_to(ROOT) if args.case.is_relative_to(ROOT) else args.case),
        "grid": f"{grid['nx']} x {grid['ny']} x {grid['nz']}",
        "cells": cells,
        "steps_per_window": args.steps,
        "windows": args.windows * args.rounds,
        "cpu_count": os.cpu_count(),
        "load_average_1_5_15_min": {"start": loads[0], "end": loads[-1]},
        "load_average_1min_max": max(load[0] for load in loads),
    }
    print(
        f"{results['grid']} = {cells} cells, {args.rounds} rounds x {args.windows} windows x "
        f"{args.steps} steps per (dtype, ranks); load average at start {loads[0]}"
    )
    for dtype in args.dtypes:
        figures: dict[str, object] = {}
        rates: dict[int, float] = {}
        for ranks in args.ranks:
            step = statistics.median(samples[(dtype, ranks)])
            step_cpu = statistics.median(cpu[(dtype, ranks)])
            rates[ranks] = cells / step
            # the share of its cores a run got: below 1 when other work takes them
            share = step_cpu / (step * ranks)
            figures[f"ranks_{ranks}"] = {
                "step_wall_s": step,
                "cell_steps_per_s": rates[ranks],
                "cell_steps_per_s_per_core": rates[ranks] / ranks,
                "step_cpu_s_all_ranks": step_cpu,
                "cell_steps_per_cpu_s": cells / step_cpu,
                "core_share": share,
                "samples_step_wall_s": samples[(dtype, ranks)],
            }
            print(
                f"{dtype} {ranks} rank(s): {step:.3f} s/step wall -> {rates[ranks]:.3g} "
                f"cell-steps/s, {rates[ranks] / ranks:.3g} per core; CPU {step_cpu:.3f} s/step "
                f"summed over ranks ({cells / step_cpu:.3g} cell-steps per CPU second), "
                f"{100 * share:.0f} % of {ranks} core(s)"
            )
        if 1 in rates and len(rates) > 1:
            top = max(rates)
            ratio = rates[top] / rates[1]
            figures[f"ratio_{top}_to_1"] = ratio
            verdict = "PASS" if ratio >= TARGET_RATIO else "FAIL"
            print(f"{dtype}: {top} ranks / 1 rank = {ratio:.2f} (target {TARGET_RATIO}: {verdict})")
            # what the ranks would give on free cores if waiting cost nothing: one rank's CPU
            # per step against the slowest rank's CPU outside MPI calls (MPI's busy waiting
            # for a late or descheduled rank is inside them)
            cpu_1 = statistics.median(cpu[(dtype, 1)])
            bound = cpu_1 / statistics.median(compute[(dtype, top)])
            figures[f"compute_bound_ratio_{top}_to_1"] = bound
            print(
                f"{dtype}: bound on {top} free cores: {bound:.2f} x one rank (one rank's CPU per "
                "step / the slowest rank's CPU outside MPI calls per step)"
            )
        if dtype == "float64":
            per_core = min(rate / ranks for ranks, rate in rates.items())
            figures["per_core_min"] = per_core
            verdict = "PASS" if per_core >= TARGET_PER_CORE else "FAIL"
            print(
                f"float64 per core (the lowest over rank counts): {per_core:.3g} cell-steps/s "
                f"(target {TARGET_PER_CORE:.2g}: {verdict})"
            )
        for (kind, ranks, threads), steps in sorted(hybrid.items()):
            if kind != dtype:
                continue
            rate = cells / statistics.median(steps)
            cores = ranks * threads
            speedup = rate / rates[1] if 1 in rates else None
            figures[f"ranks_{ranks}_threads_{threads}"] = {
                "step_wall_s": statistics.median(steps),
                "cell_steps_per_s": rate,
                "cell_steps_per_s_per_core": rate / cores,
                "speedup_over_1x1": speedup,
                "efficiency_over_1x1": None if speedup is None else speedup / cores,
                "samples_step_wall_s": steps,
            }
            print(
                f"{dtype} {ranks} rank(s) x {threads} threads: {cells / rate:.3f} s/step wall -> "
                f"{rate:.3g} cell-steps/s, {rate / cores:.3g} per core"
                + ("" if speedup is None else f"; {speedup:.2f} x 1 rank x 1 thread")
                + (
                    f" (ranks alone on {cores} cores: {rates[cores] / rates[1]:.2f} x)"
                    if 1 in rates and cores in rates
                    else ""
                )
            )
        results[dtype] = figures
    print(f"load average at end {loads[-1]} (max 1-min {results['load_average_1min_max']})")
    report(results, args.json, title="LES scaling over z-slab ranks")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
