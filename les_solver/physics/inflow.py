"""Inflow through a fringe region at the downstream end of the periodic domain.

In the fringe the flow is relaxed toward a target, f = lambda(x) (u_target - u), so that what
leaves the domain's end and re-enters at x = 0 is the wanted inflow. lambda rises smoothly over
the first half of the fringe, stays at its peak and falls smoothly over its last fifth (a
smooth profile keeps the forcing band-limited for the spectral derivatives).
"""

from __future__ import annotations

from typing import Protocol

import torch
from torch import Tensor

from les_solver.config import InflowConfig
from les_solver.grid import Grid
from les_solver.physics.base import FlowState


class InflowTarget(Protocol):
    """Target velocities at time t: (u, v, w), each broadcastable to (B, 1, ny, nz)."""

    def __call__(self, t: float) -> tuple[Tensor, Tensor, Tensor]: ...


def _smooth_step(s: Tensor) -> Tensor:
    """0 for s <= 0, 1 for s >= 1, infinitely smooth in between."""
    s = s.clamp(0.0, 1.0)
    inner = torch.where(
        (s > 0) & (s < 1), 1.0 / s.clamp(min=1e-30) + 1.0 / (s - 1.0).clamp(max=-1e-30), 0.0
    )
    return torch.where(
        s >= 1,
        torch.ones_like(s),
        torch.where(s <= 0, torch.zeros_like(s), 1.0 / (1.0 + torch.exp(inner))),
    )


def fringe_profile(grid: Grid, inflow: InflowConfig) -> Tensor:
    """Relaxation rate lambda(x) [1/s] of the fringe, (nx,)."""
    x = grid.x / grid.lx
    start, end = inflow.fringe_start, inflow.fringe_end
    width = end - start
    rise = _smooth_step((x - start) / (0.5 * width))
    fall = 1.0 - _smooth_step((x - (end - 0.2 * width)) / (0.2 * width))
    return inflow.fringe_rate * rise * fall


class UniformTarget:
    """A uniform laminar inflow (speed, 0, 0) [m/s]."""

    def __init__(self, grid: Grid, speed: float) -> None:
        self.u = torch.full((1, 1, 1, 1), speed, dtype=grid.dtype, device=grid.device)
        self.zero = torch.zeros((1, 1, 1, 1), dtype=grid.dtype, device=grid.device)

    def __call__(self, t: float) -> tuple[Tensor, Tensor, Tensor]:
        return self.u, self.zero, self.zero


class PlaneSequence:
    """Recorded precursor y-z planes, linearly interpolated in time (and repeated past the end).

    Args:
        times: (T,) recording times [s], increasing, relative to the start of the recording.
        planes: (T, 3, ny, nz) velocities u, v (centres) and w (faces) [m/s].
        grid: the turbine-domain grid (its ny, nz must match the planes).
    """

    def __init__(self, times: Tensor, planes: Tensor, grid: Grid) -> None:
        if planes.shape[-2:] != (grid.ny, grid.nz):
            raise ValueError(
                f"precursor planes have (ny, nz) = {tuple(planes.shape[-2:])}, the turbine grid "
                f"needs ({grid.ny}, {grid.nz}); rerun the precursor for this grid"
            )
        self.times = times.to(dtype=torch.float64, device="cpu")
        self.planes = planes.to(dtype=grid.dtype, device=grid.device)
        self.period = float(self.times[-1] - self.times[0]) if len(self.times) > 1 else 0.0

    def __call__(self, t: float) -> tuple[Tensor, Tensor, Tensor]:
        times = self.times
        if self.period > 0 and t > float(times[-1]):
            t = float(times[0]) + (t - float(times[0])) % self.period
        i = int(torch.searchsorted(times, torch.tensor(t, dtype=torch.float64), right=True)) - 1
        i = min(max(i, 0), len(times) - 2) if len(times) > 1 else 0
        if len(times) == 1:
            plane = self.planes[0]
        else:
            weight = (t - float(times[i])) / float(times[i + 1] - times[i])
            weight = min(max(weight, 0.0), 1.0)
            plane = (1.0 - weight) * self.planes[i] + weight * self.planes[i + 1]
        plane = plane.unsqueeze(1)  # (3, 1, ny, nz): broadcast over x
        return plane[0:1], plane[1:2], plane[2:3]


class Fringe:
    """Fringe-region relaxation toward an inflow target, a `ForcingTerm`.

    Args:
        grid: the grid.
        inflow: inflow settings (fringe extent and rate).
        target: the target inflow.
    """

    def __init__(self, grid: Grid, inflow: InflowConfig, target: InflowTarget) -> None:
        self.rate = fringe_profile(grid, inflow).view(1, grid.nx, 1, 1)
        self.target = target

    def __call__(self, state: FlowState, t: float) -> tuple[Tensor, Tensor, Tensor]:
        ut, vt, wt = self.target(t)
        rate = self.rate
        return rate * (ut - state.u), rate * (vt - state.v), rate * (wt - state.w)
