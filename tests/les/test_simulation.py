"""Simulation: bitwise restart, guards, batches, uniform inflow, package isolation."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from les_solver.simulation import Simulation, SimulationError

from .conftest import abl_case, make_case


def fields(sim: Simulation) -> tuple[torch.Tensor, ...]:
    return sim.spectral_state()


@pytest.mark.unit
@pytest.mark.parametrize("inflow", ["periodic", "uniform"])
def test_checkpoint_restart_continues_bitwise_identically(tmp_path, inflow):
    """ABL physics (Smagorinsky, log-law wall, pressure gradient) with and without a fringe."""
    case = abl_case(
        inflow={"kind": inflow, "speed": 8.0},
        physics={"pressure_gradient": True},
        time={"dt": None, "cfl": 0.3},
    )
    reference = Simulation(case, batch=2)
    reference.run(0.0)
    for _ in range(8):
        reference.step()

    first = Simulation(case, batch=2)
    for _ in range(4):
        first.step()
    path = first.checkpoint(tmp_path / "run.pt")
    restarted = Simulation.restart(path)
    assert restarted.steps == 4 and restarted.t == first.t
    for _ in range(4):
        restarted.step()
    assert restarted.t == reference.t and restarted.steps == reference.steps
    for a, b in zip(fields(restarted), fields(reference), strict=True):
        assert torch.equal(a, b)


@pytest.mark.unit
def test_non_finite_velocity_stops_the_run_with_a_clear_error():
    sim = Simulation(make_case())
    sim._uh[0, 1, 1, 1] = float("nan")
    sim._physical = None
    with pytest.raises(SimulationError, match="non-finite velocity at t = 0.000 s, step 0"):
        sim.step()


@pytest.mark.unit
def test_cfl_above_the_limit_stops_the_run():
    case = make_case(inflow={"kind": "uniform", "speed": 50.0}, time={"dt": 0.1, "max_cfl": 1.0})
    with pytest.raises(SimulationError, match=r"CFL number .* exceeds time.max_cfl = 1.0"):
        Simulation(case).step()


@pytest.mark.unit
def test_cfl_mode_sets_the_time_step():
    case = make_case(inflow={"kind": "uniform", "speed": 2.0}, time={"dt": None, "cfl": 0.4})
    sim = Simulation(case)
    sim.step()
    assert sim.cfl == pytest.approx(0.4)
    assert sim.dt == pytest.approx(0.4 / (2.0 / sim.grid.dx))


@pytest.mark.unit
def test_uniform_inflow_stays_uniform_and_run_stops_at_t_end():
    case = make_case(inflow={"kind": "uniform", "speed": 3.0}, physics={"nu": 0.0})
    sim = Simulation(case)
    sim.run(0.1)
    assert sim.steps == 10 and sim.t == pytest.approx(0.1)
    state = sim.state
    assert torch.allclose(state.u, torch.tensor(3.0, dtype=torch.float64), atol=1e-12)
    assert float(state.v.abs().max()) < 1e-12 and float(state.w.abs().max()) < 1e-12


@pytest.mark.unit
def test_batch_members_evolve_independently():
    """B = 2 with different initial fields equals two B = 1 runs (to round-off)."""
    case = abl_case()
    grid = Simulation(case).grid
    from les_solver.simulation import log_law_initial

    a = log_law_initial(grid, case.physics, seed=1)
    b = log_law_initial(grid, case.physics, seed=2)
    both = Simulation(case, batch=2, initial=tuple(torch.cat(p) for p in zip(a, b, strict=True)))
    single = Simulation(case, initial=b)
    for _ in range(3):
        both.step()
        single.step()
    assert torch.allclose(both.state.u[1:], single.state.u, rtol=0, atol=1e-11)
    assert not torch.allclose(both.state.u[:1], single.state.u, atol=1e-3)


@pytest.mark.unit
def test_forcing_terms_are_applied():
    """A constant user forcing accelerates the mean flow at exactly its rate."""

    class Push:
        def __call__(self, state, t):
            one = torch.ones(1, 1, 1, 1, dtype=state.grid.dtype)
            return 0.5 * one, 0.0 * one, 0.0 * one

    zero = torch.zeros(1)
    sim = Simulation(make_case(physics={"nu": 0.0}), [Push()], initial=(zero, zero, zero))
    sim.run(0.2)
    assert float(sim.state.u.mean()) == pytest.approx(0.1, rel=1e-10)


@pytest.mark.unit
def test_les_solver_never_imports_service_or_workers():
    code = (
        "import sys, pkgutil, importlib, les_solver\n"
        "for m in pkgutil.walk_packages(les_solver.__path__, 'les_solver.'):\n"
        "    if m.name.endswith('__main__'): continue\n"
        "    importlib.import_module(m.name)\n"
        "bad = [n for n in sys.modules if n.split('.')[0] in ('service', 'workers')]\n"
        "print(bad); sys.exit(1 if bad else 0)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.unit
def test_restart_restores_stateful_forcings_bitwise(tmp_path):
    """The actuator discs' u_d time filter is part of the checkpoint."""
    from les_solver.physics.turbines import ActuatorDiscs

    case = abl_case(
        inflow={"kind": "uniform", "speed": 8.0},
        turbines=[{"x": 300.0, "y": 250.0, "hub_height": 150.0, "diameter": 126.0}],
    )

    def discs():
        return ActuatorDiscs(case.turbines, Simulation(case).grid)

    reference_discs = discs()
    reference = Simulation(case, [reference_discs])
    for _ in range(6):
        reference.step()
    first_discs = discs()
    first = Simulation(case, [first_discs])
    for _ in range(3):
        first.step()
    path = first.checkpoint(tmp_path / "run.pt")
    restarted_discs = discs()
    restarted = Simulation.restart(path, [restarted_discs])
    for _ in range(3):
        restarted.step()
    assert torch.equal(restarted.spectral_state()[0], reference.spectral_state()[0])
    assert torch.equal(restarted_discs.power, reference_discs.power)
    with pytest.raises(ValueError, match="same forcings"):
        Simulation.restart(path)


@pytest.mark.unit
def test_uniform_and_full_shaped_forcings_give_the_same_flow():
    """Forces uniform in x, y are added to the mean mode without transforms: same result."""
    case = abl_case()

    class Profile:
        def __init__(self, full: bool):
            self.full = full

        def __call__(self, state, t):
            g = state.grid
            fx = 1e-3 * torch.cos(g.zc / g.lz).view(1, 1, 1, -1)
            fy = 2e-4 * torch.ones(1, 1, 1, 1, dtype=g.dtype)
            fz = torch.zeros(1, 1, 1, 1, dtype=g.dtype)
            if self.full:
                shape = state.u.shape
                fx, fy, fz = fx.expand(shape), fy.expand(shape), fz.expand(shape)
            return fx, fy, fz

    runs = [Simulation(case, [Profile(full)]) for full in (False, True)]
    for sim in runs:
        for _ in range(3):
            sim.step()
    a, b = (sim.state for sim in runs)
    assert torch.allclose(a.u, b.u, rtol=0, atol=1e-11)
    assert torch.allclose(a.v, b.v, rtol=0, atol=1e-11)
