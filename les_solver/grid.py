"""The computational grid: periodic in x and y, staggered and bounded in z.

Layout (x streamwise, y spanwise, z vertical):

* x, y: `nx`, `ny` equispaced points, periodic, `x = i dx`, `y = j dy`.
* z: `nz` cells of height `dz = lz / nz` between the wall (z = 0) and the top (z = lz).
  `u`, `v` and the pressure live at the cell centres `zc = (k + 1/2) dz`; `w` lives at the
  faces `zf = k dz` for k = 0..nz-1. The wall face k = 0 and the top face z = lz (not stored)
  are impermeable, so w = 0 there. Every field therefore has the same shape (B, nx, ny, nz).

Ranks (`les_solver.parallel`): the grid carries the communicator of the ranks that share it,
and each rank's `Grid` describes its own z-slab, cells [k_start, k_stop): `nx`, `ny`, `nz`
and the lengths stay global, `shape`, `zc` and `zf` are the slab's. One rank owns everything.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from les_solver.parallel import SERIAL, as_communicator


@dataclass(frozen=True, kw_only=True)
class Grid:
    """A periodic-periodic-staggered grid.

    Args:
        nx, ny, nz: number of points in x and y, cells in z.
        lx, ly, lz: domain lengths [m].
        device: torch device of the coordinate tensors (and of every field on this grid).
        dtype: floating dtype of the coordinates and fields.
        comm: the ranks that share the grid, one z-slab each (an mpi4py communicator or a
            `les_solver.parallel` communicator); None: one rank.

    Raises:
        ValueError: also when the ranks cannot share nz cells (too few cells per rank).
    """

    nx: int
    ny: int
    nz: int
    lx: float
    ly: float
    lz: float
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    dtype: torch.dtype = torch.float64
    comm: Any = SERIAL

    def __post_init__(self) -> None:
        for name in ("nx", "ny", "nz"):
            n = getattr(self, name)
            if not isinstance(n, int) or n < 2:
                raise ValueError(f"Grid.{name} must be an integer >= 2, got {n!r}")
        for name in ("lx", "ly", "lz"):
            length = getattr(self, name)
            if not length > 0:
                raise ValueError(f"Grid.{name} must be a positive length [m], got {length!r}")
        object.__setattr__(self, "device", torch.device(self.device))
        if not self.dtype.is_floating_point:
            raise ValueError(f"Grid.dtype must be a floating dtype, got {self.dtype}")
        object.__setattr__(self, "comm", as_communicator(self.comm))
        start, stop = self.comm.slab(self.nz)
        object.__setattr__(self, "k_start", start)
        object.__setattr__(self, "k_stop", stop)

    k_start: int = field(init=False, default=0)
    """First z cell of this rank's slab."""
    k_stop: int = field(init=False, default=0)
    """One past the last z cell of this rank's slab."""

    @property
    def nz_local(self) -> int:
        """Number of z cells in this rank's slab."""
        return self.k_stop - self.k_start

    @property
    def is_bottom(self) -> bool:
        """Whether this slab holds the wall (z = 0)."""
        return self.k_start == 0

    @property
    def is_top(self) -> bool:
        """Whether this slab reaches the top (z = lz)."""
        return self.k_stop == self.nz

    @property
    def dx(self) -> float:
        """Streamwise spacing [m]."""
        return self.lx / self.nx

    @property
    def dy(self) -> float:
        """Spanwise spacing [m]."""
        return self.ly / self.ny

    @property
    def dz(self) -> float:
        """Vertical cell height [m]."""
        return self.lz / self.nz

    @property
    def shape(self) -> tuple[int, int, int]:
        """(nx, ny, nz_local): the shape of this rank's field without its batch dimension."""
        return (self.nx, self.ny, self.nz_local)

    @property
    def global_shape(self) -> tuple[int, int, int]:
        """(nx, ny, nz): the shape of the whole field."""
        return (self.nx, self.ny, self.nz)

    @property
    def cells(self) -> int:
        """Number of cells nx * ny * nz of the whole grid."""
        return self.nx * self.ny * self.nz

    @property
    def cell_volume(self) -> float:
        """Volume of one cell dx * dy * dz [m^3]."""
        return self.dx * self.dy * self.dz

    def _coords(self, n: int, spacing: float, offset: float, start: int = 0) -> Tensor:
        index = torch.arange(start, start + n, device=self.device, dtype=self.dtype)
        return (index + offset) * spacing

    @property
    def x(self) -> Tensor:
        """Streamwise coordinates [m], (nx,)."""
        return self._coords(self.nx, self.dx, 0.0)

    @property
    def y(self) -> Tensor:
        """Spanwise coordinates [m], (ny,)."""
        return self._coords(self.ny, self.dy, 0.0)

    @property
    def zc(self) -> Tensor:
        """Cell-centre heights [m] of u, v, p in this slab, (nz_local,)."""
        return self._coords(self.nz_local, self.dz, 0.5, self.k_start)

    @property
    def zf(self) -> Tensor:
        """Face heights [m] of w in this slab, (nz_local,): z = k dz, k = k_start..k_stop-1
        (the top face lz is implicit)."""
        return self._coords(self.nz_local, self.dz, 0.0, self.k_start)

    def local_z(self, field: Tensor) -> Tensor:
        """This slab's part of a global field (..., nz); a field uniform in z passes as is."""
        if field.shape[-1] not in (1, self.nz):
            raise ValueError(
                f"expected a field of the whole grid (last axis nz = {self.nz}) or uniform in z "
                f"(1), got last axis {field.shape[-1]}"
            )
        if field.shape[-1] == 1 or self.nz_local == self.nz:
            return field
        return field[..., self.k_start : self.k_stop]

    def zeros(self, batch: int = 1) -> Tensor:
        """A zero field (batch, nx, ny, nz_local) on this grid's device and dtype."""
        return torch.zeros((batch, *self.shape), device=self.device, dtype=self.dtype)

    def to(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> Grid:
        """The same grid on another device and/or dtype."""
        return Grid(
            nx=self.nx,
            ny=self.ny,
            nz=self.nz,
            lx=self.lx,
            ly=self.ly,
            lz=self.lz,
            device=torch.device(device) if device is not None else self.device,
            dtype=dtype if dtype is not None else self.dtype,
            comm=self.comm,
        )
