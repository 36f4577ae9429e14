"""Multi-start L-BFGS-B maximisation of an acquisition inside a box.

scipy's L-BFGS-B (what the paper uses) is driven by exact torch gradients; all starts are
optimised together as one problem over ``S x d`` variables (their objectives are independent,
so the summed objective's gradient is each start's own gradient). BoTorch's ``optimize_acqf``
does the same thing but would add a heavy dependency for no gain at these sizes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch
from scipy.optimize import minimize
from scipy.stats import qmc

from ._threads import single_threaded_blas

DTYPE = torch.float64


def _evaluate(fn: Callable[[torch.Tensor], torch.Tensor], x: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return fn(torch.as_tensor(x, dtype=DTYPE)).numpy()


def maximize(
    fn: Callable[[torch.Tensor], torch.Tensor],
    lower: Sequence[float],
    upper: Sequence[float],
    *,
    rng: np.random.Generator,
    n_raw: int = 512,
    n_starts: int = 8,
    extra_starts: np.ndarray | None = None,
    maxiter: int = 100,
) -> tuple[np.ndarray, np.ndarray]:
    """Maximise ``fn`` over the box with multi-start L-BFGS-B.

    Start points: the ``n_starts`` best of ``n_raw`` scrambled-Sobol points (seeded by
    ``rng``) plus ``extra_starts`` (e.g. the best observed points), clipped into the box.

    Args:
        fn: ``n x d`` tensor [deg] -> ``n`` tensor, differentiable.
        lower: Lower bounds, length ``d``.
        upper: Upper bounds, length ``d``.
        rng: Generator for the Sobol scrambling.
        n_raw: Raw Sobol points (rounded up to a power of two).
        n_starts: Sobol starts handed to L-BFGS-B.
        extra_starts: ``k x d`` additional starts, or None.
        maxiter: L-BFGS-B iterations.

    Returns:
        ``(points, values)``: every optimised start followed by the raw Sobol points
        (``S x d`` and ``S``), sorted by decreasing value, so that callers can fall back to the
        next point when the best one is unusable.
    """
    lo = np.asarray(lower, dtype=float)
    hi = np.asarray(upper, dtype=float)
    d = lo.size
    sobol = qmc.Sobol(d=d, scramble=True, rng=rng)
    raw = qmc.scale(sobol.random_base2(int(np.ceil(np.log2(max(n_raw, 2))))), lo, hi)
    raw_values = _evaluate(fn, raw)
    order = np.argsort(-raw_values, kind="stable")
    starts = [raw[order[: min(n_starts, raw.shape[0])]]]
    if extra_starts is not None and len(extra_starts):
        starts.append(np.clip(np.asarray(extra_starts, dtype=float).reshape(-1, d), lo, hi))
    x0 = np.concatenate(starts, axis=0)
    n = x0.shape[0]

    def objective(flat: np.ndarray) -> tuple[float, np.ndarray]:
        x = torch.as_tensor(flat.reshape(n, d), dtype=DTYPE).requires_grad_(True)
        values = fn(x)
        total = -values.sum()
        (grad,) = torch.autograd.grad(total, x)
        return total.item(), grad.reshape(-1).numpy()

    with single_threaded_blas():
        res = minimize(
            objective,
            x0.reshape(-1),
            jac=True,
            method="L-BFGS-B",
            bounds=list(zip(np.tile(lo, n), np.tile(hi, n), strict=True)),
            options={"maxiter": maxiter},
        )
    optimised = np.clip(res.x.reshape(n, d), lo, hi)
    points = np.concatenate([optimised, raw[order]], axis=0)
    values = np.concatenate([_evaluate(fn, optimised), raw_values[order]])
    best = np.argsort(-values, kind="stable")
    return points[best], values[best]
