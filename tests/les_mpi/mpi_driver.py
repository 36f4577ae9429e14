"""Run a case for a number of steps on the ranks of ``mpirun`` and keep what the tests compare.

    mpirun -n N python tests/les_mpi/mpi_driver.py CASE.yaml --steps S --out DIR
        [--yaw 20,0 ...] [--cache DIR] [--checkpoint-at K] [--restart FILE]

Rank 0 writes ``DIR/powers.npy`` (steps, B, N: the discs' power after every step, or an empty
array without turbines), ``DIR/final.pt`` (the checkpoint at the end: the whole field) and,
with ``--checkpoint-at K``, ``DIR/step_K.pt``. ``--restart FILE`` continues that checkpoint
for the remaining steps instead of starting the case.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from pathlib import Path

import numpy as np
import torch

from les_solver.config import CaseConfig
from les_solver.physics.turbines import ActuatorDiscs
from les_solver.simulation import Simulation, grid_from_config


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("case", type=Path)
    parser.add_argument("--steps", type=int, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--yaw", action="append", default=None)
    parser.add_argument("--cache", default=None)
    parser.add_argument("--checkpoint-at", type=int, default=None)
    parser.add_argument("--restart", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    comm = None
    if int(os.environ.get("OMPI_COMM_WORLD_SIZE", "1")) > 1:
        from mpi4py import MPI

        comm = MPI.COMM_WORLD
    rank = 0 if comm is None else comm.Get_rank()
    config = CaseConfig.from_yaml(args.case)
    if args.cache is not None:
        precursor = dataclasses.replace(config.inflow.precursor, cache_dir=args.cache)
        config = config.replace(inflow=dataclasses.replace(config.inflow, precursor=precursor))
    grid = grid_from_config(config, comm=comm)
    yaw = (
        [[float(a) for a in text.split(",")] for text in args.yaw]
        if args.yaw
        else [[t.yaw_deg for t in config.turbines]]
    )
    discs = ActuatorDiscs(config.turbines, grid, yaw_deg=yaw) if config.turbines else None
    forcings = [discs] if discs is not None else []
    if args.restart is not None:
        sim = Simulation.restart(args.restart, forcings, comm=comm)
    else:
        sim = Simulation(config, forcings, comm=comm, batch=len(yaw))
    powers = []
    while sim.steps < args.steps:
        sim.step()
        if discs is not None:
            powers.append(discs.power.cpu().numpy().copy())
        if sim.steps == args.checkpoint_at:
            sim.checkpoint(args.out / f"step_{sim.steps}.pt")
    sim.check()
    sim.checkpoint(args.out / "final.pt")
    if rank == 0:
        np.save(args.out / "powers.npy", np.asarray(powers))


if __name__ == "__main__":
    try:
        main()
    except Exception:  # one rank's failure must not leave the others waiting
        if int(os.environ.get("OMPI_COMM_WORLD_SIZE", "1")) > 1:
            import traceback

            from mpi4py import MPI

            traceback.print_exc()
            MPI.COMM_WORLD.Abort(1)
        raise
