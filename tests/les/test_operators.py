"""Operators converge at their design order; the projection is exact."""

from __future__ import annotations

import math

import pytest
import torch

from les_solver.grid import Grid
from les_solver.operators import HorizontalSpectral, c2f, ddz_c2f, ddz_f2c, f2c
from les_solver.pressure import PressureProjection


def spectral_error(n: int) -> float:
    """Max error of d/dx and d/dy of exp(sin x) cos(y)^2 style smooth periodic data."""
    grid = Grid(nx=n, ny=n, nz=2, lx=2 * math.pi, ly=4 * math.pi, lz=1.0)
    sp = HorizontalSpectral(grid)
    x = grid.x.view(1, -1, 1, 1)
    y = grid.y.view(1, 1, -1, 1)
    f = torch.exp(torch.sin(x)) * torch.exp(torch.cos(0.5 * y)) * torch.ones(1, 1, 1, 2)
    dfdx = torch.cos(x) * f
    dfdy = -0.5 * torch.sin(0.5 * y) * f
    fh = sp.forward(f)
    ex = (sp.inverse(sp.ddx(fh)) - dfdx).abs().max()
    ey = (sp.inverse(sp.ddy(fh)) - dfdy).abs().max()
    return float(max(ex, ey))


@pytest.mark.validation
def test_spectral_derivatives_converge_exponentially_to_round_off():
    errors = [spectral_error(n) for n in (8, 16, 24, 32, 48)]
    # each refinement gains far more than any fixed power of n would
    assert errors[0] > 1e-2
    assert errors[1] < errors[0] / 50 and errors[2] < errors[1] / 50
    assert errors[-1] < 1e-12


def vertical_errors(nz: int) -> tuple[float, float, float, float]:
    """Max errors of the four staggered operators on f(z) = cos(z) + z^3 / 10 in (0, 2)."""
    grid = Grid(nx=2, ny=2, nz=nz, lx=1.0, ly=1.0, lz=2.0)
    zc, zf, dz = grid.zc, grid.zf, grid.dz

    def f(z):
        return torch.cos(z) + z**3 / 10

    def df(z):
        return -torch.sin(z) + 3 * z**2 / 10

    top = 2.0 * torch.ones(1, dtype=torch.float64)
    inner = slice(1, None)  # face 0 is the wall: set by boundary conditions, not by c2f
    e_c2f = (c2f(f(zc)) - f(zf))[inner].abs().max()
    e_ddz_c2f = (ddz_c2f(f(zc), dz) - df(zf))[inner].abs().max()
    e_f2c = (f2c(f(zf), top=float(f(top))) - f(zc)).abs().max()
    e_ddz_f2c = (ddz_f2c(f(zf), dz, top=float(f(top))) - df(zc)).abs().max()
    return tuple(float(e) for e in (e_c2f, e_ddz_c2f, e_f2c, e_ddz_f2c))


@pytest.mark.validation
def test_vertical_operators_are_second_order():
    sizes = (16, 32, 64, 128)
    errors = torch.tensor([vertical_errors(n) for n in sizes])  # (4 sizes, 4 operators)
    orders = torch.log2(errors[:-1] / errors[1:])  # measured order per refinement
    assert torch.all((orders > 1.9) & (orders < 2.1)), orders


def random_velocity(grid: Grid, batch: int = 2, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    u, v, w = (torch.randn(batch, *grid.shape, generator=gen, dtype=grid.dtype) for _ in range(3))
    w[..., 0] = 0.0
    return u, v, w


@pytest.mark.validation
@pytest.mark.parametrize("shape", [(16, 12, 10), (18, 8, 7)])
def test_projection_divergence_is_round_off(shape):
    nx, ny, nz = shape
    grid = Grid(nx=nx, ny=ny, nz=nz, lx=2000.0, ly=800.0, lz=500.0)
    sp = HorizontalSpectral(grid)
    proj = PressureProjection(grid, sp)
    u, v, w = random_velocity(grid)
    uh, vh, wh = sp.forward(u), sp.forward(v), sp.forward(w)
    scale = float(sp.inverse(proj.divergence(uh, vh, wh)).abs().max())
    puh, pvh, pwh = proj.project(uh, vh, wh)
    div = float(sp.inverse(proj.divergence(puh, pvh, pwh)).abs().max())
    assert div / scale < 1e-12
    # a projection: applying it twice changes nothing, and w stays zero at the wall
    again = proj.project(puh, pvh, pwh)
    assert (
        max(float((a - b).abs().max()) for a, b in zip(again, (puh, pvh, pwh), strict=True)) < 1e-12
    )
    assert float(sp.inverse(pwh)[..., 0].abs().max()) < 1e-14
    # the horizontal mean flow is left alone (no pressure gradient in the mean)
    assert torch.allclose(sp.inverse(puh).mean(dim=(1, 2)), u.mean(dim=(1, 2)), atol=1e-12)


@pytest.mark.unit
def test_dealiasing_mask_keeps_modes_below_a_third():
    grid = Grid(nx=12, ny=12, nz=2, lx=1.0, ly=1.0, lz=1.0)
    sp = HorizontalSpectral(grid)
    kept_x = int(sp.mask[0, :, 0, 0].sum())
    kept_y = int(sp.mask[0, 0, :, 0].sum())
    assert kept_x == 7  # modes -3..3
    assert kept_y == 4  # modes 0..3
