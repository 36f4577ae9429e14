"""LES numerics: operator convergence orders, projected divergence, Taylor-Green decay.

Item 1 of the LES validation (issue 4), as convergence tables over more resolutions than the
CI tests (`tests/les/test_operators.py`, `tests/les/test_taylor_green.py`) use:

* spectral d/dx, d/dy of a smooth periodic function: error versus n (exponential, to round-off);
* the four staggered vertical operators (c2f, f2c, d/dz both ways) on a smooth profile: error
  versus nz and the measured order log2(e(n) / e(2n)) (design order 2);
* the exact projection: max |div u| of a projected random field relative to the divergence
  before the projection (round-off, about 1e-15 in float64);
* Taylor-Green vortices at nu = 0.5 (Re = 2 on the unit wavenumber): amplitude error at
  t = 1 against exp(-2 nu t), in the periodic plane (spectral) and between slip walls
  (second order in z), float64.

    .venv/bin/python bench/les_numerics_validation.py --json bench/out/les_numerics.json
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import add_json_arg, limit_threads, report  # noqa: E402

from les_solver.config import CaseConfig  # noqa: E402
from les_solver.grid import Grid  # noqa: E402
from les_solver.operators import HorizontalSpectral, c2f, ddz_c2f, ddz_f2c, f2c  # noqa: E402
from les_solver.pressure import PressureProjection  # noqa: E402
from les_solver.simulation import Simulation  # noqa: E402

SPECTRAL_N = (8, 12, 16, 24, 32, 48)
VERTICAL_NZ = (8, 16, 32, 64, 128, 256)
TG_NZ = (8, 16, 32)  # dt = 0.01 keeps nu dt / dz^2 <= 0.52 (RK3 diffusive limit)
TG_NU = 0.5
TG_T_END = 1.0
VERTICAL_NAMES = ("c2f", "ddz_c2f", "f2c", "ddz_f2c")


def spectral_error(n: int) -> float:
    """Max error of the spectral d/dx, d/dy of exp(sin x) exp(cos y/2) on an n x n grid."""
    grid = Grid(nx=n, ny=n, nz=2, lx=2 * math.pi, ly=4 * math.pi, lz=1.0)
    sp = HorizontalSpectral(grid)
    x, y = grid.x.view(1, -1, 1, 1), grid.y.view(1, 1, -1, 1)
    f = torch.exp(torch.sin(x)) * torch.exp(torch.cos(0.5 * y)) * torch.ones(1, 1, 1, 2)
    fh = sp.forward(f)
    ex = (sp.inverse(sp.ddx(fh)) - torch.cos(x) * f).abs().max()
    ey = (sp.inverse(sp.ddy(fh)) + 0.5 * torch.sin(0.5 * y) * f).abs().max()
    return float(max(ex, ey))


def vertical_errors(nz: int) -> list[float]:
    """Max errors of c2f, ddz_c2f, f2c, ddz_f2c on cos(z) + z^3/10 in (0, 2), nz cells."""
    grid = Grid(nx=2, ny=2, nz=nz, lx=1.0, ly=1.0, lz=2.0)
    zc, zf, dz = grid.zc, grid.zf, grid.dz

    def f(z: torch.Tensor) -> torch.Tensor:
        return torch.cos(z) + z**3 / 10

    def df(z: torch.Tensor) -> torch.Tensor:
        return -torch.sin(z) + 3 * z**2 / 10

    top = float(f(torch.tensor(2.0, dtype=torch.float64)))
    inner = slice(1, None)  # face 0 is the wall: boundary conditions set it, not c2f
    return [
        float((c2f(f(zc)) - f(zf))[inner].abs().max()),
        float((ddz_c2f(f(zc), dz) - df(zf))[inner].abs().max()),
        float((f2c(f(zf), top=top) - f(zc)).abs().max()),
        float((ddz_f2c(f(zf), dz, top=top) - df(zc)).abs().max()),
    ]


def projection_divergence(nx: int, ny: int, nz: int, seed: int = 0) -> float:
    """max |div u| after the projection over max |div u| before, for a random field."""
    grid = Grid(nx=nx, ny=ny, nz=nz, lx=2142.0, ly=882.0, lz=500.0)
    sp = HorizontalSpectral(grid)
    projection = PressureProjection(grid, sp)
    gen = torch.Generator().manual_seed(seed)
    u, v, w = (torch.randn(1, *grid.shape, generator=gen, dtype=grid.dtype) for _ in range(3))
    w[..., 0] = 0.0
    uh, vh, wh = sp.forward(u), sp.forward(v), sp.forward(w)
    before = float(sp.inverse(projection.divergence(uh, vh, wh)).abs().max())
    after = float(sp.inverse(projection.divergence(*projection.project(uh, vh, wh))).abs().max())
    return after / before


def taylor_green_error(plane: str, nz: int) -> tuple[float, float]:
    """(|A(t)/A_exact - 1| at t = 1, max |div u| at the end) of a Taylor-Green vortex.

    plane "xy": u = sin x cos y, v = -cos x sin y, uniform in z (16 x 16 x nz);
    plane "xz": u = sin x cos z, w = -cos x sin z between slip walls at z = 0 and pi.
    """
    case = CaseConfig.from_dict(
        {
            "domain": {"lx": 2 * math.pi, "ly": 2 * math.pi, "lz": math.pi},
            "grid": {"nx": 16, "ny": 16, "nz": nz},
            "time": {"dt": 0.01},
            "physics": {"nu": TG_NU, "sgs": "none", "bottom": "slip", "pressure_gradient": False},
            "inflow": {"kind": "periodic"},
        }
    )
    grid = Simulation(case).grid
    x, y = grid.x.view(1, -1, 1, 1), grid.y.view(1, 1, -1, 1)
    zc, zf = grid.zc.view(1, 1, 1, -1), grid.zf.view(1, 1, 1, -1)
    zero = torch.zeros(1, 1, 1, 1, dtype=grid.dtype)
    if plane == "xy":
        u0 = torch.sin(x) * torch.cos(y) * torch.ones_like(zc)
        v0, w0 = -torch.cos(x) * torch.sin(y) * torch.ones_like(zc), zero
    else:
        u0 = torch.sin(x) * torch.cos(zc) * torch.ones_like(y)
        v0, w0 = zero, -torch.cos(x) * torch.sin(zf) * torch.ones_like(y)
    sim = Simulation(case, initial=(u0, v0, w0))
    sim.run(TG_T_END)
    amplitude = float((sim.state.u * u0).sum() / (u0 * u0).sum())
    exact = math.exp(-2.0 * TG_NU * TG_T_END)  # k^2 = 1 in each component
    return abs(amplitude / exact - 1.0), float(sim.divergence().abs().max())


def orders(errors: list[float]) -> list[float]:
    """Measured orders log2(e(n) / e(2n)) between successive doublings."""
    return [math.log2(a / b) for a, b in zip(errors[:-1], errors[1:], strict=True)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_json_arg(parser)
    args = parser.parse_args(argv)
    limit_threads(1)
    start = time.perf_counter()
    spectral = [spectral_error(n) for n in SPECTRAL_N]
    vertical = [vertical_errors(n) for n in VERTICAL_NZ]
    vertical_by_op = {name: [row[i] for row in vertical] for i, name in enumerate(VERTICAL_NAMES)}
    vertical_orders = {name: orders(errs) for name, errs in vertical_by_op.items()}
    shapes = [(16, 12, 10), (18, 8, 7), (86, 36, 20), (170, 70, 40)]
    divergence = {f"{nx}x{ny}x{nz}": projection_divergence(nx, ny, nz) for nx, ny, nz in shapes}
    tg_xy, tg_xy_div = taylor_green_error("xy", 8)
    tg_xz = [taylor_green_error("xz", nz) for nz in TG_NZ]
    tg_xz_err = [e for e, _ in tg_xz]
    all_vertical = [o for values in vertical_orders.values() for o in values]
    results = {
        "spectral_n": list(SPECTRAL_N),
        "spectral_max_error": spectral,
        "spectral_target": "exponential convergence to round-off (< 1e-12 at n = 48)",
        "vertical_nz": list(VERTICAL_NZ),
        "vertical_max_error": vertical_by_op,
        "vertical_orders": vertical_orders,
        "vertical_order_min": min(all_vertical),
        "vertical_order_max": max(all_vertical),
        "vertical_order_target": 2.0,
        "projected_divergence_relative": divergence,
        "projected_divergence_max": max(divergence.values()),
        "projected_divergence_target": "round-off (< 1e-12)",
        "taylor_green_xy_error": tg_xy,
        "taylor_green_xy_divergence": tg_xy_div,
        "taylor_green_xz_nz": list(TG_NZ),
        "taylor_green_xz_error": tg_xz_err,
        "taylor_green_xz_orders": orders(tg_xz_err),
        "taylor_green_xz_divergence_max": max(d for _, d in tg_xz),
        "taylor_green_target": "xy: time error only (< 1e-6); xz: second order in z",
        "wall_s": time.perf_counter() - start,
    }
    report(results, args.json, title="LES numerics: operators, projection, Taylor-Green")
    return 0


if __name__ == "__main__":
    sys.exit(main())
