"""Resumable runs: a run's checkpoints in ``OUT/checkpoint/``, so that a run that dies (a
node lost, a job killed at its time limit, an out-of-memory kill) goes on from its last
checkpoint when it is started again with the same ``--out``, instead of from the start.

A checkpoint is three files written in this order: ``simulation-<steps>.pt`` (the flow,
`Simulation.checkpoint`: the whole field, so any number of ranks can go on from it),
``run-<steps>.pt`` (what the run has recorded: the turbine time series, the hub-slice sums,
the next block boundary, the cost so far) and ``latest.json``, replaced atomically, which
names the step of the newest complete pair. A crash between the three leaves the previous
checkpoint in force. The run's identity (case, yaw sets, dtype, solver version) is stored
with it: a checkpoint of another run is never continued, only reported and ignored.

A run that finishes removes its checkpoints; one that is resumed gives the same powers, time
series and averages as one that never stopped (`tests/les_turbines/test_resume.py`).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from les_solver.io.results import write_json_atomic

CHECKPOINT_DIR = "checkpoint"
LATEST_FILE = "latest.json"


@dataclass(frozen=True)
class Found:
    """The newest checkpoint of a folder that belongs to this run."""

    simulation: Path
    state: dict[str, Any]
    t: float
    steps: int


def _folder(out: Path) -> Path:
    return Path(out) / CHECKPOINT_DIR


def identity_of(data: dict[str, Any]) -> str:
    """The identity in the form it is stored and compared (sorted JSON text)."""
    return json.dumps(data, sort_keys=True, default=str)


def find(out: Path, identity: dict[str, Any]) -> tuple[Found | None, str | None]:
    """The checkpoint in ``out`` to go on from, or None and why not (None: there is none).

    Every rank calls it and reads the same files.
    """
    folder = _folder(out)
    latest = folder / LATEST_FILE
    if not latest.is_file():
        return None, None
    try:
        pointer = json.loads(latest.read_text())
        steps = int(pointer["steps"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return None, f"{latest} is unreadable ({exc})"
    if pointer.get("identity") != identity_of(identity):
        return None, f"{folder} holds a checkpoint of another run (case, yaw sets or dtype)"
    simulation, run = folder / f"simulation-{steps}.pt", folder / f"run-{steps}.pt"
    if not (simulation.is_file() and run.is_file()):
        return None, f"{folder}: the files of step {steps} are missing"
    state = torch.load(run, map_location="cpu", weights_only=True)
    return Found(simulation, state, float(pointer["t"]), steps), None


def write(out: Path, sim: Any, state: dict[str, Any], identity: dict[str, Any]) -> int:
    """Write a checkpoint of ``sim`` (every rank calls it) and of ``state`` (rank 0's); its
    size in bytes (0 on the other ranks)."""
    folder = _folder(out)
    steps = int(sim.steps)
    simulation = folder / f"simulation-{steps}.pt"
    sim.checkpoint(simulation)  # collective; rank 0 writes
    if sim.comm.rank != 0:
        return 0
    run = folder / f"run-{steps}.pt"
    partial = run.with_suffix(".pt.tmp")
    torch.save(state, partial)
    partial.replace(run)
    write_json_atomic(
        folder / LATEST_FILE, {"steps": steps, "t": float(sim.t), "identity": identity_of(identity)}
    )
    for old in folder.glob("*-*.pt"):
        if old.stem.rsplit("-", 1)[-1] != str(steps):
            old.unlink(missing_ok=True)
    return simulation.stat().st_size + run.stat().st_size


def remove(out: Path) -> None:
    """Drop the checkpoints of a finished run (rank 0)."""
    shutil.rmtree(_folder(out), ignore_errors=True)
