"""Upper-confidence-bound acquisitions (paper eqs. 7 and 10).

A surrogate here is anything with ``posterior(x) -> (mean, std)``: ``x`` an ``n x d`` tensor in
original units, ``mean``/``std`` ``n x M`` tensors (one column per fidelity level, highest
last), differentiable in ``x``. ``GP`` and ``NARGP`` both qualify.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import torch


class Surrogate(Protocol):
    """What an acquisition needs from a model."""

    def posterior(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...


class UCB:
    """``alpha(x) = mu_M(x) + beta * sigma_M(x)`` on the highest level (paper eq. 7).

    Args:
        model: The surrogate.
        beta: Exploration weight (>= 0).
    """

    def __init__(self, model: Surrogate, beta: float) -> None:
        self.model = model
        self.beta = float(beta)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Acquisition at ``x`` (``n x d`` [deg]): an ``n`` tensor in ``y`` units."""
        mean, std = self.model.posterior(x)
        return mean[:, -1] + self.beta * std[:, -1]

    __call__ = forward


class MFUCB:
    """Multi-fidelity UCB (paper eq. 10): ``alpha(x) = max_m (mu_M(x) + beta_m sigma_m(x))``.

    ``forward`` returns every fidelity's term, so the optimiser can maximise each one smoothly
    and take the argmax over ``(x, m)``; ``value`` is the max over the allowed fidelities.

    Args:
        model: The multi-level surrogate.
        betas: ``beta_m = gamma_m * beta_M`` for each level, lowest first.
    """

    def __init__(self, model: Surrogate, betas: Sequence[float]) -> None:
        self.model = model
        self.betas = torch.as_tensor([float(b) for b in betas], dtype=torch.float64)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Per-fidelity terms at ``x`` (``n x d`` [deg]): an ``n x M`` tensor in ``y`` units."""
        mean, std = self.model.posterior(x)
        if std.shape[1] != self.betas.numel():
            raise ValueError(
                f"MFUCB: the model has {std.shape[1]} levels but {self.betas.numel()} betas were given"
            )
        return mean[:, -1:] + self.betas[None, :] * std

    __call__ = forward

    def value(self, x: torch.Tensor, allowed: Sequence[int] | None = None) -> torch.Tensor:
        """``max_m`` over the ``allowed`` fidelities (all if None): an ``n`` tensor."""
        terms = self.forward(x)
        if allowed is not None:
            terms = terms[:, list(allowed)]
        return terms.max(dim=1).values
