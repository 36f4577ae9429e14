"""Second-order staggered finite differences along the last (vertical) axis.

Centre values live at zc = (k + 1/2) dz, face values at zf = k dz (k = 0..nz-1); the top face
z = lz is not stored, its value is passed as `top`. Every function is linear and acts on the
last axis only, so it applies to physical fields and to their horizontal transforms alike.
Outputs keep the memory layout of their input (the solver stores z outermost in memory, see
`les_solver.operators.spectral`), which avoids layout conversions between operations.
"""

from __future__ import annotations

import torch
from torch import Tensor


def c2f(c: Tensor) -> Tensor:
    """Interpolate centre values to the faces; face 0 (the wall) takes the first centre value.

    Args:
        c: (..., nz) values at the centres.

    Returns:
        (..., nz) values at the faces k = 0..nz-1, in the memory layout of `c`.
    """
    out = torch.empty_like(c)
    torch.add(c[..., 1:], c[..., :-1], out=out[..., 1:]).mul_(0.5)
    out[..., 0] = c[..., 0]
    return out


def f2c(f: Tensor, top: float = 0.0) -> Tensor:
    """Interpolate face values to the centres, with value `top` at the top face z = lz.

    Args:
        f: (..., nz) values at the faces k = 0..nz-1.
        top: value at the unstored top face.

    Returns:
        (..., nz) values at the centres, in the memory layout of `f`.
    """
    out = torch.empty_like(f)
    torch.add(f[..., :-1], f[..., 1:], out=out[..., :-1]).mul_(0.5)
    torch.add(f[..., -1], top, out=out[..., -1]).mul_(0.5)
    return out


def ddz_c2f(c: Tensor, dz: float) -> Tensor:
    """d/dz of centre values, at the faces; face 0 (the wall) is set to zero.

    Args:
        c: (..., nz) values at the centres.
        dz: cell height [m].

    Returns:
        (..., nz) derivative at the faces (face 0 is 0: the caller supplies wall values).
    """
    out = torch.empty_like(c)
    torch.sub(c[..., 1:], c[..., :-1], out=out[..., 1:]).mul_(1.0 / dz)
    out[..., 0] = 0.0
    return out


def ddz_f2c(f: Tensor, dz: float, top: float = 0.0) -> Tensor:
    """d/dz of face values, at the centres, with value `top` at the top face.

    Args:
        f: (..., nz) values at the faces k = 0..nz-1.
        dz: cell height [m].
        top: value at the unstored top face z = lz.

    Returns:
        (..., nz) derivative at the centres.
    """
    out = torch.empty_like(f)
    torch.sub(f[..., 1:], f[..., :-1], out=out[..., :-1]).mul_(1.0 / dz)
    torch.sub(top, f[..., -1], out=out[..., -1]).mul_(1.0 / dz)
    return out


def vertical_laplacian_matrix(
    nz: int, dz: float, *, dtype: torch.dtype, device: torch.device
) -> Tensor:
    """The centre-to-centre operator ddz_f2c(ddz_c2f(.)) with zero flux at both ends.

    This is the vertical part of the discrete pressure Laplacian: zero-gradient (Neumann)
    at the wall and the top because w = 0 on both faces.

    Returns:
        (nz, nz) symmetric tridiagonal matrix L such that (L @ p) is the second derivative.
    """
    eye = torch.eye(nz, dtype=dtype, device=device)
    # apply column by column: row i of `eye` is the unit vector e_i
    return ddz_f2c(ddz_c2f(eye, dz), dz).T
