"""Second-order staggered finite differences along the last (vertical) axis.

Centre values live at zc = (k + 1/2) dz, face values at zf = k dz (k = 0..nz-1). On a z-slab
of ranks (`les_solver.parallel`) the arrays hold the slab's centres and faces, and the one
plane each stencil needs from a neighbour is passed in:

* centre-to-face stencils (`c2f`, `ddz_c2f`) need, at the slab's first face, the centre just
  below it: `below`, the last centre plane of the rank below. Without it (None) the first
  face is the wall face k = 0, which the stencils treat as a boundary;
* face-to-centre stencils (`f2c`, `ddz_f2c`) need, at the slab's last centre, the face just
  above it: `top`, the first face plane of the rank above. Without it the last centre is
  below the top face z = lz, which is not stored; its value is then given as a number
  (default 0: w = 0 and no stress there).

Every function is linear and acts on the last axis only, so it applies to physical fields
and to their horizontal transforms alike. Outputs keep the memory layout of their input (the
solver stores z outermost in memory, see `les_solver.operators.spectral`), which avoids
layout conversions between operations.
"""

from __future__ import annotations

import torch
from torch import Tensor


def c2f(c: Tensor, below: Tensor | None = None) -> Tensor:
    """Interpolate centre values to the faces; the wall face takes the first centre value.

    Args:
        c: (..., nz) values at the centres.
        below: (...) the centre plane below the first face, or None at the wall.

    Returns:
        (..., nz) values at the faces, in the memory layout of `c`.
    """
    out = torch.empty_like(c)
    torch.add(c[..., 1:], c[..., :-1], out=out[..., 1:]).mul_(0.5)
    if below is None:
        out[..., 0] = c[..., 0]
    else:
        torch.add(c[..., 0], below, out=out[..., 0]).mul_(0.5)
    return out


def f2c(f: Tensor, top: Tensor | float | None = None) -> Tensor:
    """Interpolate face values to the centres.

    Args:
        f: (..., nz) values at the faces.
        top: (...) the face plane above the last centre (from the rank above), or the value
            at the top face z = lz (None: 0).

    Returns:
        (..., nz) values at the centres, in the memory layout of `f`.
    """
    out = torch.empty_like(f)
    torch.add(f[..., :-1], f[..., 1:], out=out[..., :-1]).mul_(0.5)
    torch.add(f[..., -1], 0.0 if top is None else top, out=out[..., -1]).mul_(0.5)
    return out


def ddz_c2f(c: Tensor, dz: float, below: Tensor | None = None) -> Tensor:
    """d/dz of centre values, at the faces; the wall face is set to zero.

    Args:
        c: (..., nz) values at the centres.
        dz: cell height [m].
        below: (...) the centre plane below the first face, or None at the wall.

    Returns:
        (..., nz) derivative at the faces (the wall face is 0: the caller supplies wall values).
    """
    out = torch.empty_like(c)
    torch.sub(c[..., 1:], c[..., :-1], out=out[..., 1:]).mul_(1.0 / dz)
    if below is None:
        out[..., 0] = 0.0
    else:
        torch.sub(c[..., 0], below, out=out[..., 0]).mul_(1.0 / dz)
    return out


def ddz_f2c(f: Tensor, dz: float, top: Tensor | float | None = None) -> Tensor:
    """d/dz of face values, at the centres.

    Args:
        f: (..., nz) values at the faces.
        dz: cell height [m].
        top: (...) the face plane above the last centre (from the rank above), or the value
            at the top face z = lz (None: 0).

    Returns:
        (..., nz) derivative at the centres.
    """
    out = torch.empty_like(f)
    torch.sub(f[..., 1:], f[..., :-1], out=out[..., :-1]).mul_(1.0 / dz)
    torch.sub(0.0 if top is None else top, f[..., -1], out=out[..., -1]).mul_(1.0 / dz)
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
