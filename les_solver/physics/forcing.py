"""The mean pressure gradient that drives the atmospheric boundary layer."""

from __future__ import annotations

import torch
from torch import Tensor

from les_solver.config import PhysicsConfig
from les_solver.physics.base import FlowState


class MeanPressureGradient:
    """A uniform streamwise acceleration -1/rho dp/dx = u*^2 / delta [m/s^2].

    In the statistically steady state it balances the wall stress u*^2 (per unit area) over a
    layer of depth delta, which gives the linear total stress u*^2 (1 - z/delta).
    """

    def __init__(self, physics: PhysicsConfig) -> None:
        self.acceleration = physics.ustar**2 / physics.delta

    def __call__(self, state: FlowState, t: float) -> tuple[Tensor, Tensor, Tensor]:
        g = state.grid
        fx = torch.full((1, 1, 1, 1), self.acceleration, dtype=g.dtype, device=g.device)
        zero = torch.zeros((1, 1, 1, 1), dtype=g.dtype, device=g.device)
        return fx, zero, zero
