"""Exact pressure projection on the spectral-horizontal, staggered-vertical grid.

For every horizontal wavenumber (kx, ky) the discrete Poisson problem
    (-kx^2 - ky^2 + L_z) p = div(u)
is solved with the eigen-decomposition L_z = V diag(lambda) V^T of the vertical Neumann
Laplacian (computed once). The projected velocity u - grad p then has a discrete divergence at
round-off, because div, grad and the inverted operator are built from the same stencils.
"""

from __future__ import annotations

import torch
from torch import Tensor

from les_solver.grid import Grid
from les_solver.operators import HorizontalSpectral, ddz_c2f, ddz_f2c, vertical_laplacian_matrix


class PressureProjection:
    """Projects transformed velocities onto the discretely divergence-free space.

    Args:
        grid: the grid.
        spectral: the grid's horizontal spectral operators.
    """

    def __init__(self, grid: Grid, spectral: HorizontalSpectral) -> None:
        self.grid = grid
        self.spectral = spectral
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
        self._inverse = torch.where(keep, 1.0 / torch.where(keep, denominator, 1.0), 0.0)

    def divergence(self, uh: Tensor, vh: Tensor, wh: Tensor) -> Tensor:
        """Discrete divergence at the centres of transformed velocities, (B, nx, nyh, nz)."""
        sp = self.spectral
        return sp.ddx(uh) + sp.ddy(vh) + ddz_f2c(wh, self.grid.dz)

    def solve(self, rhs: Tensor) -> Tensor:
        """Solve the discrete Poisson equation for transformed right-hand side (B, nx, nyh, nz)."""
        modal = rhs @ self._v  # coefficients of each vertical eigenmode
        return (modal * self._inverse) @ self._vt

    def project(self, uh: Tensor, vh: Tensor, wh: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Return the divergence-free, dealiased part of (uh, vh, wh).

        Args:
            uh, vh: transforms of the centre velocities, (B, nx, nyh, nz).
            wh: transform of the face velocity (face 0 must be zero), (B, nx, nyh, nz).
        """
        sp = self.spectral
        phi = self.solve(self.divergence(uh, vh, wh))
        uh = sp.dealias(uh - sp.ddx(phi))
        vh = sp.dealias(vh - sp.ddy(phi))
        wh = sp.dealias(wh - ddz_c2f(phi, self.grid.dz))
        return uh, vh, wh
