"""Bottom boundary conditions as wall shear stresses at the wall face z = 0."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

import torch
from torch import Tensor

from les_solver.config import PhysicsConfig
from les_solver.grid import Grid


class WallModel(Protocol):
    """Wall stress from the velocity of one cell layer (`sample_index`, 0: the first).

    Returns (tau_xz, tau_yz) [m^2/s^2] at the wall face, each (B, nx, ny): the kinematic
    momentum fluxes through the wall, in the sign convention of the SGS stress (a flow with
    u > 0 loses momentum: tau_xz < 0).
    """

    sample_index: int

    def __call__(self, u1: Tensor, v1: Tensor) -> tuple[Tensor, Tensor]: ...


class LogLawWall:
    """Equilibrium log-law stress from the local velocity at the sampling height z_s.

    tau_iz = -(kappa / ln(z_s / z0))^2 |U_s| u_i,s  with |U_s| the horizontal speed, so that a
    flow on the log law U(z) = u*/kappa ln(z/z0) sees tau = -u*^2 along the flow. z_s is the
    centre of cell `physics.wall_sample_cell` (default 2, z = 2.5 dz; 0 is the first cell,
    z = dz/2); sampling above the first cells, as Kawai & Larsson (2012) propose, reduces the
    log-layer mismatch of coarse LES. The stress acts at the wall face all the same.
    """

    def __init__(self, grid: Grid, physics: PhysicsConfig) -> None:
        self.sample_index = physics.wall_sample_cell
        if self.sample_index >= grid.nz:
            raise ValueError(
                f"physics.wall_sample_cell = {self.sample_index} must be below grid.nz = {grid.nz}"
            )
        z_s = (self.sample_index + 0.5) * grid.dz
        if z_s <= physics.z0:
            raise ValueError(
                f"physics.z0 = {physics.z0} m must be below the wall model's sampling height "
                f"{z_s} m (grid.nz too large for domain.lz?)"
            )
        self.coefficient = (physics.kappa / math.log(z_s / physics.z0)) ** 2

    def __call__(self, u1: Tensor, v1: Tensor) -> tuple[Tensor, Tensor]:
        speed = torch.sqrt(u1 * u1 + v1 * v1)
        factor = -self.coefficient * speed
        return factor * u1, factor * v1


class SlipWall:
    """Free slip: no stress through the wall."""

    sample_index = 0

    def __init__(self, grid: Grid, physics: PhysicsConfig) -> None:
        del grid, physics

    def __call__(self, u1: Tensor, v1: Tensor) -> tuple[Tensor, Tensor]:
        return torch.zeros_like(u1), torch.zeros_like(v1)


WALL_MODELS: dict[str, Callable[[Grid, PhysicsConfig], WallModel]] = {
    "log_law": LogLawWall,
    "slip": SlipWall,
}


def make_wall(grid: Grid, physics: PhysicsConfig) -> WallModel:
    """The wall model named by `physics.bottom`."""
    try:
        factory = WALL_MODELS[physics.bottom]
    except KeyError:
        raise ValueError(
            f"physics.bottom: unknown condition {physics.bottom!r}; known: {sorted(WALL_MODELS)}"
        ) from None
    return factory(grid, physics)
