"""The computational grid: periodic in x and y, staggered and bounded in z.

Layout (x streamwise, y spanwise, z vertical):

* x, y: `nx`, `ny` equispaced points, periodic, `x = i dx`, `y = j dy`.
* z: `nz` cells of height `dz = lz / nz` between the wall (z = 0) and the top (z = lz).
  `u`, `v` and the pressure live at the cell centres `zc = (k + 1/2) dz`; `w` lives at the
  faces `zf = k dz` for k = 0..nz-1. The wall face k = 0 and the top face z = lz (not stored)
  are impermeable, so w = 0 there. Every field therefore has the same shape (B, nx, ny, nz).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor


@dataclass(frozen=True, kw_only=True)
class Grid:
    """A periodic-periodic-staggered grid.

    Args:
        nx, ny, nz: number of points in x and y, cells in z.
        lx, ly, lz: domain lengths [m].
        device: torch device of the coordinate tensors (and of every field on this grid).
        dtype: floating dtype of the coordinates and fields.
    """

    nx: int
    ny: int
    nz: int
    lx: float
    ly: float
    lz: float
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    dtype: torch.dtype = torch.float64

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
        """(nx, ny, nz): the shape of a field without its batch dimension."""
        return (self.nx, self.ny, self.nz)

    @property
    def cells(self) -> int:
        """Number of cells nx * ny * nz."""
        return self.nx * self.ny * self.nz

    @property
    def cell_volume(self) -> float:
        """Volume of one cell dx * dy * dz [m^3]."""
        return self.dx * self.dy * self.dz

    def _coords(self, n: int, spacing: float, offset: float) -> Tensor:
        return (torch.arange(n, device=self.device, dtype=self.dtype) + offset) * spacing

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
        """Cell-centre heights [m] of u, v, p, (nz,)."""
        return self._coords(self.nz, self.dz, 0.5)

    @property
    def zf(self) -> Tensor:
        """Face heights [m] of w, (nz,): z = k dz, k = 0..nz-1 (the top face lz is implicit)."""
        return self._coords(self.nz, self.dz, 0.0)

    def zeros(self, batch: int = 1) -> Tensor:
        """A zero field (batch, nx, ny, nz) on this grid's device and dtype."""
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
        )
