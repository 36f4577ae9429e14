"""Command line: ``python -m les_solver precursor|run CASE.yaml ...``.

    python -m les_solver precursor CASE.yaml [--cache DIR]    (and the stored reference, if cached)
    python -m les_solver run CASE.yaml --yaw 20,0 --out DIR [--device cpu|cuda]
                                       [--dtype float32|float64] [--cache DIR]

``run`` validates the case, spins the flow up for ``time.spinup`` seconds, then averages for
``time.average`` seconds at most (less once every gain's paired SE reaches
``time.target_se``, or, with ``time.loss_sigma``, once a set is that many SEs below zero
yaw), reporting progress on stderr, and writes into DIR:

* ``power_timeseries.csv``: time, power [W], thrust [N] and u_d [m/s] of every turbine, every
  ``output.sample_every`` steps (the values of the step's last Runge-Kutta stage);
* ``hub_slice.npz``: the mean velocity on the plane at the (mean) hub height, its coordinates,
  and ``u_std``, the standard deviation in time of u there (hub TI = u_std / u);
* ``result.json`` (last, atomically): per requested yaw set, in the order given, the member-
  and time-mean farm and turbine powers, the paired gain against the run's zero-yaw
  reference and the batch-means standard errors, the precursor key, the averaging (blocks,
  why it stopped) and the run's cost; ``progress.json`` holds the same after every block.
  This is what the service's LES worker harvests; the format is in ``les_solver/README.md``.

``--yaw`` takes one angle per turbine [deg]; repeat it to run several yaw sets in one batched
run. A zero-yaw reference is always in the batch (the first all-zero set, or one appended),
and every set runs on each of the case's ``inflow.members``. With ``time.reference: cached``
the reference is simulated once per precursor and stored in its cache; runs then take it
from there instead of simulating it (`les_solver.reference`).

Exit codes: 0 success, 2 bad case or arguments, 3 simulation error (non-finite values, CFL).

Under ``mpirun -n N`` (or ``srun``) with N > 1 the ranks share the grid as z-slabs
(`les_solver.parallel`; mpi4py is imported only then): every rank runs the case, rank 0 alone
logs and writes the outputs, and the results are those of one rank to round-off. A grid with
fewer than two z cells per rank is refused at start-up (exit code 2).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import resource
import sys
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

import les_solver
from les_solver.config import CaseConfig, ConfigError, config_key
from les_solver.diagnostics import HubSliceAverage, TurbineRecorder
from les_solver.diagnostics.gains import converged_sets, paired_gains
from les_solver.io import (
    PROGRESS_FILE,
    RESULT_FILE,
    SLICE_FILE,
    STATUS_FILE,
    TIMESERIES_FILE,
    checkpoints,
    write_hub_slice,
    write_json_atomic,
    write_power_timeseries,
)
from les_solver.reference import END_TOLERANCE, StoredReference, ensure_reference
from les_solver.symmetry import BatchPlan, batch_plan, mirror_turbines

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


_QUIET = [False]  # ranks other than 0 do not log


def _log(message: str) -> None:
    if not _QUIET[0]:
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
    """Throttled progress lines on stderr (simulated time, steps/s, ETA) and, with
    `status_path`, the same as JSON in ``status.json`` (atomically; what the service shows).

    `averaging` holds the latest block check's figures (blocks, worst gain SE, target),
    updated by the run; they go into every status written after it.
    """

    def __init__(
        self,
        spinup: float,
        t_end: float,
        every: float,
        status_path: Path | None = None,
        target_se: float | None = None,
    ) -> None:
        self.spinup = spinup
        self.t_end = t_end
        self.every = every
        self.status_path = status_path
        self.averaging: dict[str, Any] = {"target_se": target_se}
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
        self.write(
            {
                "phase": "averaging" if t > self.spinup else "spinup",
                "t": float(t),
                "t_end": self.t_end,
                "fraction": float(t) / self.t_end if self.t_end > 0 else 1.0,
                "steps": steps,
                "steps_per_s": _none_if_nan(rate),
                # to the cap: a run with a target SE may stop at an earlier block
                "eta_s": _none_if_nan(eta),
                "eta_is_upper_bound": self.averaging.get("target_se") is not None,
                **self.averaging,
            }
        )

    def write(self, status: dict[str, Any]) -> None:
        """Write ``status`` (plus the wall time it was written at) to ``status.json``."""
        if self.status_path is not None:
            _write_status(self.status_path, status)


def _write_status(path: Path, status: dict[str, Any]) -> None:
    """``status.json``, for watchers only: a failure to write it (a full disk, a value JSON
    cannot hold) is logged and the run goes on."""
    try:
        write_json_atomic(path, {**status, "updated_at": time.time()})
    except (OSError, ValueError) as exc:
        _log(f"could not write {path.name} ({exc}); the run goes on")


class _ListedSeries:
    """The recorder's series for every requested batch member: reused mirror images included.

    With a stored reference (`les_solver.reference`) the run does not simulate the zero-yaw
    set: its members (at batch position ``reference`` M ...) come from the stored series at the
    run's sample times.
    """

    def __init__(
        self,
        recorder: TurbineRecorder,
        plan: BatchPlan,
        stored: StoredReference | None = None,
        reference: int = 0,
    ) -> None:
        self.recorder, self.plan = recorder, plan
        self.stored, self.reference = stored, reference

    def series(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        times, power, thrust, u_d = self.recorder.series()
        listed = [self.plan.expand(values) for values in (power, thrust, u_d)]
        if self.stored is None:
            return times, *listed
        at = self.reference * self.stored.power.shape[1]
        return times, *(
            np.concatenate([values[:, :at], stored, values[:, at:]], axis=1)
            for values, stored in zip(listed, self.stored.at(times), strict=True)
        )


class _StoredSeries:
    """A stored reference's series up to ``t_end``: the series of a run that simulates nothing."""

    def __init__(self, stored: StoredReference, t_end: float) -> None:
        # to its first sample at or past t_end, where a run of its own would have stopped
        last = min(int(np.searchsorted(stored.times, t_end - 1e-9)), len(stored.times) - 1)
        inside = np.arange(len(stored.times)) <= last
        self.values = (
            stored.times[inside],
            stored.power[inside],
            stored.thrust[inside],
            stored.u_d[inside],
        )

    def series(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.values


@dataclasses.dataclass(frozen=True)
class _Replayed:
    """What `_summarise` reads of a simulation, for a run answered from a stored reference."""

    t: float
    steps: int
    precursor_key: str | None
    precursor_digest: str | None


def with_reference(yaw_sets: list[list[float]]) -> tuple[list[list[float]], int]:
    """The batch's yaw sets and the index of its zero-yaw reference.

    The first requested all-zero set is the reference; without one, a zero set is appended
    (run, but not listed in ``result.json``'s ``yaw_sets``).
    """
    for k, angles in enumerate(yaw_sets):
        if all(a == 0.0 for a in angles):
            return yaw_sets, k
    return [*yaw_sets, [0.0] * len(yaw_sets[0])], len(yaw_sets)


def _none_if_nan(value: float) -> float | None:
    return None if not math.isfinite(value) else float(value)


def run_case(
    config: CaseConfig,
    yaw_sets: list[list[float]],
    out: Path,
    *,
    device: str = "cpu",
    dtype: torch.dtype = torch.float64,
    case_name: str = "",
    comm: Any = None,
    reuse_mirrors: bool = True,
    resume: bool = True,
) -> dict[str, Any]:
    """Run a case for all yaw sets at once, paired with a zero-yaw reference; write ``out``.

    Every yaw set runs on every inflow member (``inflow.members``), and the batch always
    holds a zero-yaw reference (the first all-zero requested set, or one appended). Averaging
    lasts ``time.average`` seconds, or ends earlier at a block boundary once every gain's
    paired standard error is below ``time.target_se`` of the reference's power.

    Args:
        config: the validated case.
        yaw_sets: K lists of N yaw angles [deg].
        out: output directory (created).
        device: torch device ("cpu" or "cuda").
        dtype: float64 or float32.
        case_name: shown in result.json.
        comm: the MPI communicator of the ranks that share the run (every rank calls
            `run_case`; rank 0 writes the files); None: one rank.
        reuse_mirrors: do not simulate a (yaw set, member) whose mirror image the batch
            already simulates; take it from that one reflected (`les_solver.symmetry`).
        resume: go on from the newest checkpoint in ``out/checkpoint`` if it is of this run
            (same case, yaw sets, dtype and solver version); the run writes one every
            ``output.checkpoint_every`` s of simulated time and removes them when it ends
            (`les_solver.io.checkpoints`).

    Returns:
        The dictionary written to ``out/result.json`` (format: `les_solver/io/README.md`).
    """
    from les_solver.parallel import as_communicator
    from les_solver.physics.turbines import ActuatorDiscs
    from les_solver.simulation import Simulation, grid_from_config

    comm = as_communicator(comm)
    writes = comm.rank == 0
    grid = grid_from_config(config, device=device, dtype=dtype, comm=comm)  # refuses thin slabs
    out.mkdir(parents=True, exist_ok=True)
    if writes:
        for name in (RESULT_FILE, PROGRESS_FILE, STATUS_FILE):
            (out / name).unlink(missing_ok=True)
    wall_start, cpu_start = time.perf_counter(), time.process_time()
    requested = len(yaw_sets)
    batch_sets, reference = with_reference(yaw_sets)
    members = config.inflow.members if config.inflow.kind == "precursor" else ()
    n_members = max(len(members), 1)
    n_sets = len(batch_sets)
    batch = n_sets * n_members
    member_yaw = [angles for angles in batch_sets for _ in range(n_members)]  # b = k M + m
    digest = None  # the precursor's content (precursor.record_digest)
    if config.inflow.kind == "precursor":  # compute a missing precursor on this device/dtype
        from les_solver.precursor import ensure_precursor, record_digest

        def precursor_status(status: dict[str, Any]) -> None:
            if writes:
                _write_status(out / STATUS_FILE, status)

        record = ensure_precursor(
            config, device=device, dtype=dtype, comm=comm, status=precursor_status
        )
        digest = record_digest(record)
    stored: StoredReference | None = None
    stored_built = False
    if config.time.reference == "cached" and config.turbines:
        stored, stored_built = ensure_reference(
            config,
            device=device,
            dtype=dtype,
            comm=comm,
            log=_log if writes else None,
            status=lambda status: _write_status(out / STATUS_FILE, status),
            precursor_digest=digest,
        )
        if stored.end < config.time.spinup + config.time.average - END_TOLERANCE:
            raise RunError(
                f"the stored reference {stored.directory} ends at t = {stored.end} s, before "
                f"the cap (t = {config.time.spinup + config.time.average} s)"
            )
    # the sets the run simulates: all but a stored reference
    simulated_sets = [a for k, a in enumerate(batch_sets) if stored is None or k != reference]
    if not simulated_sets:  # zero yaw alone: its answer is the stored run's
        assert stored is not None
        return _replay_reference(
            config,
            stored,
            stored_built,
            out,
            grid=grid,
            device=device,
            dtype=dtype,
            case_name=case_name,
            writes=writes,
            ranks=comm.size,
        )
    plan = batch_plan(config, simulated_sets, reuse=reuse_mirrors)
    discs = (
        ActuatorDiscs(config.turbines, grid, yaw_deg=plan.yaw, rho=config.physics.rho)
        if config.turbines
        else None
    )
    identity = {
        "version": les_solver.__version__,
        "config": _run_identity(config),
        "yaw_sets": batch_sets,
        "dtype": str(dtype),
        "simulated": plan.simulated,
        "member": plan.member,
        "reference": None if stored is None else stored.key,
    }
    found, ignored = checkpoints.find(out, identity) if resume else (None, None)
    if ignored and writes:
        _log(f"not resuming: {ignored}; starting from t = 0")
    if found is not None:
        sim = Simulation.restart(
            found.simulation, [discs] if discs else [], device=device, dtype=dtype, comm=comm
        )
        if writes:
            _log(f"resuming from the checkpoint at t = {found.t:.1f} s (step {found.steps})")
    else:
        sim = Simulation(
            config,
            [discs] if discs else [],
            device=device,
            dtype=dtype,
            batch=plan.simulated,
            comm=comm,
            member_index=plan.member if members else None,
        )
    timing = config.time
    spinup, average = timing.spinup, timing.average
    t_end = spinup + average
    hub = _hub_height(config, grid)
    every = config.output.sample_every
    expected_steps = int(t_end / timing.dt) + 2 if timing.dt else 1024
    recorder = TurbineRecorder(t_start=spinup, capacity=expected_steps // every + 1)
    # every requested batch member: reused ones and a stored reference included
    listed = _ListedSeries(recorder, plan, stored, reference)
    slice_average = HubSliceAverage(grid, hub)
    progress = Progress(
        spinup,
        t_end,
        config.output.progress_every,
        status_path=out / STATUS_FILE if writes else None,
        target_se=timing.target_se,
    )
    next_check = [spinup + timing.block]
    stopped = ["cap"]
    lost: list[int] = []  # requested sets that converged by the loss rule
    every_s = config.output.checkpoint_every
    next_checkpoint = [every_s]
    earlier = {"wall": 0.0, "cpu": 0.0, "resumed": []}  # of the runs this one goes on from
    if found is not None:
        recorder.load_state_dict(found.state["recorder"], grid.device)
        slice_average.load_state_dict(found.state["slice"], grid.device)
        next_check[0] = float(found.state["next_check"])
        next_checkpoint[0] = float(found.state["next_checkpoint"])
        earlier = {
            "wall": float(found.state["wall"]),
            "cpu": float(found.state["cpu"]),
            "resumed": [*found.state["resumed"], {"t": found.t, "steps": found.steps}],
        }

    def cost() -> tuple[float, float]:
        """Wall [s] and CPU [core s, every rank] of this run and those it goes on from."""
        cpu = comm.sum(torch.tensor([time.process_time() - cpu_start], dtype=torch.float64))[0]
        return earlier["wall"] + time.perf_counter() - wall_start, earlier["cpu"] + float(cpu)

    def summary() -> dict[str, Any]:
        wall, cpu = cost()
        result = _summarise(
            config,
            batch_sets,
            requested,
            reference,
            n_members,
            listed,
            sim=sim,
            grid=grid,
            device=device,
            dtype=dtype,
            case_name=case_name,
            stopped=stopped[0],
            by_loss=lost,
            wall=wall,
            cpu=cpu,
            ranks=comm.size,
            simulated_batch=plan.simulated,
        )
        if earlier["resumed"]:
            result["resumed"] = earlier["resumed"]
        result["reference_run"] = (
            {"source": "batch"} if stored is None else stored.summary(built=stored_built)
        )
        return result

    def checkpoint(s: Simulation) -> None:
        while next_checkpoint[0] <= s.t + 1e-9:
            next_checkpoint[0] += every_s
        wall, cpu = cost()
        state = {
            "recorder": recorder.state_dict(),
            "slice": slice_average.state_dict(),
            "next_check": next_check[0],
            "next_checkpoint": next_checkpoint[0],
            "wall": wall,
            "cpu": cpu,
            "resumed": earlier["resumed"],
        }
        began = time.perf_counter()
        size = checkpoints.write(out, s, state, identity)
        if writes:
            _log(
                f"checkpoint at t = {s.t:.1f} s (step {s.steps}): {size / 1e6:.1f} MB in "
                f"{time.perf_counter() - began:.2f} s"
            )

    def callback(s: Simulation) -> bool:
        stop = sample(s)
        if not stop and every_s > 0 and s.t >= next_checkpoint[0] - 1e-9 and s.t < t_end - 1e-9:
            checkpoint(s)
        return stop

    def sample(s: Simulation) -> bool:
        if s.steps % every:
            return False
        if discs is not None:
            recorder.record(s.t, discs.power, discs.thrust, discs.disc_velocity)
        if s.t > spinup:
            state = s.state
            slice_average.add(state.u, state.v, state.w)
        progress(s.t, s.steps)
        if discs is None or s.t < next_check[0] - 1e-9:
            return False
        next_check[0] += timing.block
        snapshot = summary()
        if writes:
            write_json_atomic(out / PROGRESS_FILE, snapshot)
        progress.averaging.update(
            blocks=snapshot["averaging"]["blocks"],
            worst_gain_se_relative=snapshot["averaging"]["worst_gain_se_relative"],
        )
        if timing.target_se is None or snapshot["averaging"]["blocks"] < timing.min_blocks:
            return False
        sets = snapshot["yaw_sets"]
        done, by_loss = converged_sets(
            [e["gain_relative"] for e in sets],
            [np.nan if e["gain_se_relative"] is None else e["gain_se_relative"] for e in sets],
            target_se=timing.target_se,
            loss_sigma=timing.loss_sigma,
        )
        if not done.all():
            return False
        stopped[0] = "target"
        lost[:] = [int(k) for k in np.flatnonzero(by_loss)]
        worst = snapshot["averaging"]["worst_gain_se_relative"]
        _log(
            f"averaging converged after {s.t - spinup:.0f} s: paired gain SE "
            f"{100 * worst:.3f} % of P0 (target {100 * timing.target_se:.3f} %)"
            + (
                f"; yaw set(s) {lost} clearly below zero yaw (gain + {timing.loss_sigma:g} SE < 0)"
                if lost
                else ""
            )
        )
        return True

    _log(
        f"{case_name or 'case'}: {grid.nx} x {grid.ny} x {grid.nz} = {grid.cells} cells, "
        f"{n_sets} yaw set(s) (reference: set {reference}) x {n_members} inflow member(s), "
        f"spin-up {spinup} s + averaging {average} s"
        + (f" (or to a paired SE of {timing.target_se:g} P0)" if timing.target_se else "")
        + f", device {device}, {dtype}"
    )
    sim.run(t_end, callback=callback)
    progress(sim.t, sim.steps, force=True)
    if slice_average.count == 0:  # averaging shorter than one sample interval
        state = sim.state
        slice_average.add(state.u, state.v, state.w)

    u_mean, v_mean, w_mean = slice_average.mean()
    if not np.isfinite(u_mean).all():
        raise RunError("the mean hub-height velocity is not finite")
    u_std = plan.expand_fields(slice_average.u_std())
    u_mean, w_mean = plan.expand_fields(u_mean), plan.expand_fields(w_mean)
    v_mean = plan.expand_fields(v_mean, odd=True)
    if stored is not None:  # the reference's members: the stored run's mean over its window
        at = reference * n_members
        fields = {"u": u_mean, "v": v_mean, "w": w_mean, "u_std": u_std}
        u_mean, v_mean, w_mean, u_std = (
            np.concatenate([values[:at], stored.hub_slice[name], values[at:]])
            for name, values in fields.items()
        )
    result = summary()
    if not writes:
        return result
    if discs is not None:
        times, power, thrust, u_d = listed.series()
        write_power_timeseries(out / TIMESERIES_FILE, times, power, thrust, u_d, members=n_members)
    else:
        empty = np.zeros((0, batch, 0))
        write_power_timeseries(out / TIMESERIES_FILE, [], empty, empty, empty)
    write_hub_slice(
        out / SLICE_FILE,
        x=grid.x.cpu().double().numpy(),
        y=grid.y.cpu().double().numpy(),
        z=slice_average.height,
        u=u_mean,
        v=v_mean,
        w=w_mean,
        yaw_deg=np.asarray(member_yaw, dtype=np.float64).reshape(batch, len(config.turbines)),
        u_std=u_std,
    )
    write_json_atomic(out / RESULT_FILE, result)
    checkpoints.remove(out)
    return result


def _replay_reference(
    config: CaseConfig,
    stored: StoredReference,
    built: bool,
    out: Path,
    *,
    grid: Any,
    device: str,
    dtype: torch.dtype,
    case_name: str,
    writes: bool,
    ranks: int,
) -> dict[str, Any]:
    """The run of zero yaw alone on a case with a stored reference: the stored run's answer.

    Nothing is simulated. It averages what a run of zero yaw alone would have: with a target,
    ``time.min_blocks`` blocks (its gain, 0, has no error and meets any target at once), else
    to the cap; its hub slice is the stored run's, averaged to the cap.
    """
    wall_start, cpu_start = time.perf_counter(), time.process_time()
    timing = config.time
    if timing.target_se is not None:
        t_end = timing.spinup + min(timing.min_blocks * timing.block, timing.average)
        stopped = "target"
    else:
        t_end, stopped = timing.spinup + timing.average, "cap"
    series = _StoredSeries(stored, t_end)
    times = series.values[0]
    replayed = _Replayed(
        t=float(times[-1]),
        steps=len(times) * config.output.sample_every,
        precursor_key=stored.result.get("precursor_key"),
        precursor_digest=stored.result.get("precursor_digest"),
    )
    n_members = stored.power.shape[1]
    result = _summarise(
        config,
        [[0.0] * len(config.turbines)],
        1,
        0,
        n_members,
        series,
        sim=replayed,
        grid=grid,
        device=device,
        dtype=dtype,
        case_name=case_name,
        stopped=stopped,
        wall=time.perf_counter() - wall_start,
        cpu=(time.process_time() - cpu_start) * ranks,
        ranks=ranks,
        simulated_batch=0,
    )
    result["reference_run"] = stored.summary(built=built)
    if not writes:
        return result
    _, power, thrust, u_d = series.series()
    write_power_timeseries(out / TIMESERIES_FILE, times, power, thrust, u_d, members=n_members)
    hub = stored.hub_slice
    write_hub_slice(
        out / SLICE_FILE,
        x=grid.x.cpu().double().numpy(),
        y=grid.y.cpu().double().numpy(),
        z=float(hub["z"]),
        u=hub["u"],
        v=hub["v"],
        w=hub["w"],
        yaw_deg=np.zeros((n_members, len(config.turbines))),
        u_std=hub.get("u_std"),
    )
    write_json_atomic(out / RESULT_FILE, result)
    return result


def _hub_height(config: CaseConfig, grid: Any) -> float:
    """The height of a run's hub slice: the turbines' mean hub height, inside the grid."""
    hub = float(np.mean([t.hub_height for t in config.turbines])) if config.turbines else 90.0
    return min(max(hub, 0.5 * grid.dz), grid.lz - 0.5 * grid.dz)  # the first and last centres


def _run_identity(config: CaseConfig) -> dict[str, Any]:
    """What of a case a checkpoint must share with the run that goes on from it: all but
    where files go (output folder, precursor cache) and how often it reports or checkpoints."""
    data = config.to_dict()
    data["output"] = {"sample_every": config.output.sample_every}
    if isinstance(data["inflow"].get("precursor"), dict):
        data["inflow"]["precursor"]["cache_dir"] = ""
    return data


def _summarise(
    config: CaseConfig,
    batch_sets: list[list[float]],
    requested: int,
    reference: int,
    n_members: int,
    recorder: TurbineRecorder | _ListedSeries,
    *,
    sim: Any,
    grid: Any,
    device: str,
    dtype: torch.dtype,
    case_name: str,
    stopped: str,
    by_loss: Sequence[int] = (),
    wall: float,
    cpu: float,
    ranks: int,
    simulated_batch: int | None = None,
) -> dict[str, Any]:
    """The content of result.json (and of progress.json while the run goes on)."""
    n_sets, n_turbines = len(batch_sets), len(config.turbines)
    timing = config.time
    entries: list[dict[str, Any]] = []
    averaging: dict[str, Any] = {
        "block": timing.block,
        "blocks": 0,
        "samples": 0,
        "time": max(sim.t - timing.spinup, 0.0),
        "target_se": timing.target_se,
        "cap": timing.average,
        "stopped": stopped,
        "loss_sigma": timing.loss_sigma,
        # requested sets that stopped as clearly below zero yaw, not at the SE target
        "converged_by_loss": list(by_loss),
        "worst_gain_se_relative": None,
    }
    if n_turbines:
        times, power, thrust, u_d = recorder.series()
        shape = (len(times), n_sets, n_members, n_turbines)
        gains = paired_gains(
            times,
            power.reshape(shape),
            reference=reference,
            t_start=timing.spinup,
            block=timing.block,
        )
        window = times > timing.spinup
        thrust_mean = thrust.reshape(shape)[window].mean(axis=(0, 2))
        u_d_mean = u_d.reshape(shape)[window].mean(axis=(0, 2))
        p0 = float(gains.farm_power[reference])
        common = _common_window(timing)
        in_common = window & (times <= common[1] + 1e-9)
        reference_series = power.reshape(shape)[:, reference].mean(axis=1).sum(axis=-1)
        p_common = float(reference_series[in_common].mean()) if in_common.any() else p0
        scale = p_common / p0 if p0 else 1.0
        averaging["common_window"] = {"start": common[0], "end": common[1], "farm_power": p_common}
        for k, angles in enumerate(batch_sets):
            turbines = []
            for i, t in enumerate(config.turbines):
                values = {
                    "index": i,
                    "x": t.x,
                    "y": t.y,
                    "yaw": angles[i],
                    "power": float(gains.turbine_power[k, i]),
                    "power_paired": float(gains.turbine_power[k, i]) * scale,
                    "power_se": _none_if_nan(gains.turbine_power_se[k, i]),
                    "thrust": float(thrust_mean[k, i]),
                    "u_d": float(u_d_mean[k, i]),
                }
                bad = [
                    key
                    for key in ("power", "thrust", "u_d")
                    if not math.isfinite(float(values[key]))  # type: ignore[arg-type]
                ]
                if bad:
                    raise RunError(f"mean {bad[0]} of turbine {i} (yaw set {k}) is not finite")
                turbines.append(values)
            gain_se = _none_if_nan(gains.gain_se[k])
            entries.append(
                {
                    "yaw": angles,
                    "turbines": turbines,
                    "farm_power": float(gains.farm_power[k]),
                    # the reference's power over the window every run of the case averages,
                    # times this set's paired gain: comparable between runs (see below)
                    "farm_power_paired": p_common * (1.0 + float(gains.gain[k]) / p0),
                    "farm_power_se": _none_if_nan(gains.farm_power_se[k]),
                    "gain": float(gains.gain[k]),
                    "gain_se": gain_se,
                    "gain_relative": float(gains.gain[k]) / p0,
                    "gain_se_relative": None if gain_se is None else gain_se / p0,
                    "member_gain_relative": [float(g) / p0 for g in gains.member_gain[k]],
                    "is_reference": k == reference,
                    "members": n_members,
                }
            )
        averaging.update(
            blocks=gains.blocks,
            samples=gains.samples,
            worst_gain_se_relative=_none_if_nan(gains.worst_relative_gain_se())
            if n_sets > 1
            else 0.0,
        )
    else:
        entries = [
            {"yaw": a, "turbines": [], "farm_power": 0.0, "is_reference": k == reference}
            for k, a in enumerate(batch_sets)
        ]
    listed = entries[:requested]
    first = listed[0]
    return {
        "version": les_solver.__version__,
        "case": case_name,
        "case_hash": config_key(config),
        "precursor_key": getattr(sim, "precursor_key", None),
        # which realisation of that precursor (its content: precursor.record_digest)
        "precursor_digest": getattr(sim, "precursor_digest", None),
        # the first requested yaw set, as before batching (kept for older readers)
        "yaw": first["yaw"],
        "turbines": first["turbines"],
        "farm_power": first["farm_power"],
        "yaw_sets": listed,
        "reference": entries[reference],
        "reference_index": reference if reference < requested else None,
        "inflow_members": [{"shift": m.shift, "mirror": m.mirror} for m in config.inflow.members]
        if config.inflow.kind == "precursor"
        else [],
        # the case's mirror symmetry: a yaw set and its mirror image give one answer
        "mirror_turbines": mirror_turbines(config),
        "averaging": averaging,
        "wall_time": wall,
        "core_seconds": cpu,
        "ranks": ranks,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "core_seconds_per_yaw_set": cpu / requested,
        "threads": torch.get_num_threads(),
        "cells": grid.cells,
        "batch": n_sets * n_members,
        # batch members simulated: the others are mirror images of simulated ones
        "simulated_batch": n_sets * n_members if simulated_batch is None else simulated_batch,
        "steps": sim.steps,
        "dt": sim.t / sim.steps if sim.steps else config.time.dt,
        "simulated_time": sim.t,
        "spinup": timing.spinup,
        "average": timing.average,
        "samples": averaging["samples"],
        "device": str(device),
        "dtype": str(dtype).removeprefix("torch."),
        "files": {"hub_slice": SLICE_FILE, "power_timeseries": TIMESERIES_FILE},
    }


def _common_window(timing: Any) -> tuple[float, float]:
    """The averaging window [start, end] [s] that every run of a case covers: the minimum
    blocks when the run may stop at a target SE, else the whole averaging.

    Why: runs on one precursor see the same inflow at the same times, so the zero-yaw
    reference's power over this window is the same in every run (to the chaos between
    them, 0.02 % at D/8), while its power over a run's own window is not: a run that
    averages to 2400 s and one that stops at 1200 s differ by the inflow's slow
    fluctuations (0.9 % of P0 on the D/8 precursor of session 9). A set's absolute mean
    power carries that difference; the reference's power over the common window times the
    set's paired gain (``farm_power_paired``) does not, and its error is the paired SE.
    """
    start = timing.spinup
    if timing.target_se is not None:
        return start, start + min(timing.min_blocks * timing.block, timing.average)
    return start, start + timing.average


def _load(path: str, cache: Path | None) -> CaseConfig:
    return _with_cache(CaseConfig.from_yaml(Path(path)), cache)


def _check_device(device: str) -> str:
    """The device of this rank: `cuda` on a node with several GPUs is the local rank's one."""
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise UsageError(f"--device {device}: no CUDA device is available here")
    if not (device == "cpu" or device.startswith("cuda")):
        raise UsageError(f"--device {device!r}: expected cpu or cuda[:k]")
    if device == "cuda":
        return rank_device(device, _local_rank(), torch.cuda.device_count())
    return device


def _local_rank() -> int:
    """This process's rank on its node, from the launcher's environment (0 without one)."""
    for name in ("OMPI_COMM_WORLD_LOCAL_RANK", "SLURM_LOCALID", "MPI_LOCALRANKID"):
        if name in os.environ:
            return int(os.environ[name])
    return 0


def rank_device(device: str, local_rank: int, gpus: int) -> str:
    """`cuda` for the rank `local_rank` of a node with `gpus` GPUs: one GPU per rank, round
    robin (ranks beyond the GPU count share them); an explicit `cuda:k` or `cpu` stays."""
    if device != "cuda" or gpus <= 1:
        return device
    return f"cuda:{local_rank % gpus}"


def _cmd_run(args: argparse.Namespace) -> int:
    config = _load(args.case, args.cache)
    yaw_sets = parse_yaw_sets(args.yaw, config)
    device = _check_device(args.device)
    result = run_case(
        config,
        yaw_sets,
        Path(args.out),
        device=device,
        dtype=DTYPES[args.dtype],
        case_name=Path(args.case).name,
        comm=args.comm,
        reuse_mirrors=args.reuse_mirrors,
        resume=not args.fresh,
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
    from les_solver.precursor import ensure_precursor, precursor_path, record_digest

    device = _check_device(args.device)
    start = time.perf_counter()
    path = precursor_path(config, dtype=DTYPES[args.dtype])
    cached = path.is_file()
    record = ensure_precursor(config, device=device, dtype=DTYPES[args.dtype], comm=args.comm)
    _log(
        f"precursor {'found in the cache' if cached else 'computed'} in "
        f"{time.perf_counter() - start:.1f} s: {path} ({len(record.times)} inflow planes)"
    )
    if config.time.reference == "cached" and config.turbines:  # and the case's stored reference
        start = time.perf_counter()
        stored, built = ensure_reference(
            config,
            device=device,
            dtype=DTYPES[args.dtype],
            comm=args.comm,
            log=_log,
            precursor_digest=record_digest(record),
        )
        _log(
            f"zero-yaw reference {'simulated and stored' if built else 'found stored'} in "
            f"{time.perf_counter() - start:.1f} s: {stored.directory}"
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
    _add_threads(pre)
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
    run.add_argument(
        "--no-mirror-reuse",
        dest="reuse_mirrors",
        action="store_false",
        help="simulate every (yaw set, member) even where the batch holds its mirror image",
    )
    run.add_argument(
        "--fresh",
        action="store_true",
        help="start from t = 0 even where --out holds a checkpoint of this run (by default a "
        "run that died goes on from its last checkpoint when started again)",
    )
    _add_threads(run)
    run.set_defaults(func=_cmd_run)
    return parser


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _add_threads(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--threads",
        type=_positive_int,
        default=None,
        metavar="N",
        help="torch threads of each rank (default: torch's own, i.e. OMP_NUM_THREADS or every "
        "core); a run uses ranks x threads cores",
    )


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
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    rank, size = _world()
    args.comm = None
    if size > 1:
        from mpi4py import MPI

        args.comm = MPI.COMM_WORLD
        _QUIET[0] = rank > 0
    from les_solver.parallel import DecompositionError
    from les_solver.simulation import SimulationError

    # these errors arise on every rank at once (the checks use reduced values), so every
    # rank returns; any other error on one rank would leave the others waiting: abort them
    try:
        return args.func(args)
    except (ConfigError, UsageError, DecompositionError) as exc:
        _log(f"error: {exc}")
        return EXIT_BAD_CASE
    except (SimulationError, RunError) as exc:
        _log(f"simulation error: {exc}")
        return EXIT_SIMULATION
    except Exception:
        if args.comm is None:
            raise
        traceback.print_exc()
        args.comm.Abort(1)
        raise
