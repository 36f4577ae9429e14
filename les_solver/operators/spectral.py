"""Pseudo-spectral operators in the two periodic (horizontal) directions.

Fields are real (B, nx, ny, nz); their horizontal transforms are complex
(B, nx, ny // 2 + 1, nz): a full FFT in x and a real FFT in y. The vertical axis stays last
and untouched, so that vertical finite differences apply to transforms and fields alike.

Memory layout: torch's FFTs return their transform dimensions innermost, so transforms and
the fields they produce are stored with z outermost ("z-outer": strides (.., ny, 1, nx*ny) for a
(.., nx, ny, nz) field). The solver keeps every field in that layout (see `stack`), so that
FFTs and elementwise operations never convert layouts.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from les_solver.grid import Grid


class HorizontalSpectral:
    """Horizontal FFTs, spectral derivatives and the 2/3-rule dealiasing mask of a grid.

    Derivative wavenumbers drop the Nyquist mode (its derivative of a real field is not
    representable), and the Laplacian uses the same wavenumbers squared, so that
    divergence(gradient) equals the Laplacian exactly; that is what makes the pressure
    projection exact.

    Args:
        grid: the grid (its device and dtype are used for every precomputed tensor).
    """

    def __init__(self, grid: Grid) -> None:
        self.grid = grid
        nx, ny = grid.nx, grid.ny
        self.nyh = ny // 2 + 1
        real = grid.dtype
        dev = grid.device
        mx = torch.fft.fftfreq(nx, d=1.0 / nx, device=dev, dtype=real)  # integer mode numbers
        my = torch.fft.rfftfreq(ny, d=1.0 / ny, device=dev, dtype=real)
        kx = 2.0 * math.pi / grid.lx * mx
        ky = 2.0 * math.pi / grid.ly * my
        if nx % 2 == 0:
            kx[nx // 2] = 0.0
        if ny % 2 == 0:
            ky[ny // 2] = 0.0
        # shapes broadcast against (B, nx, nyh, nz)
        self.kx = kx.view(1, nx, 1, 1)
        self.ky = ky.view(1, 1, self.nyh, 1)
        self.ikx = (1j * self.kx).to(self.complex_dtype)
        self.iky = (1j * self.ky).to(self.complex_dtype)
        self.k2 = self.kx**2 + self.ky**2
        keep_x = mx.abs() < nx / 3.0
        keep_y = my.abs() < ny / 3.0
        self.mask = (keep_x.view(1, nx, 1, 1) & keep_y.view(1, 1, self.nyh, 1)).to(real)

    @property
    def complex_dtype(self) -> torch.dtype:
        """The complex dtype that matches the grid's real dtype."""
        return torch.complex128 if self.grid.dtype == torch.float64 else torch.complex64

    def forward(self, f: Tensor) -> Tensor:
        """Horizontal transform of real fields (..., nx, ny, nz) -> (..., nx, nyh, nz)."""
        return torch.fft.rfft2(f, dim=(-3, -2))

    def inverse(self, fh: Tensor) -> Tensor:
        """Inverse horizontal transform (..., nx, nyh, nz) -> real (..., nx, ny, nz)."""
        return torch.fft.irfft2(fh, s=(self.grid.nx, self.grid.ny), dim=(-3, -2))

    def stack(self, fields: list[Tensor] | tuple[Tensor, ...], *, spectral: bool) -> Tensor:
        """Stack fields (each broadcastable to the first's shape) into one z-outer tensor.

        Args:
            fields: physical (..., nx, ny, nz) or transformed (..., nx, nyh, nz) fields; the
                first one sets the shape, the others are broadcast to it (e.g. forcings that
                are uniform in x and y).
            spectral: whether the fields are transforms (complex).

        Returns:
            (len(fields), ..., n1, n2, nz) with z outermost in memory.
        """
        out = self.empty(len(fields), fields[0].shape, spectral=spectral)
        for i, field in enumerate(fields):
            out[i].copy_(field)
        return out

    def empty(self, count: int, shape: torch.Size | tuple[int, ...], *, spectral: bool) -> Tensor:
        """An uninitialised z-outer stack (count, *shape) of physical or transformed fields."""
        dtype = self.complex_dtype if spectral else self.grid.dtype
        memory = (count, *shape[:-3], shape[-1], shape[-3], shape[-2])
        return torch.empty(memory, dtype=dtype, device=self.grid.device).movedim(-3, -1)

    def ddx(self, fh: Tensor) -> Tensor:
        """x-derivative of a transform."""
        return self.ikx * fh

    def ddy(self, fh: Tensor) -> Tensor:
        """y-derivative of a transform."""
        return self.iky * fh

    def dealias(self, fh: Tensor) -> Tensor:
        """Zero the modes outside the 2/3-rule band (|m| < n/3 in both directions)."""
        return fh * self.mask
