"""Subgrid-scale models: eddy viscosity at the cell centres, behind a registry."""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import torch
from torch import Tensor

from les_solver.config import PhysicsConfig
from les_solver.grid import Grid


class EddyViscosityModel(Protocol):
    """An SGS model: eddy viscosity [m^2/s] at the centres from the strain-rate magnitude."""

    def __call__(self, strain_magnitude: Tensor) -> Tensor:
        """Args: strain_magnitude |S| = sqrt(2 S_ij S_ij) [1/s], (B, nx, ny, nz)."""
        ...


def filter_width(grid: Grid, factor: float = 1.5) -> float:
    """Filter width Delta [m]: the geometric mean of factor dx, factor dy and dz.

    With the default factor 1.5: the 2/3 rule keeps wavelengths down to 3 dx, so the resolved
    horizontal scale is 1.5 grid spacings; the vertical finite differences resolve down to dz.
    """
    return (factor * grid.dx * factor * grid.dy * grid.dz) ** (1.0 / 3.0)


def mason_thomson_cs(grid: Grid, physics: PhysicsConfig) -> Tensor:
    """Wall-damped Smagorinsky coefficient C_s(z) at the centres, (nz,).

    Mason & Thomson (1992) combine the mixing lengths C_0 Delta and kappa (z + z0):
    1/l^n = 1/(C_0 Delta)^n + 1/(kappa (z + z0))^n, and C_s = l / Delta. (The paper's
    eq. for C_s writes C_0^n where the combination needs C_0^-n; this is the original form.)
    """
    delta = filter_width(grid, physics.filter_factor)
    n = physics.wall_damping_n
    wall_length = physics.kappa * (grid.zc + physics.z0)
    inverse = (physics.cs * delta) ** (-n) + wall_length ** (-n)
    return inverse ** (-1.0 / n) / delta


class Smagorinsky:
    """Smagorinsky eddy viscosity nu_t = (C_s(z) Delta)^2 |S| with optional wall damping.

    Args:
        grid: the grid.
        physics: physics settings (cs, wall_damping_n, kappa, z0, bottom).
    """

    def __init__(self, grid: Grid, physics: PhysicsConfig) -> None:
        delta = filter_width(grid, physics.filter_factor)
        if physics.bottom == "log_law":
            cs = mason_thomson_cs(grid, physics)
        else:
            cs = torch.full((grid.nz_local,), physics.cs, dtype=grid.dtype, device=grid.device)
        self.length_squared = ((cs * delta) ** 2).view(1, 1, 1, -1)  # (1, 1, 1, nz) [m^2]

    def __call__(self, strain_magnitude: Tensor) -> Tensor:
        return self.length_squared * strain_magnitude


SGS_MODELS: dict[str, Callable[[Grid, PhysicsConfig], EddyViscosityModel | None]] = {
    "smagorinsky": Smagorinsky,
    "none": lambda grid, physics: None,
}


def make_sgs(grid: Grid, physics: PhysicsConfig) -> EddyViscosityModel | None:
    """The SGS model named by `physics.sgs` (None for "none")."""
    try:
        factory = SGS_MODELS[physics.sgs]
    except KeyError:
        raise ValueError(
            f"physics.sgs: unknown model {physics.sgs!r}; known: {sorted(SGS_MODELS)}"
        ) from None
    return factory(grid, physics)


__all__ = ["Smagorinsky", "make_sgs", "mason_thomson_cs", "filter_width", "SGS_MODELS"]
