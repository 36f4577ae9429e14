"""Multi-start L-BFGS-B maximisation of an acquisition inside a box.

scipy's L-BFGS-B (what the paper uses) is driven by exact torch gradients. All starts, for
every acquisition column (one per fidelity in MFUCB), are optimised together as one problem
over ``S x d`` variables: their objectives are independent, so the summed objective's gradient
is each start's own gradient, and one surrogate call per step serves every start and column.
BoTorch's ``optimize_acqf`` does the same thing but would add a heavy dependency for no gain
at these sizes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch
from scipy.optimize import minimize
from scipy.stats import qmc

from ._threads import single_threaded_blas

DTYPE = torch.float64


def maximize(
    fn: Callable[[torch.Tensor], torch.Tensor],
    lower: Sequence[float],
    upper: Sequence[float],
    *,
    columns: Sequence[int] = (0,),
    rng: np.random.Generator,
    n_raw: int = 512,
    n_starts: int = 8,
    extra_starts: np.ndarray | None = None,
    scale: float = 1.0,
    maxiter: int = 60,
) -> tuple[np.ndarray, np.ndarray]:
    """Maximise each of the given columns of ``fn`` over the box with multi-start L-BFGS-B.

    For every column ``c``: the ``n_starts`` best of ``n_raw`` scrambled-Sobol points (seeded
    by ``rng``, shared by all columns) plus ``extra_starts`` (e.g. the best observed points),
    clipped into the box, each optimised on column ``c``.

    Args:
        fn: ``n x d`` tensor [deg] -> ``n x C`` tensor, differentiable.
        lower: Lower bounds, length ``d``.
        upper: Upper bounds, length ``d``.
        columns: The columns of ``fn`` to maximise.
        rng: Generator for the Sobol scrambling.
        n_raw: Raw Sobol points (rounded up to a power of two).
        n_starts: Sobol starts per column handed to L-BFGS-B.
        extra_starts: ``k x d`` additional starts per column, or None.
        scale: Typical size of differences in ``fn`` (e.g. the spread of the observed ``y``);
            the objective is divided by it so that L-BFGS-B's tolerances mean the same for
            outputs in W as for normalised ones.
        maxiter: L-BFGS-B iterations (all starts together).

    Returns:
        ``(points, values)``: the optimised starts followed by the raw Sobol points
        (``S x d``), and ``fn`` at them (``S x C``), so that callers can score every point on
        every column and fall back to the next point when the best one is unusable.
    """
    lo = np.asarray(lower, dtype=float)
    hi = np.asarray(upper, dtype=float)
    d = lo.size
    sobol = qmc.Sobol(d=d, scramble=True, rng=rng)
    raw = qmc.scale(sobol.random_base2(int(np.ceil(np.log2(max(n_raw, 2))))), lo, hi)
    with torch.no_grad():
        raw_values = fn(torch.as_tensor(raw, dtype=DTYPE)).numpy()
    extra = (
        np.clip(np.asarray(extra_starts, dtype=float).reshape(-1, d), lo, hi)
        if extra_starts is not None and len(extra_starts)
        else np.empty((0, d))
    )
    starts, start_cols = [], []
    for c in columns:
        order = np.argsort(-raw_values[:, c], kind="stable")[: min(n_starts, raw.shape[0])]
        block = np.concatenate([raw[order], extra], axis=0)
        starts.append(block)
        start_cols.extend([c] * block.shape[0])
    x0 = np.concatenate(starts, axis=0)
    n = x0.shape[0]
    pick = torch.as_tensor(start_cols, dtype=torch.long)[:, None]
    if not scale > 0:
        raise ValueError(f"maximize: scale must be > 0, got {scale}")

    def objective(flat: np.ndarray) -> tuple[float, np.ndarray]:
        x = torch.as_tensor(flat.reshape(n, d), dtype=DTYPE).requires_grad_(True)
        total = -fn(x).gather(1, pick).sum() / scale
        (grad,) = torch.autograd.grad(total, x)
        return total.item(), grad.reshape(-1).numpy()

    with single_threaded_blas():
        res = minimize(
            objective,
            x0.reshape(-1),
            jac=True,
            method="L-BFGS-B",
            bounds=list(zip(np.tile(lo, n), np.tile(hi, n), strict=True)),
            # tolerances for a summed objective of O(n) terms of O(1) each (after scaling)
            options={"maxiter": maxiter, "ftol": 1e-9, "gtol": 1e-6},
        )
    optimised = np.clip(res.x.reshape(n, d), lo, hi)
    with torch.no_grad():
        values = fn(torch.as_tensor(optimised, dtype=DTYPE)).numpy()
    return np.concatenate([optimised, raw], axis=0), np.concatenate([values, raw_values], axis=0)
