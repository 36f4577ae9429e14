"""Discrete operators: pseudo-spectral in x and y, staggered finite differences in z."""

from __future__ import annotations

from les_solver.operators.spectral import HorizontalSpectral
from les_solver.operators.vertical import c2f, ddz_c2f, ddz_f2c, f2c, vertical_laplacian_matrix

__all__ = [
    "HorizontalSpectral",
    "c2f",
    "f2c",
    "ddz_c2f",
    "ddz_f2c",
    "vertical_laplacian_matrix",
]
