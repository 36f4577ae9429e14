"""A zero-yaw reference simulated once per precursor and paired with every run.

Every gain is paired: the farm power of a yaw set minus that of zero yaw on the same inflow at
the same times (`les_solver.diagnostics.gains`). With ``time.reference: batch`` every run
simulates that reference in its own batch: one of the three simulated members of a one-set run
on the HF level. With ``time.reference: cached`` it is simulated once, to the cap
(``time.spinup + time.average``), stored in the precursor's cache folder, and every run of the
case takes its series from there, interpolated in time onto the run's own samples.

Why that pairs as well as a reference in the batch: the precursor fixes the inflow, plane by
plane and time by time, so a zero-yaw run sees the same inflow at the same times whichever
batch it runs in. What differs between two such runs is the chaos of the turbulence they
generate (the wakes), which a reference in the batch has too: it decorrelates from a yawed set
downstream of the first disc within seconds. The stored reference is one realisation of that
flow, as good a partner as another. Measured at D/8 (docs/validation.md, item 5): the zero-yaw
mean of runs on one precursor agrees between runs to about 0.02 % of P0 over the common window.

The stored reference is the run folder of ``les_solver run`` for the zero-yaw set alone
(``result.json``, ``power_timeseries.csv``, ``hub_slice.npz``), named by a key of everything
that shapes its flow: the case (less the averaging controls, which do not change the flow),
the dtype and the solver version. A build that dies goes on from its checkpoints; two runs that
need it at once build it once (a lock file).
"""

from __future__ import annotations

import csv
import dataclasses
import fcntl
import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

import les_solver
from les_solver.config import CaseConfig, config_key
from les_solver.io import RESULT_FILE, SLICE_FILE, TIMESERIES_FILE
from les_solver.parallel import as_communicator

PREFIX = "reference-"
#: the stored series' times are written to 6 significant digits (``power_timeseries.csv``):
#: its last sample may lie this much before the cap [s]
END_TOLERANCE = 0.05


def reference_config(config: CaseConfig) -> CaseConfig:
    """The run that builds `config`'s reference: zero yaw, averaging to the cap (no target).

    Its length is the case's own: the precursor's key holds the length it records, and a
    longer reference would need (and compute) another precursor.
    """
    timing = dataclasses.replace(config.time, target_se=None, loss_sigma=None, reference="batch")
    turbines = tuple(dataclasses.replace(t, yaw_deg=0.0) for t in config.turbines)
    return config.replace(time=timing, turbines=turbines)


def reference_key(config: CaseConfig, *, dtype: torch.dtype = torch.float64) -> str:
    """Key of `config`'s stored reference: all that shapes its flow and its length.

    Left out: where files go (output, precursor cache), how often the run reports, and the
    averaging controls that decide when a run stops (block, target, minimum blocks, loss
    rule), which do not change the flow. In: the spin-up and the cap (the stored length).
    """
    data = reference_config(config).to_dict()
    data["output"] = {"sample_every": config.output.sample_every}
    data["inflow"]["precursor"]["cache_dir"] = ""
    for name in ("block", "target_se", "min_blocks", "loss_sigma", "reference"):
        data["time"].pop(name, None)
    return config_key(data, {"dtype": str(dtype), "version": les_solver.__version__})


def reference_dir(config: CaseConfig, *, dtype: torch.dtype = torch.float64) -> Path:
    """The folder of `config`'s stored reference (in its precursor cache)."""
    cache = Path(config.inflow.precursor.cache_dir)
    return cache / f"{PREFIX}{reference_key(config, dtype=dtype)}"


@dataclass(frozen=True)
class StoredReference:
    """A stored zero-yaw run: its turbine series on every inflow member and its hub slice.

    Attributes (T samples, M members, N turbines):
        key: its `reference_key`.
        directory: its run folder.
        times: (T,) sample times [s].
        power, thrust, u_d: (T, M, N) turbine series [W, N, m/s].
        hub_slice: u, v, w and u_std on the hub-height plane, (M, nx, ny) each, averaged over
            its whole averaging window (spin-up to the cap), and z, the plane's height [m].
        result: its ``result.json``.
    """

    key: str
    directory: Path
    times: np.ndarray
    power: np.ndarray
    thrust: np.ndarray
    u_d: np.ndarray
    hub_slice: dict[str, np.ndarray]
    result: dict[str, Any]

    @property
    def end(self) -> float:
        """Its last sample time [s]."""
        return float(self.times[-1])

    @property
    def reach(self) -> float:
        """The latest time [s] it answers for: its end plus two of its longest sample steps.

        Every run ends at its first step at or past the cap, as the stored run did, and its
        step may be longer than the stored run's last one: there the last sample is held.
        """
        steps = np.diff(self.times)
        return self.end + 2.0 * float(steps.max() if steps.size else 0.0) + END_TOLERANCE

    def at(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Power, thrust and u_d at `times` [s], (T', M, N) each, linear in time between
        samples (the last one held to `reach`).

        Raises:
            ValueError: a time past `reach`.
        """
        times = np.asarray(times, dtype=np.float64)
        if times.size and times.max() > self.reach:
            raise ValueError(
                f"the stored reference {self.directory} ends at t = {self.end:.2f} s, "
                f"the run needs it to t = {times.max():.2f} s"
            )
        return tuple(
            self._interpolate(times, values) for values in (self.power, self.thrust, self.u_d)
        )  # type: ignore[return-value]

    def _interpolate(self, times: np.ndarray, values: np.ndarray) -> np.ndarray:
        flat = values.reshape(len(self.times), -1)
        out = np.stack([np.interp(times, self.times, flat[:, j]) for j in range(flat.shape[1])], 1)
        return out.reshape(len(times), *values.shape[1:])

    def summary(self, *, built: bool) -> dict[str, Any]:
        """What ``result.json`` says of the reference a run was paired with."""
        return {
            "source": "cached",
            "key": self.key,
            "directory": str(self.directory),
            "built_by_this_run": built,
            "end": self.end,
            "core_seconds": self.result.get("core_seconds"),
            "wall_time": self.result.get("wall_time"),
            "simulated_batch": self.result.get("simulated_batch"),
        }


def read_power_timeseries(path: Path, members: int, turbines: int) -> dict[str, np.ndarray]:
    """``power_timeseries.csv`` of a one-set run: times (T,) and power, thrust, u_d (T, M, N)."""
    with open(path, newline="") as handle:
        rows = list(csv.reader(handle))
    header, values = rows[0], np.asarray(rows[1:], dtype=np.float64)
    out: dict[str, np.ndarray] = {"times": values[:, 0]}
    for quantity in ("power", "thrust", "u_d"):
        names = [
            (f"{quantity}_{i}" if members == 1 else f"set0_member{m}_{quantity}_{i}")
            for m in range(members)
            for i in range(turbines)
        ]
        columns = [header.index(name) for name in names]
        out[quantity] = values[:, columns].reshape(len(values), members, turbines)
    return out


def load_reference(directory: Path, key: str, members: int, turbines: int) -> StoredReference:
    """The stored reference in `directory` (its ``result.json`` must be there)."""
    result = json.loads((directory / RESULT_FILE).read_text())
    series = read_power_timeseries(directory / TIMESERIES_FILE, members, turbines)
    with np.load(directory / SLICE_FILE) as hub:
        hub_slice = {name: hub[name] for name in ("z", "u", "v", "w", "u_std") if name in hub}
    return StoredReference(
        key=key,
        directory=directory,
        times=series["times"],
        power=series["power"],
        thrust=series["thrust"],
        u_d=series["u_d"],
        hub_slice=hub_slice,
        result=result,
    )


def stored_digest(directory: Path) -> str | None:
    """The precursor digest a stored reference's ``result.json`` names, or None."""
    try:
        value = json.loads((directory / RESULT_FILE).read_text()).get("precursor_digest")
    except (OSError, ValueError, AttributeError):
        return None
    return value if isinstance(value, str) else None


def _usable(directory: Path, precursor_digest: str | None) -> bool:
    """A stored reference is there, and (where both are known) on the run's precursor."""
    if not (directory / RESULT_FILE).is_file():
        return False
    stored = stored_digest(directory)
    return precursor_digest is None or stored is None or stored == precursor_digest


def ensure_reference(
    config: CaseConfig,
    *,
    device: str = "cpu",
    dtype: torch.dtype = torch.float64,
    comm: Any = None,
    log: Callable[[str], None] | None = None,
    status: Callable[[dict[str, Any]], None] | None = None,
    precursor_digest: str | None = None,
) -> tuple[StoredReference, bool]:
    """`config`'s stored reference, simulated and stored first if there is none.

    Every rank calls it; rank 0 holds the lock while the ranks build it together. `status`
    is told ``{"phase": "reference", "reference_dir": ...}`` before a build (the build's own
    progress is in that folder's ``status.json``).

    A stored reference pairs with a run only on the precursor it was simulated on: the same
    key computed again (another machine, a cleared cache) is another realisation of the
    inflow, and a gain paired across two realisations would be the difference of two flows.
    Given the run's ``precursor_digest`` (``precursor.record_digest``), a stored reference
    whose ``result.json`` names another digest is moved aside (``<folder>.stale-<digest>``)
    and simulated again; one stored before digests were written is taken as it is.

    Returns:
        (the reference, whether this call built it).
    """
    from les_solver.cli import run_case  # the reference is a run of the solver's own

    comm = as_communicator(comm)
    directory = reference_dir(config, dtype=dtype)
    key = directory.name.removeprefix(PREFIX)
    members = max(len(config.inflow.members), 1)
    turbines = len(config.turbines)
    built = False
    lock = None
    if comm.rank == 0:
        directory.parent.mkdir(parents=True, exist_ok=True)
        if not _usable(directory, precursor_digest):
            lock = open(directory.parent / f"{directory.name}.lock", "w")  # noqa: SIM115
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:  # another run is building it
                if log:
                    log(f"waiting for another run to store the reference {directory.name}")
                fcntl.flock(lock, fcntl.LOCK_EX)
            if (directory / RESULT_FILE).is_file() and not _usable(directory, precursor_digest):
                old = stored_digest(directory)  # stale: a missing one is built below
                aside = directory.with_name(f"{directory.name}.stale-{old}")
                shutil.rmtree(aside, ignore_errors=True)
                directory.rename(aside)
                if log:
                    log(
                        f"the stored reference {directory.name} was simulated on another "
                        f"realisation of the precursor (digest {old}, this one "
                        f"{precursor_digest}): moved to {aside.name}"
                    )
    try:
        missing = comm.bcast(not (directory / RESULT_FILE).is_file() if comm.rank == 0 else None)
        if missing:
            if status and comm.rank == 0:
                status({"phase": "reference", "reference_dir": str(directory)})
            if log:
                log(
                    f"no stored zero-yaw reference {directory.name}: simulating it once, "
                    f"to t = {config.time.spinup + config.time.average:g} s"
                )
            run_case(
                reference_config(config),
                [[0.0] * turbines],
                directory,
                device=device,
                dtype=dtype,
                case_name="zero-yaw reference",
                comm=comm,
            )
            built = True
        comm.barrier()
    finally:
        if lock is not None:
            fcntl.flock(lock, fcntl.LOCK_UN)
            lock.close()
    return load_reference(directory, key, members, turbines), built
