"""The plug-in point for body forces: `FlowState` and the `ForcingTerm` protocol.

Every body force (mean pressure gradient, fringe region, actuator discs) is a callable that
looks at the current physical-space velocity and returns accelerations on the same staggered
grid. `Simulation` sums them into the momentum right-hand side at every Runge-Kutta stage.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

from torch import Tensor

if TYPE_CHECKING:
    from les_solver.grid import Grid


@dataclass
class FlowState:
    """Physical-space velocity on the staggered grid.

    Attributes:
        u: streamwise velocity [m/s] at cell centres, (B, nx, ny, nz).
        v: spanwise velocity [m/s] at cell centres, (B, nx, ny, nz).
        w: vertical velocity [m/s] at the w-faces `grid.zf` (z = k dz, k = 0..nz-1; the wall
            face k = 0 and the top face z = lz, which is not stored, carry w = 0),
            (B, nx, ny, nz).
        grid: the grid the fields live on.
        t: simulated time [s].
    """

    u: Tensor
    v: Tensor
    w: Tensor
    grid: Grid
    t: float


@runtime_checkable
class ForcingTerm(Protocol):
    """A body force evaluated from the flow state.

    Returns `(fx, fy, fz)`, accelerations [m/s^2] in physical space, each (B, nx, ny, nz) or
    broadcastable to it: `fx`, `fy` at the cell centres, `fz` at the w-faces of `state.grid`.
    """

    def __call__(self, state: FlowState, t: float) -> tuple[Tensor, Tensor, Tensor]: ...
