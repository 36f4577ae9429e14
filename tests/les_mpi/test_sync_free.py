"""GPU readiness on the CPU: the step loop reads nothing back to the host, spreading is exact.

No GPU here, so `torch.cuda.set_sync_debug_mode` is not available: instead every Python-level
way a tensor's value reaches the host (item, bool, float, int, index, tolist, cpu, numpy,
nonzero, boolean-mask indexing) is counted while the loop runs. On CUDA each of those waits
for the device.
"""

from __future__ import annotations

import contextlib
from collections import Counter
from collections.abc import Iterator

import pytest
import torch

from les_solver.config import CaseConfig
from les_solver.diagnostics import HubSliceAverage, TurbineRecorder
from les_solver.physics.inflow import PlaneSequence
from les_solver.physics.turbines import ActuatorDiscs
from les_solver.precursor import PlaneRecorder
from les_solver.simulation import Simulation, SimulationError, grid_from_config

pytestmark = pytest.mark.unit

READS = ("item", "__bool__", "__float__", "__int__", "__index__", "tolist", "cpu", "numpy")


@contextlib.contextmanager
def host_reads() -> Iterator[Counter]:
    """Count the tensor reads to the host inside the block, by kind."""
    counts: Counter = Counter()
    saved = {name: getattr(torch.Tensor, name) for name in (*READS, "nonzero", "__getitem__")}

    def counting(name):
        original = saved[name]

        def wrapper(self, *args, **kwargs):
            counts[name] += 1
            return original(self, *args, **kwargs)

        return wrapper

    def getitem(self, index):
        parts = index if isinstance(index, tuple) else (index,)
        if any(isinstance(p, torch.Tensor) and p.dtype == torch.bool for p in parts):
            counts["boolean mask"] += 1
        return saved["__getitem__"](self, index)

    try:
        for name in (*READS, "nonzero"):
            setattr(torch.Tensor, name, counting(name))
        torch.Tensor.__getitem__ = getitem
        yield counts
    finally:
        for name, method in saved.items():
            setattr(torch.Tensor, name, method)


def discs_case(**time) -> CaseConfig:
    """An ABL with two discs and a recorded (synthetic) inflow, as a turbine run has."""
    return CaseConfig.from_dict(
        {
            "domain": {"lx": 1008.0, "ly": 504.0, "lz": 504.0},
            "grid": {"nx": 16, "ny": 8, "nz": 8},
            "time": {"dt": 2.0, **time} if "cfl" not in time else time,
            "inflow": {"kind": "precursor"},
            "turbines": [
                {"x": 252.0, "y": 252.0, "hub_height": 126.0, "diameter": 126.0},
                {"x": 630.0, "y": 252.0, "hub_height": 126.0, "diameter": 126.0},
            ],
        }
    )


def turbine_run(config: CaseConfig, **options):
    """A Simulation with discs and a recorded inflow, and the CLI's recorders."""
    grid = grid_from_config(config)
    generator = torch.Generator().manual_seed(0)
    planes = 8.0 + torch.randn(6, 3, grid.ny, grid.nz, generator=generator, dtype=torch.float64)
    target = PlaneSequence(torch.arange(6.0) * 4.0, planes, grid)
    discs = ActuatorDiscs(config.turbines, grid, yaw_deg=[[20.0, 0.0], [0.0, 0.0]])
    sim = Simulation(config, [discs], batch=2, inflow_target=target, **options)
    return sim, discs, TurbineRecorder(t_start=0.0), HubSliceAverage(grid, 126.0)


def test_fixed_step_loop_with_discs_inflow_and_recorders_reads_nothing_back():
    sim, discs, recorder, hub = turbine_run(discs_case(), check_every=1000)
    sim.step()  # step 0 is checked (one read), and the first call allocates
    planes = PlaneRecorder(sim.state.u[0, 0:1].expand(3, -1, -1), capacity=2)
    with host_reads() as counts:
        for _ in range(5):
            sim.step()
            recorder.record(sim.t, discs.power, discs.thrust, discs.disc_velocity)
            state = sim.state
            hub.add(state.u, state.v, state.w)
            planes.record(sim.t, state.u, state.v, state.w)  # grows past its capacity once
    assert dict(counts) == {}
    assert planes.count == 6 and recorder.count == 5


def test_the_counter_sees_reads_the_checks_and_an_adaptive_step_make():
    sim, *_ = turbine_run(discs_case(), check_every=2)
    sim.step()
    with host_reads() as counts:
        for _ in range(4):  # steps 1..4: checks at steps 2 and 4
            sim.step()
    assert counts["__float__"] == 2
    sim, *_ = turbine_run(discs_case(cfl=0.3))
    sim.step()
    with host_reads() as counts:
        for _ in range(3):  # the step follows the velocity: read every step
            sim.step()
    assert counts["__float__"] == 3


def test_a_deferred_check_still_stops_a_diverged_run():
    sim, *_ = turbine_run(discs_case(), check_every=3)
    sim.step()
    sim.step()  # steps 0 (checked) and 1
    sim._uh[0, 1, 1, 1] = float("nan")
    sim._physical = None
    sim.step()  # step 2: NaN recorded, not yet checked
    with pytest.raises(SimulationError, match=r"non-finite velocity at t = 6.000 s, step 3 "):
        sim.step()  # step 3: the check sees the NaN carried by the running maximum


def test_box_by_box_spreading_equals_an_accumulating_scatter():
    # boxes that overlap (D/2 cells, two discs 4 cells apart) and wrap around in x and y
    config = CaseConfig.from_yaml(
        "domain: {lx: 1512.0, ly: 504.0, lz: 504.0}\n"
        "grid: {nx: 24, ny: 8, nz: 8}\n"
        "time: {dt: 2.0}\n"
        "turbines: [{x: 63.0, y: 441.0, hub_height: 252.0}, {x: 315.0, y: 441.0, hub_height: 252.0}]\n"
    )
    grid = grid_from_config(config)
    discs = ActuatorDiscs(config.turbines, grid, yaw_deg=[[20.0, -10.0], [0.0, 5.0]])
    generator = torch.Generator().manual_seed(1)
    values = torch.randn(discs.kernel.shape, generator=generator, dtype=torch.float64)
    ours = discs._spread(grid.zeros(2), values)
    reference = grid.zeros(2)
    b = torch.arange(2)[:, None, None, None, None]
    index = (b, discs._ix[None], discs._iy[None], discs._iz[None])
    reference.index_put_(index, values * discs._z_local[None, :, None, None, :], accumulate=True)
    assert float((ours - reference).abs().max()) < 1e-14 * float(reference.abs().max())
    assert float(reference.abs().max()) > 0
    again = discs._spread(grid.zeros(2), values)
    assert torch.equal(ours, again)
