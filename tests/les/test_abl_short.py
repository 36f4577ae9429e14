"""Short-time behaviour of the neutral ABL setup (the full statistics are a bench script)."""

from __future__ import annotations

import math

import pytest
import torch

from les_solver.operators import c2f
from les_solver.physics.sgs import filter_width, mason_thomson_cs
from les_solver.simulation import Simulation, log_law_initial

from .conftest import abl_case

USTAR, DELTA, KAPPA, Z0 = 0.442, 504.0, 0.4, 0.05


@pytest.mark.validation
@pytest.mark.parametrize("sample_cell", [0, 2])
def test_log_law_profile_gives_the_friction_velocity_at_the_wall(sample_cell):
    case = abl_case(physics={"wall_sample_cell": sample_cell})
    grid = Simulation(case).grid
    sim = Simulation(case, initial=log_law_initial(grid, case.physics, seed=0, amplitude=0.0))
    tau_xz, tau_yz = sim.sgs_shear_stress()
    assert torch.allclose(tau_xz[..., 0], torch.tensor(-(USTAR**2), dtype=torch.float64))
    assert float(tau_yz[..., 0].abs().max()) == 0.0


@pytest.mark.validation
def test_mean_momentum_budget_is_exact_pressure_gradient_minus_wall_stress():
    """With forward Euler, d<u>/dt = u*^2/delta + <tau_wall>/lz to round-off: advection, SGS
    stresses and the pressure only move momentum around."""
    case = abl_case(time={"dt": 2.0, "scheme": "euler"})
    sim = Simulation(case)
    for _ in range(3):
        mean_before = float(sim.state.u.mean())
        wall = float(sim.sgs_shear_stress()[0][..., 0].mean())
        sim.step()
        change = float(sim.state.u.mean()) - mean_before
        expected = sim.dt * (USTAR**2 / DELTA + wall / case.domain.lz)
        assert change == pytest.approx(expected, rel=1e-10, abs=1e-14)


@pytest.mark.validation
def test_mason_thomson_damping_limits():
    """C_s -> kappa (z + z0) / Delta at the wall and -> C_0 = 0.14 far from it."""
    grid = Simulation(abl_case(grid={"nx": 16, "ny": 8, "nz": 400})).grid
    cs = mason_thomson_cs(grid, abl_case().physics)
    wall_limit = KAPPA * (grid.zc + Z0) / filter_width(grid)
    assert float(cs[0] / wall_limit[0]) == pytest.approx(1.0, abs=1e-3)
    assert float(cs[-1]) == pytest.approx(0.14, rel=0.01)
    assert torch.all(cs < torch.minimum(wall_limit, torch.tensor(0.14)))
    assert torch.all(torch.diff(cs) > 0)


@pytest.mark.validation
def test_short_abl_run_is_finite_and_its_stress_profile_has_the_right_shape():
    case = abl_case()
    sim = Simulation(case)
    sim.run(400.0)
    state = sim.state
    for field in (state.u, state.v, state.w):
        assert torch.isfinite(field).all()
    assert float(sim.divergence().abs().max()) < 1e-10
    # resolved + modelled shear stress at the faces, in units of u*^2
    u_mean = state.u.mean(dim=(0, 1, 2), keepdim=True)
    resolved = -(c2f(state.u - u_mean) * state.w).mean(dim=(0, 1, 2))
    modelled = -sim.sgs_shear_stress()[0].mean(dim=(0, 1, 2))
    total = (resolved + modelled) / USTAR**2
    assert 0.5 < float(total[0]) < 1.2  # the wall stress is of order u*^2
    assert torch.all(total >= -0.05)  # down-gradient: momentum flows to the wall
    assert torch.all(torch.diff(total) < 0.02)  # decreasing with height
    # the mean profile keeps the log-law shape near the wall
    profile = state.u.mean(dim=(0, 1, 2))
    assert torch.all(torch.diff(profile) > 0)
    expected_90 = USTAR / KAPPA * math.log(90.0 / Z0)
    z90 = int(torch.argmin((sim.grid.zc - 90.0).abs()))
    assert 0.6 * expected_90 < float(profile[z90]) < 1.4 * expected_90
