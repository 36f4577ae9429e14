"""Taylor-Green vortices at low Reynolds number decay as exp(-2 nu k^2 t)."""

from __future__ import annotations

import math

import pytest
import torch

from les_solver.simulation import Simulation

from .conftest import make_case

NU = 0.5
T_END = 1.0


def decay_error(plane: str, nz: int = 16) -> tuple[float, float]:
    """Relative amplitude error at T_END and the max divergence, for one TGV orientation.

    plane "xy": u = sin x cos y, v = -cos x sin y (all z), an exact Navier-Stokes solution
    whose advection is balanced by pressure. plane "xz": u = sin x cos z, w = -cos x sin z
    between free-slip walls at z = 0 and pi, which tests the vertical operators.
    """
    case = make_case(grid={"nx": 16, "ny": 16, "nz": nz}, physics={"nu": NU})
    sim = Simulation(case)
    g = sim.grid
    x, y = g.x.view(1, -1, 1, 1), g.y.view(1, 1, -1, 1)
    zc, zf = g.zc.view(1, 1, 1, -1), g.zf.view(1, 1, 1, -1)
    if plane == "xy":
        u0 = torch.sin(x) * torch.cos(y) * torch.ones_like(zc)
        v0 = -torch.cos(x) * torch.sin(y) * torch.ones_like(zc)
        w0 = torch.zeros(1, 1, 1, 1, dtype=g.dtype)
    else:
        u0 = torch.sin(x) * torch.cos(zc) * torch.ones_like(y)
        v0 = torch.zeros(1, 1, 1, 1, dtype=g.dtype)
        w0 = -torch.cos(x) * torch.sin(zf) * torch.ones_like(y)
    sim = Simulation(case, initial=(u0, v0, w0))
    sim.run(T_END)
    u = sim.state.u
    amplitude = float((u * u0).sum() / (u0 * u0).sum())
    exact = math.exp(-2.0 * NU * T_END)  # k^2 = 1 in each component
    return abs(amplitude / exact - 1.0), float(sim.divergence().abs().max())


@pytest.mark.validation
def test_taylor_green_in_the_periodic_plane_decays_at_the_analytic_rate():
    error, divergence = decay_error("xy")
    assert error < 1e-6  # spectral in x, y: only the RK3 time error is left
    assert divergence < 1e-12


@pytest.mark.validation
def test_taylor_green_between_slip_walls_converges_at_second_order():
    coarse, div_coarse = decay_error("xz", nz=16)
    fine, _ = decay_error("xz", nz=32)
    assert coarse < 5e-3 and div_coarse < 1e-12
    assert 3.5 < coarse / fine < 4.5  # second order in z
