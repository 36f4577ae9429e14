"""LES on one GPU: throughput of eager, torch.compile and CUDA-graph steps; time to solution.

The paper's two-turbine case (``les_solver/examples/two_turbines.yaml``: 170 x 70 x 40 cells at
D/10, two discs, the fringe fed by recorded inflow planes, Smagorinsky + Mason-Thomson, the
log-law wall) in float32 on one device. Every figure is printed beside its target:

* cell-steps per second (cells x batch x steps / s) at batch 1 and 8 (8 yaw sets), targets
  5e7 and 2e8, for each variant of the step, side by side in one run: ``eager``; ``compile``
  (``torch.compile`` of the hottest pure methods, ``--compile-methods``); ``graphs`` (one
  fixed-dt step captured as a CUDA graph and replayed; on the CPU its bookkeeping is
  emulated with eager kernels, so that the CPU test covers it). Each variant's fields after
  ``--compare-steps`` steps are compared with eager's (max relative difference), and its
  speed-up over eager is reported. A variant that fails is reported with its error and the run
  goes on; the JSON file is rewritten after every measurement, so a run cut short keeps what
  it measured.
* time to solution: the precursor's and the turbine run's seconds per step, projected over the
  case's whole length (precursor spin-up + record of the turbine run's length, then the
  turbine run's spin-up + averaging), target 5 minutes; ``--full`` also runs it end to end
  (``ensure_precursor``, then ``les_solver.cli.run_case``) and reports the wall time.

The throughput runs feed the fringe from 50 synthetic recorded planes (as
``bench/les_throughput.py``): the real precursor costs tens of thousands of steps, and the
fringe costs the same whatever the planes hold. Steps are timed in windows of ``--steps``
steps after a warm-up, with CUDA events on a GPU (perf_counter on the CPU), and the medians
of ``--windows`` windows are reported.

    python bench/les_gpu.py --json $OUT/gpu.json          # on a GPU: about 2-5 min
    python bench/les_gpu.py --json $OUT/gpu.json --quick  # fewer windows, no compile
    OMP_NUM_THREADS=1 python bench/les_gpu.py --device cpu --grid 34 14 8 --batches 1 2 \\
        --variants eager graphs --windows 2 --steps 2     # the CPU smoke test (seconds)
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import resource
import signal
import statistics
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402
from _common import add_json_arg, report  # noqa: E402
from torch import Tensor  # noqa: E402

from les_solver.config import CaseConfig, GridConfig  # noqa: E402
from les_solver.physics.inflow import Fringe, InflowTarget, PlaneSequence  # noqa: E402
from les_solver.physics.turbines import ActuatorDiscs  # noqa: E402
from les_solver.precursor import precursor_case  # noqa: E402
from les_solver.simulation import Simulation, grid_from_config  # noqa: E402

CASE = ROOT / "les_solver" / "examples" / "two_turbines.yaml"
TARGET_RATE = {1: 5e7, 8: 2e8}  # cell-steps per second, by batch
TARGET_SOLUTION_S = 300.0  # precursor + turbine run of the paper's case
PLANES = 50  # synthetic recorded inflow planes, one per step (repeated past the end)
YAW_DEG = (0.0, 10.0, 20.0, 30.0, -10.0, -20.0, -30.0, 15.0)  # first turbine's, by batch index
VARIANTS = ("eager", "graphs", "compile")
TITLE = "LES on one device: throughput, variants, time to solution"


# ----------------------------------------------------------------------------- the cases
def load_case(path: Path, grid: list[int] | None, time_scale: float) -> CaseConfig:
    """The case, optionally on another grid (same domain) and with its durations scaled."""
    config = CaseConfig.from_yaml(path)
    if grid is not None:
        config = config.replace(grid=GridConfig(nx=grid[0], ny=grid[1], nz=grid[2]))
    if time_scale != 1.0:
        times, inflow = config.time, config.inflow
        precursor = dataclasses.replace(
            inflow.precursor, spinup=inflow.precursor.spinup * time_scale
        )
        config = config.replace(
            time=dataclasses.replace(
                times, spinup=times.spinup * time_scale, average=times.average * time_scale
            ),
            inflow=dataclasses.replace(inflow, precursor=precursor),
        )
    return config


def yaw_sets(n_turbines: int, batch: int) -> list[list[float]]:
    """``batch`` yaw sets [deg]: the first turbine steered, the others at zero."""
    if batch > len(YAW_DEG):
        raise ValueError(f"batch {batch}: at most {len(YAW_DEG)} yaw sets are defined")
    return [[YAW_DEG[k]] + [0.0] * (n_turbines - 1) for k in range(batch)]


def turbine_run(
    config: CaseConfig, device: torch.device, dtype: torch.dtype, batch: int
) -> Simulation:
    """The turbine domain: discs for ``batch`` yaw sets, the fringe fed by synthetic planes."""
    grid = grid_from_config(config, device=device, dtype=dtype)
    generator = torch.Generator().manual_seed(0)
    shape = (PLANES, 3, grid.ny, grid.nz)
    planes = 8.0 + torch.randn(shape, generator=generator, dtype=torch.float64)
    times = torch.arange(PLANES, dtype=torch.float64) * config.time.dt
    discs = ActuatorDiscs(
        config.turbines,
        grid,
        yaw_deg=yaw_sets(len(config.turbines), batch),
        rho=config.physics.rho,
    )
    uniform = (torch.full((1, 1, 1, 1), 8.0), torch.zeros(1, 1, 1, 1), torch.zeros(1, 1, 1, 1))
    return Simulation(
        config,
        [discs],
        device=device,
        dtype=dtype,
        batch=batch,
        inflow_target=PlaneSequence(times, planes, grid),
        initial=uniform,
    )


def precursor_run(
    config: CaseConfig, device: torch.device, dtype: torch.dtype, batch: int
) -> Simulation:
    """The case's precursor: the periodic ABL channel, from its perturbed log law."""
    return Simulation(precursor_case(config), device=device, dtype=dtype, batch=batch)


RUNS: dict[str, Callable[[CaseConfig, torch.device, torch.dtype, int], Simulation]] = {
    "turbines": turbine_run,
    "precursor": precursor_run,
}


# ----------------------------------------------------------------------------- the variants
class StageInflow:
    """The fringe's target as fixed buffers, one per Runge-Kutta stage, refilled before a step.

    A CUDA graph replays the kernels it captured on the addresses it captured: a target looked
    up on the host time would replay the capture's planes forever. These buffers hold the
    target at the stage times of the step about to run (filled by `fill`, eagerly), and the
    captured step reads them.
    """

    def __init__(self, target: InflowTarget, sim: Simulation) -> None:
        self.target = target
        self.offsets = [c * sim.dt for c in sim.scheme.c]
        self.buffers = [tuple(x.clone() for x in target(sim.t + o)) for o in self.offsets]
        self.calls = 0

    def fill(self, t: float) -> None:
        """Load the target at the stage times ``t + c dt`` of the step starting at ``t``."""
        for buffer, offset in zip(self.buffers, self.offsets, strict=True):
            for static, value in zip(buffer, self.target(t + offset), strict=True):
                static.copy_(value)
        self.calls = 0

    def __call__(self, t: float) -> tuple[Tensor, Tensor, Tensor]:
        buffer = self.buffers[self.calls % len(self.buffers)]  # stages come in order
        self.calls += 1
        return buffer  # type: ignore[return-value]


def _tensors(owners: list[Any]) -> dict[tuple[int, str], Any]:
    """The tensor (and tuple-of-tensor) attributes of the owners, by (owner index, name)."""
    found = {}
    for i, owner in enumerate(owners):
        for name, value in vars(owner).items():
            if isinstance(value, Tensor) or (
                isinstance(value, tuple) and value and all(isinstance(v, Tensor) for v in value)
            ):
                found[(i, name)] = value
    return found


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(x is y for x, y in zip(a, b, strict=True))
    return a is b


class GraphStep:
    """One fixed-dt step captured as a CUDA graph, replayed per step (``emulate``: on the CPU,
    the same bookkeeping around an eager step, with the host state frozen as a graph has it).

    What a step reassigns (the transformed velocity, its physical fields, the running CFL
    maximum, the discs' filter state and outputs) is found by comparing the attributes of the
    simulation and its forcings across an eager step; the captured step copies the new values
    back into the old tensors, so that every replay starts from the previous one's result.
    Host values (t, the step count, the discs' filter time) are what they were at the capture
    in every replay; with a fixed dt nothing in a step depends on them except the inflow,
    which `StageInflow` supplies. The stability check is deferred to the end (``sim.check``).
    """

    WARMUP_STEPS = 3  # eager steps before the capture (cuFFT plans, the allocator, detection)

    def __init__(self, sim: Simulation, *, emulate: bool) -> None:
        if sim.config.time.dt is None:
            raise ValueError("a CUDA graph needs a fixed time.dt (this case sets time.cfl)")
        self.sim = sim
        self.inflow: StageInflow | None = None
        for forcing in sim.forcings:
            if isinstance(forcing, Fringe):
                self.inflow = forcing.target = StageInflow(forcing.target, sim)
        sim.check()
        sim.check_every = 2**62  # no read-back inside the captured step
        self.owners = [sim, *sim.forcings]
        cuda = not emulate
        side = torch.cuda.Stream() if cuda else None
        if side is not None:
            side.wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(side) if side is not None else contextlib.nullcontext():
            for _ in range(self.WARMUP_STEPS - 1):
                self._eager_step()
            before = _tensors(self.owners)
            self._eager_step()
        after = _tensors(self.owners)
        self.carried = [
            (self.owners[i], name, value)
            for (i, name), value in after.items()
            if not _same(value, before.get((i, name)))
        ]
        # what a replay sees: the host values and the tensor objects at the capture
        self.frozen = {
            (owner, name): value
            for owner in self.owners
            for name, value in vars(owner).items()
            if type(value) in (int, float, bool)
        }
        self.frozen.update({(self.owners[i], name): v for (i, name), v in after.items()})
        self.graph = None
        if cuda:
            assert side is not None
            torch.cuda.current_stream().wait_stream(side)
            if self.inflow is not None:
                self.inflow.fill(sim.t)
            self.graph = torch.cuda.CUDAGraph()
            with torch.cuda.graph(self.graph):
                self._body()
            self._freeze()  # the capture ran the Python, not the kernels

    def _eager_step(self) -> None:
        if self.inflow is not None:
            self.inflow.fill(self.sim.t)
        self.sim.step()

    def _body(self) -> None:
        self.sim.step()
        for owner, name, static in self.carried:
            new = getattr(owner, name)
            pairs = zip(static, new, strict=True) if isinstance(static, tuple) else [(static, new)]
            for old, value in pairs:
                old.copy_(value)
            setattr(owner, name, static)

    def _freeze(self) -> None:
        """Put back the host values and tensor objects of the capture: a replay cannot see
        anything else (emulated, a tensor that a step reassigns without it being carried is
        stale, as it would be in a graph)."""
        for (owner, name), value in self.frozen.items():
            setattr(owner, name, value)

    def __call__(self) -> None:
        sim = self.sim
        t, steps = sim.t, sim.steps
        if self.inflow is not None:
            self.inflow.fill(t)
        if self.graph is not None:
            self.graph.replay()
        else:
            self._freeze()
            self._body()
        sim.t, sim.steps = t + sim.config.time.dt, steps + 1


def _resolve(sim: Simulation, dotted: str) -> tuple[Any, str]:
    """(owner, attribute) of a method named from the simulation, e.g. ``projection.project``."""
    *path, name = dotted.split(".")
    owner: Any = sim
    for part in path:
        owner = getattr(owner, part)
    if not callable(getattr(owner, name, None)):
        raise ValueError(f"--compile-methods: {dotted!r} is not a method of the simulation")
    return owner, name


@contextlib.contextmanager
def kept_eager(names: list[str]) -> Iterator[None]:
    """Functions that torch.compile must not trace, as the solver's modules call them.

    The vertical stencils write through ``out=`` views of ``empty_like``; traced, AOTAutograd
    fails to regenerate those aliased outputs at batch > 1 (torch 2.13: "Dimension out of
    range" in gen_alias_from_base), so by default they stay eager (graph breaks around them).
    """
    import les_solver.pressure
    import les_solver.simulation

    saved = []
    for module in (les_solver.simulation, les_solver.pressure):
        for name in names:
            if hasattr(module, name):
                saved.append((module, name, getattr(module, name)))
                setattr(module, name, torch.compiler.disable(getattr(module, name)))
    try:
        yield
    finally:
        for module, name, function in saved:
            setattr(module, name, function)


def prepare(variant: str, sim: Simulation, args: argparse.Namespace) -> Callable[[], None]:
    """The step function of a variant on ``sim`` (compiled lazily: at its first call)."""
    if variant == "eager":
        return sim.step
    if variant == "compile":
        torch._dynamo.reset()  # each run compiles afresh: no recompile limit carried over
        for dotted in args.compile_methods:
            owner, name = _resolve(sim, dotted)
            setattr(owner, name, torch.compile(getattr(owner, name), dynamic=False))
        return sim.step
    if variant == "graphs":
        return GraphStep(sim, emulate=sim.grid.device.type != "cuda")
    raise ValueError(f"unknown variant {variant!r}; known: {', '.join(VARIANTS)}")


# ----------------------------------------------------------------------------- measuring
def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_window(step: Callable[[], None], steps: int, device: torch.device) -> float:
    """Seconds that ``steps`` steps take: CUDA events on a GPU, perf_counter on the CPU."""
    if device.type == "cuda":
        start = torch.cuda.Event(enable_timing=True)
        end = torch.cuda.Event(enable_timing=True)
        start.record()
        for _ in range(steps):
            step()
        end.record()
        end.synchronize()
        return start.elapsed_time(end) / 1e3
    begin = time.perf_counter()
    for _ in range(steps):
        step()
    return time.perf_counter() - begin


@contextlib.contextmanager
def time_limit(seconds: float) -> Iterator[None]:
    """Raise TimeoutError in the block after ``seconds`` (a compile that would not end)."""

    def expire(signum: int, frame: Any) -> None:
        raise TimeoutError(f"gave up after {seconds:.0f} s (--variant-timeout)")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def relative_difference(ours: tuple[Tensor, ...], reference: tuple[Tensor, ...]) -> float:
    """max |ours - reference| / max |reference| over the velocity components."""
    return max(
        float((a - b).abs().max()) / float(b.abs().max())
        for a, b in zip(ours, reference, strict=True)
    )


def measure(
    run: str,
    batch: int,
    variant: str,
    config: CaseConfig,
    args: argparse.Namespace,
    reference: tuple[Tensor, ...] | None,
) -> tuple[dict[str, Any], tuple[Tensor, ...]]:
    """Time one variant of one run; its fields after warm-up + compare steps come back too.

    Every variant starts from the same state after ``--warmup`` eager steps; its first step
    (compilation, capture) is timed on its own, then it runs to step ``warmup + compare_steps``
    where its fields are compared with eager's, then the timed windows.
    """
    device, dtype = args.device, args.dtype
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    sim = RUNS[run](config, device, dtype, batch)
    for _ in range(args.warmup):
        sim.step()
    sim.check()
    synchronize(device)
    start = time.perf_counter()
    step = prepare(variant, sim, args)
    step()
    synchronize(device)
    first = time.perf_counter() - start
    while sim.steps < args.warmup + args.compare_steps:
        step()
    sim.check()
    fields = tuple(f.clone() for f in (sim.state.u, sim.state.v, sim.state.w))
    windows = [time_window(step, args.steps, device) for _ in range(args.windows)]
    sim.check()  # a non-finite or unstable field fails the variant
    seconds = statistics.median(windows) / args.steps
    rate = sim.grid.cells * batch / seconds
    target = TARGET_RATE.get(batch) if run == "turbines" else None
    result = {
        "s_per_step": seconds,
        "cell_steps_per_s": rate,
        "target_cell_steps_per_s": target,
        "meets_target": None if target is None else rate >= target,
        "first_step_s": first,
        "rel_diff_vs_eager": None if reference is None else relative_difference(fields, reference),
        "compare_after_steps": args.compare_steps,
        "windows_s": windows,
        "steps_per_window": args.steps,
        "peak_memory_mb": torch.cuda.max_memory_allocated(device) / 2**20
        if device.type == "cuda"
        else None,
        "cfl": sim.cfl,
        "error": None,
    }
    if isinstance(step, GraphStep):
        result["carried"] = [name for _, name, _ in step.carried]
    return result, fields


def device_info(device: torch.device) -> dict[str, Any]:
    info: dict[str, Any] = {
        "device": str(device),
        "torch": torch.__version__,
        "cuda": torch.version.cuda,
        "threads": torch.get_num_threads(),
    }
    if device.type == "cuda":
        info["name"] = torch.cuda.get_device_name(device)
        info["memory_gb"] = torch.cuda.get_device_properties(device).total_memory / 2**30
    else:
        import platform

        info["name"] = platform.processor() or platform.machine()
    return info


def case_lengths(config: CaseConfig) -> dict[str, int]:
    """Steps of the precursor (spin-up + record) and of the turbine run (spin-up + average)."""
    dt, times = config.time.dt, config.time
    run = times.spinup + times.average
    return {
        "precursor_steps": math.ceil((config.inflow.precursor.spinup + run) / dt - 1e-9),
        "turbine_steps": math.ceil(run / dt - 1e-9),
    }


def project(results: dict[str, Any], config: CaseConfig) -> dict[str, Any]:
    """Projected time to solution, per variant that measured both the precursor and the run
    at batch 1 (its first step, i.e. compilation or capture, counted once per part)."""
    lengths = case_lengths(config)
    precursor, turbines = results.get("precursor_b1", {}), results.get("turbines_b1", {})
    out: dict[str, Any] = {**lengths, "target_s": TARGET_SOLUTION_S, "variants": {}}
    for variant in VARIANTS:
        p, t = precursor.get(variant, {}), turbines.get(variant, {})
        if p.get("s_per_step") is None or t.get("s_per_step") is None:
            continue
        total = (
            lengths["precursor_steps"] * p["s_per_step"]
            + lengths["turbine_steps"] * t["s_per_step"]
            + (p["first_step_s"] + t["first_step_s"] if variant != "eager" else 0.0)
        )
        out["variants"][variant] = {
            "precursor_s_per_step": p["s_per_step"],
            "turbine_s_per_step": t["s_per_step"],
            "projected_s": total,
            "meets_target": total <= TARGET_SOLUTION_S,
        }
    return out


def full_run(config: CaseConfig, args: argparse.Namespace) -> dict[str, Any]:
    """The case end to end: precursor (computed into a fresh cache), then `run_case`."""
    from les_solver.cli import run_case
    from les_solver.precursor import ensure_precursor

    out = args.out or Path(tempfile.mkdtemp(prefix="les_gpu_"))
    inflow = config.inflow
    cache = dataclasses.replace(inflow.precursor, cache_dir=str(out / "precursors"))
    config = config.replace(inflow=dataclasses.replace(inflow, precursor=cache))
    synchronize(args.device)
    start = time.perf_counter()
    ensure_precursor(config, device=args.device, dtype=args.dtype)
    synchronize(args.device)
    precursor_s = time.perf_counter() - start
    result = run_case(
        config,
        [[0.0] * len(config.turbines)],
        out / "run",
        device=str(args.device),
        dtype=args.dtype,
        case_name=CASE.name,
    )
    synchronize(args.device)
    total = time.perf_counter() - start
    return {
        "precursor_wall_s": precursor_s,
        "turbine_run_wall_s": total - precursor_s,
        "total_wall_s": total,
        "target_s": TARGET_SOLUTION_S,
        "meets_target": total <= TARGET_SOLUTION_S,
        "steps": result["steps"],
        "farm_power_w": result["farm_power"],
        "out": str(out),
    }


# ----------------------------------------------------------------------------- output
def _write(path: Path | None, results: dict[str, Any]) -> None:
    """Rewrite the JSON file with what is measured so far (a run cut short keeps it)."""
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"title": TITLE, "results": results}, indent=2) + "\n")


def _line(run: str, batch: int, variant: str, r: dict[str, Any]) -> str:
    head = f"{run:9s} B={batch:<2d} {variant:8s}"
    if r.get("error"):
        return f"{head} FAILED: {r['error']}"
    target = r["target_cell_steps_per_s"]
    verdict = (
        f"target {target:.1e}: {'PASS' if r['meets_target'] else 'FAIL'} "
        f"({r['cell_steps_per_s'] / target:.2f} x)"
        if target
        else "no target"
    )
    diff = r["rel_diff_vs_eager"]
    memory = r["peak_memory_mb"]
    return (
        f"{head} {1e3 * r['s_per_step']:9.3f} ms/step  {r['cell_steps_per_s']:.3e} cell-steps/s "
        f"[{verdict}]  x eager {r.get('speedup_vs_eager') or float('nan'):.2f}  "
        f"rel.diff {'-' if diff is None else f'{diff:.1e}'}  first step {r['first_step_s']:.2f} s"
        + ("" if memory is None else f"  peak {memory:.0f} MiB")
    )


# ----------------------------------------------------------------------------- main
def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", type=Path, default=CASE)
    parser.add_argument(
        "--device", default=None, help="cuda[:k] or cpu (default: cuda when available)"
    )
    parser.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    parser.add_argument(
        "--grid", type=int, nargs=3, metavar=("NX", "NY", "NZ"), help="another grid (tests)"
    )
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 8])
    parser.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS))
    parser.add_argument("--compile-methods", nargs="+", default=["_eddy_viscosity"])
    parser.add_argument(
        "--compile-keep-eager",
        nargs="*",
        default=["c2f", "f2c", "ddz_c2f", "ddz_f2c"],
        help="solver functions torch.compile leaves eager (see kept_eager)",
    )
    parser.add_argument("--warmup", type=int, default=3, help="eager steps before a variant")
    parser.add_argument("--compare-steps", type=int, default=10, help="steps before comparing")
    parser.add_argument("--steps", type=int, default=20, help="steps per timed window")
    parser.add_argument("--windows", type=int, default=5, help="timed windows (median)")
    parser.add_argument("--variant-timeout", type=float, default=240.0, help="[s] per variant")
    parser.add_argument(
        "--budget", type=float, default=360.0, help="[s] for all measurements (cuts the last)"
    )
    parser.add_argument("--quick", action="store_true", help="3 windows of 10 steps, no compile")
    parser.add_argument("--full", action="store_true", help="also run the case end to end")
    parser.add_argument(
        "--time-scale", type=float, default=1.0, help="scale the case's durations (tests)"
    )
    parser.add_argument("--out", type=Path, default=None, help="directory of the --full run")
    add_json_arg(parser)
    args = parser.parse_args(argv)
    if args.quick:
        args.windows, args.steps = 3, 10
        args.variants = [v for v in args.variants if v != "compile"]
    if args.compare_steps <= GraphStep.WARMUP_STEPS:
        parser.error(f"--compare-steps must exceed {GraphStep.WARMUP_STEPS} (the graph warm-up)")
    if min(args.steps, args.windows, args.warmup) < 1:
        parser.error("--steps, --windows and --warmup must be >= 1")
    if args.device is None:
        args.device = "cuda" if torch.cuda.is_available() else "cpu"
    args.device = torch.device(args.device)
    args.dtype = getattr(torch, args.dtype)
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.device.type == "cpu":
        torch.set_num_threads(1)
    started = time.perf_counter()
    config = load_case(args.case, args.grid, args.time_scale)
    g = config.grid
    cells = g.nx * g.ny * g.nz
    info = device_info(args.device)
    print(
        f"device {info['name']} ({info['device']}), torch {info['torch']}, CUDA {info['cuda']}; "
        f"{args.case.name} {g.nx} x {g.ny} x {g.nz} = {cells} cells, {args.dtype}, "
        f"dt {config.time.dt} s; {args.windows} windows x {args.steps} steps"
        + (f"; the case's durations scaled by {args.time_scale:g}" if args.time_scale != 1 else "")
    )
    results: dict[str, Any] = {
        "device": info,
        "case": {"file": args.case.name, "grid": [g.nx, g.ny, g.nz], "cells": cells},
        "dtype": str(args.dtype).removeprefix("torch."),
        "dt": config.time.dt,
        "time_scale": args.time_scale,
        "targets": {"cell_steps_per_s": TARGET_RATE, "time_to_solution_s": TARGET_SOLUTION_S},
        "variants": args.variants,
        "compile_methods": args.compile_methods,
        "compile_keep_eager": args.compile_keep_eager,
        "complete": False,
    }
    plan = [("turbines", b) for b in args.batches] + [("precursor", 1)]
    # compile last: it is the slow and risky one (minutes of compilation, possible hangs)
    order = [v for v in args.variants if v != "compile"] + [
        v for v in args.variants if v == "compile"
    ]
    references: dict[str, tuple[Tensor, ...]] = {}
    peaks: list[float] = []
    for variant in order:
        for run, batch in plan:
            key = f"{run}_b{batch}"
            entry = results.setdefault(key, {})
            remaining = args.budget - (time.perf_counter() - started)
            if remaining <= 0:
                entry[variant] = {"error": f"skipped: past the --budget of {args.budget:.0f} s"}
                print(_line(run, batch, variant, entry[variant]))
                continue
            try:
                keep_eager = args.compile_keep_eager if variant == "compile" else []
                with time_limit(min(args.variant_timeout, remaining)), kept_eager(keep_eager):
                    result, fields = measure(run, batch, variant, config, args, references.get(key))
                if variant == "eager":
                    references[key] = fields
            except Exception as exc:  # one variant's failure must not end the run
                result = {"error": f"{type(exc).__name__}: {exc}"}
                traceback.print_exc(limit=4)
            eager = (result if variant == "eager" else entry.get("eager", {})).get("s_per_step")
            if result.get("s_per_step") and eager:
                result["speedup_vs_eager"] = eager / result["s_per_step"]
            entry[variant] = result
            peaks.append(result.get("peak_memory_mb") or 0.0)
            print(_line(run, batch, variant, result), flush=True)
            if args.device.type == "cuda":
                torch.cuda.empty_cache()
            results["time_to_solution"] = project(results, config)
            _write(args.json, results)
    solution = results["time_to_solution"]
    print(
        f"time to solution ({solution['precursor_steps']} precursor + "
        f"{solution['turbine_steps']} turbine steps at dt {config.time.dt} s, "
        f"target {TARGET_SOLUTION_S:.0f} s):"
    )
    for variant, p in solution["variants"].items():
        print(
            f"  {variant:8s} precursor {1e3 * p['precursor_s_per_step']:.3f} ms/step, turbine "
            f"run {1e3 * p['turbine_s_per_step']:.3f} ms/step -> {p['projected_s']:.0f} s "
            f"({'PASS' if p['meets_target'] else 'FAIL'})"
        )
    if args.full:
        try:
            results["full"] = full_run(config, args)
            f = results["full"]
            print(
                f"full run: precursor {f['precursor_wall_s']:.1f} s + turbine run "
                f"{f['turbine_run_wall_s']:.1f} s = {f['total_wall_s']:.1f} s "
                f"(target {TARGET_SOLUTION_S:.0f} s: {'PASS' if f['meets_target'] else 'FAIL'})"
            )
        except Exception as exc:
            results["full"] = {"error": f"{type(exc).__name__}: {exc}"}
            traceback.print_exc(limit=4)
    if args.device.type == "cuda":
        results["peak_memory_mb"] = max(peaks, default=0.0)
    results["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    results["elapsed_s"] = time.perf_counter() - started
    results["complete"] = True
    print(f"peak GPU memory: {results.get('peak_memory_mb', 'n/a')} MiB; ", end="")
    print(f"elapsed {results['elapsed_s']:.1f} s")
    report(results, args.json, title=TITLE)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
