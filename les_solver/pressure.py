"""Exact pressure projection on the spectral-horizontal, staggered-vertical grid.

For every horizontal wavenumber (kx, ky) the discrete Poisson problem
    (-kx^2 - ky^2 + L_z) p = div(u)
is solved with the eigen-decomposition L_z = V diag(lambda) V^T of the vertical Neumann
Laplacian (computed once). The projected velocity u - grad p then has a discrete divergence at
round-off, because div, grad and the inverted operator are built from the same stencils.

On several ranks (z-slabs, `les_solver.parallel`) the vertical products need whole columns:
the right-hand side is transposed to slabs of horizontal modes (an all-to-all), each rank
solves its modes' columns, and the pressure is transposed back to z-slabs.
"""

from __future__ import annotations

import torch
from torch import Tensor

from les_solver.grid import Grid
from les_solver.operators import HorizontalSpectral, ddz_c2f, ddz_f2c, vertical_laplacian_matrix


class PressureProjection:
    """Projects transformed velocities onto the discretely divergence-free space.

    Args:
        grid: the grid (this rank's slab of it).
        spectral: the grid's horizontal spectral operators.
    """

    def __init__(self, grid: Grid, spectral: HorizontalSpectral) -> None:
        self.grid = grid
        self.spectral = spectral
        self.comm = grid.comm
        lz = vertical_laplacian_matrix(grid.nz, grid.dz, dtype=grid.dtype, device=grid.device)
        eigenvalues, vectors = torch.linalg.eigh(lz)
        self._v = vectors.to(spectral.complex_dtype)  # (nz, nz), columns are modes
        self._vt = vectors.T.contiguous().to(spectral.complex_dtype)
        denominator = eigenvalues.view(1, 1, 1, -1) - spectral.k2  # (1, nx, nyh, nz)
        # The constant vertical mode has eigenvalue 0 (to round-off); where it meets a zero
        # horizontal wavenumber (the mean, and the dropped Nyquist modes) the pressure is
        # arbitrary and set to zero, as it is for every mode the dealiasing removes.
        null_mode = torch.zeros(grid.nz, dtype=torch.bool, device=grid.device)
        null_mode[torch.argmin(eigenvalues.abs())] = True
        singular = (spectral.k2 == 0) & null_mode.view(1, 1, 1, -1)
        keep = (spectral.mask > 0) & ~singular
        inverse = torch.where(keep, 1.0 / torch.where(keep, denominator, 1.0), 0.0)
        if self.comm.size == 1:
            self._inverse = inverse.movedim(-1, -3).contiguous().movedim(-3, -1)  # z-outer
        else:  # this rank's modes, as (1, nz, M_rank) columns
            modes = grid.nx * spectral.nyh
            start, stop = self.comm.mode_range(modes)
            columns = inverse.movedim(-1, -3).reshape(1, grid.nz, modes)
            self._inverse = columns[..., start:stop].contiguous()

    def divergence(self, uh: Tensor, vh: Tensor, wh: Tensor) -> Tensor:
        """Discrete divergence at the centres of transformed velocities, (B, nx, nyh, nz)."""
        sp = self.spectral
        (top,) = self.comm.above(wh)
        return ddz_f2c(wh, self.grid.dz, top).addcmul_(sp.ikx, uh).addcmul_(sp.iky, vh)

    def solve(self, rhs: Tensor) -> Tensor:
        """Solve the discrete Poisson equation for transformed right-hand side (B, nx, nyh, nz)."""
        # z-outer: (B, nz, nx * nyh) matrices, so each vertical transform is one matrix product
        lead, nx, nyh, nz = rhs.shape[:-3], rhs.shape[-3], rhs.shape[-2], rhs.shape[-1]
        columns = rhs.movedim(-1, -3).reshape(*lead, nz, nx * nyh)
        if self.comm.size > 1:
            return self._solve_columns(columns).view(*lead, nz, nx, nyh).movedim(-3, -1)
        modal = torch.matmul(self._vt, columns).view(*lead, nz, nx, nyh).movedim(-3, -1)
        modal = modal * self._inverse
        columns = modal.movedim(-1, -3).reshape(*lead, nz, nx * nyh)
        return torch.matmul(self._v, columns).view(*lead, nz, nx, nyh).movedim(-3, -1)

    def _solve_columns(self, columns: Tensor) -> Tensor:
        """The solve of a slab's (..., nz_slab, M) columns via whole columns of this rank's modes."""
        lead, modes, nz = columns.shape[:-2], columns.shape[-1], self.grid.nz
        whole = self.comm.to_modes(columns.reshape(-1, *columns.shape[-2:]), nz)
        modal = torch.matmul(self._vt, whole).mul_(self._inverse)
        solved = self.comm.from_modes(torch.matmul(self._v, modal), nz, modes)
        return solved.view(*lead, *columns.shape[-2:])

    def project(self, uh: Tensor, vh: Tensor, wh: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Return the divergence-free, dealiased part of (uh, vh, wh).

        Args:
            uh, vh: transforms of the centre velocities, (B, nx, nyh, nz).
            wh: transform of the face velocity (face 0 must be zero), (B, nx, nyh, nz).
        """
        sp = self.spectral
        phi = self.solve(self.divergence(uh, vh, wh))
        uh = torch.addcmul(uh, sp.ikx, phi, value=-1).mul_(sp.mask)
        vh = torch.addcmul(vh, sp.iky, phi, value=-1).mul_(sp.mask)
        (below,) = self.comm.below(phi)
        wh = torch.sub(wh, ddz_c2f(phi, self.grid.dz, below)).mul_(sp.mask)
        return uh, vh, wh
