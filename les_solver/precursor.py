"""The neutral ABL precursor: run once per (inflow, grid, dt), record inflow planes, cache.

The precursor is a periodic channel of the turbine domain's cross-section (same ly, lz, ny, nz,
dt and physics, its own lx and nx) driven by the mean pressure gradient. With
`inflow.precursor.shift` its streamwise periodicity is shifted in span (Munters et al. 2016):
a fringe at its end relaxes toward the shifted plane just upstream of it, so that the streaks
of the ABL drift across the span instead of staying in place. After its spin-up it
records the y-z plane at x = 0 every `record_every` steps for the turbine run's whole length
(spin-up + averaging), and the 3-D field at the start of the recording. The record is stored
under `inflow.precursor.cache_dir/<key>.pt`, where the key hashes everything that changes it;
every run whose key matches loads it instead of recomputing.

On several ranks the precursor runs once, decomposed like any run: each rank records its
slab of the planes, rank 0 gathers and writes the whole record, and every rank reads it. The
record does not depend on the number of ranks (beyond round-off), so one cache serves every
rank count. The cache directory must be one that every rank sees.
"""

from __future__ import annotations

import dataclasses
import hashlib
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

import les_solver
from les_solver.config import (
    CaseConfig,
    DomainConfig,
    GridConfig,
    InflowConfig,
    OutputConfig,
    TimeConfig,
    config_key,
)
from les_solver.grid import Grid
from les_solver.io import checkpoints
from les_solver.parallel import as_communicator


@dataclass
class PrecursorRecord:
    """Recorded precursor inflow.

    Attributes:
        key: the cache key.
        times: (T,) times [s] of the planes, from 0 at the start of the recording.
        planes: (T, 3, ny, nz) u, v (centres) and w (faces) [m/s] at x = 0.
        field: (3, nx_p, ny, nz) the precursor's velocity at the start of the recording.
        lx: precursor length [m].
    """

    key: str
    times: Tensor
    planes: Tensor
    field: Tensor
    lx: float

    def initial_field(self, grid: Grid) -> tuple[Tensor, Tensor, Tensor]:
        """Initial velocity for a turbine domain on `grid`, each (1, nx, ny, nz) (the whole
        height: `Simulation` keeps its slab).

        The precursor's 3-D field when the grids match, otherwise its first plane repeated
        along x (the projection and the spin-up make it consistent).
        """
        if (
            tuple(self.field.shape[1:]) == grid.global_shape
            and abs(self.lx - grid.lx) < 1e-9 * grid.lx
        ):
            field = self.field.to(device=grid.device, dtype=grid.dtype)
            return field[0:1], field[1:2], field[2:3]
        plane = self.planes[0].to(device=grid.device, dtype=grid.dtype).unsqueeze(1)
        shape = (1, *grid.global_shape)
        return tuple(plane[i : i + 1].expand(shape) for i in range(3))  # type: ignore[return-value]


class PlaneRecorder:
    """The inflow planes x = 0 of a run: (T, 3, ny, nz) in one buffer on the run's device.

    The buffer is allocated once and doubled when full (a small tensor kept per step would
    fragment the heap among the step's temporaries, see les_solver/diagnostics/averaging.py),
    and it stays on the device: recording copies device to device and reads nothing back,
    so it does not synchronise a GPU run with the host. The times are host floats.

    Args:
        first: the first plane (3, ny, nz), at time 0.
        capacity: expected number of planes (a hint; the buffer grows past it).
    """

    def __init__(self, first: Tensor, capacity: int) -> None:
        capacity = max(capacity, 2)
        self._times = torch.zeros(capacity, dtype=torch.float64)
        self._planes = torch.empty((capacity, *first.shape), dtype=first.dtype, device=first.device)
        self._planes[0] = first
        self.count = 1

    def record(self, t: float, u: Tensor, v: Tensor, w: Tensor) -> None:
        """Append the planes x = 0 of the first batch entry of u, v, w at time t [s]."""
        if self.count == len(self._times):
            self._times = torch.cat((self._times, torch.zeros_like(self._times)))
            self._planes = torch.cat((self._planes, torch.empty_like(self._planes)))
        self._times[self.count] = t
        for i, f in enumerate((u, v, w)):
            self._planes[self.count, i].copy_(f[0, 0])
        self.count += 1

    @classmethod
    def restore(cls, times: Tensor, planes: Tensor) -> PlaneRecorder:
        """A recorder holding ``times`` (T,) and ``planes`` (T, 3, ny, nz), room for more."""
        recorder = cls(planes[0], 2 * len(times))
        recorder._times[: len(times)] = times
        recorder._planes[: len(times)] = planes
        recorder.count = len(times)
        return recorder

    @property
    def times(self) -> Tensor:
        """(T,) recording times [s] (a view of the buffer)."""
        return self._times[: self.count]

    @property
    def planes(self) -> Tensor:
        """(T, 3, ny, nz) planes on the device (a view of the buffer)."""
        return self._planes[: self.count]


def precursor_case(config: CaseConfig) -> CaseConfig:
    """The periodic precursor case that feeds `config`'s inflow."""
    settings = config.inflow.precursor
    lx = settings.lx if settings.lx is not None else config.domain.lx
    nx = settings.nx if settings.nx is not None else config.grid.nx
    inflow = config.inflow
    # the averaging controls of the turbine run do not change the precursor (nor its key)
    time_defaults = TimeConfig(dt=1.0)
    return CaseConfig(
        domain=DomainConfig(lx=lx, ly=config.domain.ly, lz=config.domain.lz),
        grid=GridConfig(nx=nx, ny=config.grid.ny, nz=config.grid.nz),
        time=dataclasses.replace(
            config.time,
            spinup=settings.spinup,
            average=0.0,
            block=time_defaults.block,
            target_se=None,
            min_blocks=time_defaults.min_blocks,
            loss_sigma=None,
            reference="batch",
        ),
        physics=dataclasses.replace(config.physics, pressure_gradient=True),
        inflow=InflowConfig(
            kind="periodic",
            precursor=settings,
            shift=settings.shift,
            fringe_start=inflow.fringe_start if settings.shift else InflowConfig.fringe_start,
            fringe_end=inflow.fringe_end if settings.shift else InflowConfig.fringe_end,
            fringe_rate=inflow.fringe_rate if settings.shift else InflowConfig.fringe_rate,
        ),
        turbines=(),
        output=OutputConfig(),
    )


def precursor_key(config: CaseConfig, *, dtype: torch.dtype = torch.float64) -> str:
    """Cache key of `config`'s precursor: its case (less output/cache dir), duration and dtype.

    The dtype is part of the key: a float32 precursor is a different (rounded) flow and must
    not feed a float64 run, nor the other way round.
    """
    case = precursor_case(config)
    settings = dataclasses.replace(case.inflow.precursor, cache_dir="")
    duration = config.time.spinup + config.time.average
    extra = {"duration": duration, "dtype": str(dtype), "version": les_solver.__version__}
    if settings.shift:  # the fringe that applies the shift changes the flow
        inflow = case.inflow
        extra["fringe"] = [inflow.fringe_start, inflow.fringe_end, inflow.fringe_rate]
    # time.loss_sigma and time.reference (a turbine run's averaging controls) came after the
    # cache: left out, every cached precursor keeps its key
    later = ("loss_sigma", "reference")
    timing = {k: v for k, v in dataclasses.asdict(case.time).items() if k not in later}
    return config_key(case.domain, case.grid, timing, case.physics, settings, extra)


def precursor_path(config: CaseConfig, *, dtype: torch.dtype = torch.float64) -> Path:
    """Where `config`'s precursor record in `dtype` is cached."""
    return Path(config.inflow.precursor.cache_dir) / f"{precursor_key(config, dtype=dtype)}.pt"


def run_precursor(
    config: CaseConfig,
    *,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float64,
    progress: bool = True,
    comm: Any = None,
    status: Callable[[dict[str, Any]], None] | None = None,
) -> PrecursorRecord | None:
    """Run the precursor of `config` (spin-up, then record planes) and return the record.

    With several ranks (`comm`) every rank calls it; rank 0 returns the whole record, the
    others None. `status`, on rank 0, is handed the progress (phase "precursor", simulated
    time against its end, steps per second, time left) with every progress line.

    The planes are recorded into a buffer on the run's device and copied to the host once,
    at the end, so recording does not synchronise the device with the host at every step.

    Every ``config.output.checkpoint_every`` s of simulated time it writes a checkpoint (the
    flow, and the planes so far) beside the cache file, in ``<key>.partial/``; a precursor
    that was cut short (its run killed) goes on from there the next time it is asked for,
    with any number of ranks, and ends as if it had never stopped. The folder goes once the
    record is complete.
    """
    from les_solver.simulation import Simulation

    case = precursor_case(config)
    comm = as_communicator(comm)
    key = precursor_key(config, dtype=dtype)
    partial = partial_path(config, dtype=dtype)
    found, ignored = checkpoints.find(partial, {"precursor": key})
    if ignored and comm.rank == 0 and progress:
        print(f"precursor: not resuming: {ignored}", file=sys.stderr, flush=True)
    if found is not None:
        sim = Simulation.restart(found.simulation, device=device, dtype=dtype, comm=comm)
        if comm.rank == 0 and progress:
            print(f"precursor: resuming from t = {found.t:.1f} s", file=sys.stderr, flush=True)
    else:
        sim = Simulation(case, device=device, dtype=dtype, comm=comm)
    saved = found.state if found is not None else {}
    every_s = config.output.checkpoint_every
    next_checkpoint = [float(saved.get("next_checkpoint", every_s))]
    settings = case.inflow.precursor
    duration = config.time.spinup + config.time.average
    started = time.monotonic()
    last_report = [started]

    t_end = settings.spinup + duration

    def report(s: Simulation) -> None:
        now = time.monotonic()
        if not (progress or status) or comm.rank != 0:
            return
        if now - last_report[0] < config.output.progress_every:
            return
        last_report[0] = now
        rate = s.steps / (now - started)
        if progress:
            print(
                f"precursor: t = {s.t:.1f} s, {rate:.2f} steps/s, CFL {s.cfl:.3f}",
                file=sys.stderr,
                flush=True,
            )
        if status is not None:
            t = float(s.t)
            status(
                {
                    "phase": "precursor",
                    "t": t,
                    "t_end": t_end,
                    "fraction": t / t_end,
                    "steps": s.steps,
                    "steps_per_s": rate,
                    "eta_s": (now - started) * (t_end - t) / t if t > 0 else None,
                }
            )

    recording: dict[str, Any] = {}  # t_start, field, recorder once the spin-up is done

    def checkpoint(s: Simulation) -> None:
        if every_s <= 0 or s.t < next_checkpoint[0] - 1e-9 or s.t >= t_end - 1e-9:
            return
        while next_checkpoint[0] <= s.t + 1e-9:
            next_checkpoint[0] += every_s
        state: dict[str, Any] = {"next_checkpoint": next_checkpoint[0]}
        if recording:  # gathers are collective: every rank takes part
            recorder = recording["recorder"]
            state.update(
                t_start=recording["t_start"],
                times=recorder.times.clone(),
                field=comm.gather_z(recording["field"]),
                planes=comm.gather_z(recorder.planes),
            )
        checkpoints.write(partial, s, state, {"precursor": key})

    def spinup_step(s: Simulation) -> None:
        report(s)
        checkpoint(s)

    sim.run(settings.spinup, callback=spinup_step)
    if "planes" in saved:  # resumed while recording
        grid = sim.grid
        field = grid.local_z(saved["field"]).to(device=grid.device, dtype=grid.dtype)
        planes = grid.local_z(saved["planes"]).to(device=grid.device, dtype=grid.dtype)
        recording.update(t_start=float(saved["t_start"]), field=field)
        recording["recorder"] = PlaneRecorder.restore(saved["times"], planes)
    else:
        state = sim.state
        field = torch.stack((state.u[0], state.v[0], state.w[0]))
        step = case.time.dt or sim.dt
        capacity = int(duration / (step * settings.record_every)) + 2 if step > 0 else 1024
        recording.update(t_start=sim.t, field=field, recorder=PlaneRecorder(field[:, 0], capacity))
    t_start, field, recorder = recording["t_start"], recording["field"], recording["recorder"]
    while sim.t - t_start < duration - 1e-9:
        sim.step()
        report(sim)
        if sim.steps % settings.record_every == 0:
            state = sim.state
            recorder.record(sim.t - t_start, state.u, state.v, state.w)
        checkpoint(sim)
    times, planes = recorder.times, recorder.planes
    sim.check()
    whole_planes = comm.gather_z(planes)
    whole_field = comm.gather_z(field)
    if whole_planes is None or whole_field is None:
        return None
    return PrecursorRecord(
        key=precursor_key(config, dtype=dtype),
        times=times.clone(),
        planes=whole_planes.to("cpu", copy=True).contiguous(),  # not a view of the buffer
        field=whole_field.cpu().contiguous(),
        lx=case.domain.lx,
    )


def record_digest(record: PrecursorRecord) -> str:
    """A fingerprint of a precursor's content: 16 hex digits of the SHA-256 of its times,
    recorded planes and initial field.

    The cache key names the case a precursor was computed for, not the flow it holds: the ABL
    is chaotic and round-off differs between machines, so the same key computed on another
    machine is another realisation of the same inflow statistics (docs/validation.md: gains
    differ between two realisations by 0.2-0.5 points at 10-25 deg, far more than a paired
    SE). ``result.json`` carries this digest (``precursor_digest``), so runs on different
    realisations can be told apart, and a stored zero-yaw reference computed on another
    realisation is not paired with a run on this one (``les_solver.reference``). About 0.2 s
    on the D/8 case's 93 MB record."""
    h = hashlib.sha256()
    for tensor in (record.times, record.planes, record.field):
        h.update(tensor.detach().to("cpu").contiguous().view(torch.uint8).numpy().tobytes())
    return h.hexdigest()[:16]


def partial_path(config: CaseConfig, *, dtype: torch.dtype = torch.float64) -> Path:
    """Where a precursor that is being computed keeps its checkpoints."""
    return precursor_path(config, dtype=dtype).with_suffix(".partial")


def save_precursor(record: PrecursorRecord, path: str | Path) -> Path:
    """Write a record atomically (torch file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save(dataclasses.asdict(record), tmp)
    tmp.replace(path)
    return path


def load_precursor(path: str | Path) -> PrecursorRecord:
    """Read a record written by `save_precursor`."""
    data = torch.load(Path(path), map_location="cpu", weights_only=True)
    return PrecursorRecord(**data)


def ensure_precursor(
    config: CaseConfig,
    *,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float64,
    progress: bool = True,
    comm: Any = None,
    status: Callable[[dict[str, Any]], None] | None = None,
) -> PrecursorRecord:
    """The cached precursor of `config` in `dtype`, computed and cached first if there is none.

    With several ranks (`comm`) every rank calls it: rank 0 decides whether the cache holds
    it, all ranks compute it together if not, rank 0 writes it and every rank reads it.
    `status`: see `run_precursor`.
    """
    comm = as_communicator(comm)
    path = precursor_path(config, dtype=dtype)
    if comm.bcast(path.is_file() if comm.rank == 0 else None):
        return load_precursor(path)
    record = run_precursor(
        config, device=device, dtype=dtype, progress=progress, comm=comm, status=status
    )
    if record is not None:
        save_precursor(record, path)
        shutil.rmtree(partial_path(config, dtype=dtype), ignore_errors=True)
    comm.barrier()
    return record if record is not None else load_precursor(path)
