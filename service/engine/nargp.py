"""Non-linear auto-regressive multi-fidelity GP (NARGP; Perdikaris et al. 2017, paper eq. 9).

Level 0 is a GP on the lowest-fidelity data. Level ``m`` (``m >= 1``) is a GP on the augmented
input ``(x, f_{m-1}(x))`` with the kernel

    k_m((x, f), (x', f')) = k_rho(x, x') * k_f(f, f') + k_delta(x, x'),

trained with ``f_{m-1}`` replaced by level ``m-1``'s posterior mean at level ``m``'s inputs.
At a test point, ``f_{m-1}(x)`` is uncertain; its posterior (Gaussian at level 0, moment-matched
to a Gaussian above) is integrated over with Gauss-Hermite quadrature, which is deterministic,
vectorised over test points and differentiable in ``x``:

    E[f_m] = sum_q w_q mu_m(x, f_q),   Var[f_m] = sum_q w_q (s2_m(x, f_q) + (mu_m(x, f_q) - E[f_m])^2),

with nodes ``f_q = mu_{m-1}(x) + sqrt(2 s2_{m-1}(x)) t_q`` and weights ``w_q`` normalised to 1.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from numpy.polynomial.hermite import hermgauss

from .gp import (
    DTYPE,
    VAR_FLOOR,
    BoxScaler,
    GPCore,
    MirrorKernel,
    Standardizer,
    as_inputs,
    as_targets,
    base_kernel,
    check_mirror,
    known_variance,
    noise_floor,
    scaled,
)

# Prior on the log-lengthscale of k_f, the kernel on the lower level's output (standardised
# units): log-normal around 10, i.e. a smooth, nearly linear map between fidelities unless the
# data insist. With a handful of high-fidelity points the plain likelihood often prefers a
# short lengthscale that fits them and then extrapolates badly in f. Measured over 5 seeds
# (bench/nargp_accuracy.py, median relative L2, without -> with): Perdikaris 0.0134 -> 0.0121,
# Currin 0.186 -> 0.113, Park 0.098 -> 0.057, Borehole 0.067 -> 0.058.
CROSS_LENGTHSCALE_PRIOR = (math.log(10.0), 1.0)

# Upper bound of the lengthscales of k_rho (unit cube), above the default bound of 1e2. The
# Kennedy-O'Hagan limit (rho constant in x) must be reachable: with deterministic data the noise
# is ~1e-6, and a lengthscale of 100 still lets rho vary by ~1e-4 of its scale across the cube,
# which a handful of high-fidelity points then fit instead of the dependence on f. On Borehole
# 8-D (5 HF points) every seed's fit ended at that bound; with it lifted the median relative L2
# error went 0.058 -> 0.0085 (Emukit's GPy fit, unbounded, 0.016), the other benchmarks within
# +-0.002 (bench/nargp_accuracy.py, seeds 0-4).
RHO_LENGTHSCALE_MAX = 1e4


class NARGP:
    """Multi-fidelity NARGP surrogate with ``M >= 1`` levels (``M = 1`` is a plain GP).

    Args:
        seed: Seed of the hyperparameter restarts.
        kernel: ``"rbf"`` (as in Perdikaris et al.) or ``"matern52"``, for every component.
        noise: None (deterministic data, fixed jitter), a noise standard deviation in ``y``
            units used for every level, or one such entry per level (the floor of a learned
            noise). Noise known per point goes to ``fit`` instead.
        bounds: ``(lower, upper)`` of the input box; None takes the data's bounding box.
        restarts: Random restarts of each level's hyperparameter fit.
        quadrature: Gauss-Hermite nodes used to integrate over the lower level's output.
        nugget: Learn a small noise term (above the jitter floor) at the highest level even
            when its data are deterministic. That level regresses on an estimated feature
            (the lower level's posterior mean), and the nugget absorbs that mismatch; on the
            Perdikaris pair it raised the likelihood and cut the error (0.066 -> 0.014, seed 2).
        mirror: A mirror symmetry of every level (``GP``'s ``mirror``): each level's kernel is
            a :class:`MirrorKernel` acting on ``x`` (the lower level's output, itself
            symmetric, is left as it is).

    Example:
        >>> model = NARGP(seed=0).fit([x_lo, x_hi], [y_lo, y_hi])
        >>> mean, std = model.predict(x_test)            # highest fidelity
        >>> mean0, std0 = model.predict(x_test, level=0)  # lowest fidelity
    """

    def __init__(
        self,
        seed: int = 0,
        kernel: str = "rbf",
        noise: float | None | Sequence[float | None] = None,
        bounds: tuple[Sequence[float], Sequence[float]] | None = None,
        restarts: int = 2,
        quadrature: int = 20,
        nugget: bool = True,
        mirror: Sequence[int] | None = None,
    ) -> None:
        base_kernel(kernel, [0])  # validates the name early
        self.mirror = check_mirror(mirror, bounds, "NARGP")
        if quadrature < 1:
            raise ValueError(f"NARGP: quadrature must be >= 1 node, got {quadrature}")
        self.seed = seed
        self.kernel = kernel
        self.noise = noise
        self.bounds = bounds
        self.restarts = restarts
        self.nugget = nugget
        nodes, weights = hermgauss(quadrature)
        self._nodes = torch.as_tensor(nodes * math.sqrt(2.0), dtype=DTYPE)
        self._weights = torch.as_tensor(weights / math.sqrt(math.pi), dtype=DTYPE)
        self._cores: list[GPCore] = []
        self._stds: list[Standardizer] = []
        self._scaler: BoxScaler | None = None

    @property
    def n_levels(self) -> int:
        """Number of fitted levels ``M`` (0 before ``fit``)."""
        return len(self._cores)

    # -- construction ------------------------------------------------------------------------
    def _noise_of(self, m: int, n_levels: int) -> float | None:
        if isinstance(self.noise, list | tuple):
            if len(self.noise) != n_levels:
                raise ValueError(
                    f"NARGP: noise has {len(self.noise)} entries, expected one per level ({n_levels})"
                )
            return self.noise[m]
        return self.noise

    def _make_core(self, m: int, d: int, floor: float, learn: bool) -> GPCore:
        if m == 0:
            covar = scaled(base_kernel(self.kernel, range(d)))
            if self.mirror is not None:
                covar = MirrorKernel(covar, self.mirror)
            return GPCore(covar, floor, learn)
        k_rho = base_kernel(self.kernel, range(d))
        k_f = base_kernel(self.kernel, [d])
        k_delta = base_kernel(self.kernel, range(d))
        # The default start is the Kennedy-O'Hagan corner of the model: rho(x) nearly constant,
        # a smooth map in f (the prior's mode) and a small correction term. The likelihood
        # often has its best basin there (Borehole seed 3: loss 0.06 there against 2.13 where
        # random starts ended, with the lower level ignored); random starts cover the rest.
        with torch.no_grad():
            k_rho.raw_lengthscale.fill_(math.log(10.0))
            k_f.raw_lengthscale.fill_(CROSS_LENGTHSCALE_PRIOR[0])
        # with a long lengthscale, an RBF/Matern map in f is near-linear with slope of order
        # sqrt(outputscale) / lengthscale: start at slope ~1 (the fidelities agree)
        covar = scaled(k_rho * k_f, math.exp(2 * CROSS_LENGTHSCALE_PRIOR[0])) + scaled(
            k_delta, 0.01
        )
        if self.mirror is not None:
            covar = MirrorKernel(covar, self.mirror)
        prior = (k_f.raw_lengthscale, *CROSS_LENGTHSCALE_PRIOR)
        rho_bounds = (k_rho.raw_lengthscale, math.log(1e-2), math.log(RHO_LENGTHSCALE_MAX))
        return GPCore(covar, floor, learn, log_normal_priors=[prior], log_bounds=[rho_bounds])

    def _check_data(
        self, xs: Any, ys: Any, where: str
    ) -> tuple[list[np.ndarray], list[np.ndarray]]:
        if not isinstance(xs, list | tuple) or not isinstance(ys, list | tuple):
            raise ValueError(f"{where}: expected lists [X_1, ..., X_M] and [y_1, ..., y_M]")
        if len(xs) != len(ys) or not xs:
            raise ValueError(
                f"{where}: got {len(xs)} input arrays and {len(ys)} target arrays; expected the "
                "same number (>= 1), lowest fidelity first"
            )
        d = None if self._scaler is None or where.endswith("fit") else self._scaler.lower.numel()
        x_out, y_out = [], []
        for m, (x, y) in enumerate(zip(xs, ys, strict=True)):
            arr = as_inputs(x, d, f"{where} X_{m}")
            if arr.shape[0] == 0:
                raise ValueError(f"{where} X_{m}: level {m} needs at least one point")
            d = arr.shape[1]
            x_out.append(arr)
            y_out.append(as_targets(y, arr.shape[0], f"{where} y_{m}"))
        return x_out, y_out

    @staticmethod
    def _known_noise_of(known_noise: Any, n_levels: int, where: str) -> list[Any]:
        if known_noise is None:
            return [None] * n_levels
        if not isinstance(known_noise, list | tuple) or len(known_noise) != n_levels:
            raise ValueError(
                f"{where}: known_noise must be None or one entry (an array or None) per level "
                f"({n_levels})"
            )
        return list(known_noise)

    def _inputs(self, m: int, u: torch.Tensor) -> torch.Tensor:
        """Training inputs of level ``m``: ``u`` plus level ``m-1``'s posterior mean."""
        if m == 0:
            return u
        with torch.no_grad():
            mean, _ = self._moments(u, m - 1)[-1]
        return torch.cat([u, mean[:, None]], dim=1)

    def fit(
        self,
        xs: Sequence[np.ndarray],
        ys: Sequence[np.ndarray],
        *,
        known_noise: Sequence[np.ndarray | None] | None = None,
        warm_start: Mapping[str, Any] | None = None,
        restarts: int | Sequence[int] | None = None,
        rng: np.random.Generator | None = None,
        optimize: bool = True,
    ) -> NARGP:
        """Fit every level in turn, lowest first.

        Args:
            xs: ``[X_1, ..., X_M]``, ``X_m`` of shape ``(n_m, d)`` in any box, lowest fidelity first.
            ys: ``[y_1, ..., y_M]``, ``y_m`` of shape ``(n_m,)``.
            known_noise: None, or per level None or the ``(n_m,)`` known noise standard
                deviations of its points (``y`` units, 0 where none is known): added, as
                variances, to that level's kernel-matrix diagonal.
            warm_start: A previous ``state_dict()``: its hyperparameters start the fit.
            restarts: Random restarts of each level's fit (default: the constructor's), or
                one number per level, lowest first.
            rng: Generator for the restarts (default: seeded by ``seed``).
            optimize: False to use ``warm_start``'s hyperparameters as they are (no fit).

        Returns:
            self.
        """
        xs, ys = self._check_data(xs, ys, "NARGP.fit")
        n_levels = len(xs)
        known = self._known_noise_of(known_noise, n_levels, "NARGP.fit")
        self._scaler = (
            BoxScaler(*self.bounds) if self.bounds is not None else BoxScaler.from_data(xs)
        )
        rng = rng if rng is not None else np.random.default_rng(self.seed)
        restarts = self.restarts if restarts is None else restarts
        per_level = [restarts] * n_levels if isinstance(restarts, int) else list(restarts)
        if len(per_level) != n_levels:
            raise ValueError(f"NARGP.fit: expected {n_levels} restart counts, got {len(per_level)}")
        warm_levels = list((warm_start or {}).get("levels", []))
        self._cores, self._stds = [], []
        for m, (x, y) in enumerate(zip(xs, ys, strict=True)):
            # Levels above 0 keep the statistics of the level below: the feature f_{m-1} and
            # the target y_m then share units (g is near the identity when fidelities agree)
            # and the prior mean is not set by a handful of high-fidelity points. Measured on
            # the benchmarks (bench/nargp_accuracy.py), e.g. Park 4-D seed 1: 0.37 -> 0.10.
            std = Standardizer(y) if m == 0 else self._stds[m - 1]
            noise = self._noise_of(m, n_levels)
            floor, learn = noise_floor(noise, std.std)
            if self.nugget and noise is None and m == n_levels - 1 and m > 0:
                learn = True
            core = self._make_core(m, x.shape[1], floor, learn)
            z = self._inputs(m, self._scaler.to_unit(torch.as_tensor(x, dtype=DTYPE)))
            warm = warm_levels[m] if m < len(warm_levels) else None
            core.fit(
                z,
                std.forward(y),
                known_var=known_variance(known[m], x.shape[0], std.std, f"NARGP.fit noise_{m}"),
                rng=rng,
                restarts=per_level[m],
                warm_start=warm,
                optimize=optimize,
            )
            self._cores.append(core)
            self._stds.append(std)
        return self

    def condition(
        self,
        xs: Sequence[np.ndarray],
        ys: Sequence[np.ndarray],
        known_noise: Sequence[np.ndarray | None] | None = None,
    ) -> NARGP:
        """Replace the data of every level (and their known noise, as in ``fit``), keeping
        hyperparameters and scalings (no refit).

        Used to add fantasy observations of pending evaluations.
        """
        scaler = self._fitted()
        xs, ys = self._check_data(xs, ys, "NARGP.condition")
        if len(xs) != self.n_levels:
            raise ValueError(f"NARGP.condition: expected {self.n_levels} levels, got {len(xs)}")
        known = self._known_noise_of(known_noise, self.n_levels, "NARGP.condition")
        for m, (x, y) in enumerate(zip(xs, ys, strict=True)):
            z = self._inputs(m, scaler.to_unit(torch.as_tensor(x, dtype=DTYPE)))
            std = self._stds[m]
            self._cores[m].condition(
                z,
                std.forward(y),
                known_variance(known[m], x.shape[0], std.std, f"NARGP.condition noise_{m}"),
            )
        return self

    def _fitted(self) -> BoxScaler:
        if self._scaler is None or not self._cores:
            raise RuntimeError("NARGP: call fit() before predicting")
        return self._scaler

    # -- prediction --------------------------------------------------------------------------
    def _moments(self, u: torch.Tensor, top: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Posterior mean and variance (standardised units) of levels ``0..top`` at unit-cube
        points ``u`` (``n x d``); each entry is a pair of ``n`` tensors."""
        mean, var = self._cores[0].predict(u)
        out = [(mean, var)]
        n_nodes = self._nodes.numel()
        for m in range(1, top + 1):
            f_nodes = mean[:, None] + var.sqrt()[:, None] * self._nodes[None, :]  # n x Q
            z = torch.cat([u.repeat_interleave(n_nodes, dim=0), f_nodes.reshape(-1, 1)], dim=1)
            mq, vq = self._cores[m].predict(z)
            mq, vq = mq.reshape(-1, n_nodes), vq.reshape(-1, n_nodes)
            mean = mq @ self._weights
            var = (vq + (mq - mean[:, None]) ** 2) @ self._weights
            out.append((mean, var.clamp_min(VAR_FLOOR)))
        return out

    def posterior(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Differentiable posterior of every level at ``x`` (``n x d`` tensor, original units).

        Returns:
            ``(mean, std)``, each ``n x M`` (column ``m`` = level ``m``), in each level's ``y`` units.
        """
        scaler = self._fitted()
        moments = self._moments(scaler.to_unit(x), self.n_levels - 1)
        means = [mu * s.std + s.mean for (mu, _), s in zip(moments, self._stds, strict=True)]
        stds = [v.sqrt() * s.std for (_, v), s in zip(moments, self._stds, strict=True)]
        return torch.stack(means, dim=1), torch.stack(stds, dim=1)

    def predict(self, x: Any, level: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and standard deviation at ``x``.

        Args:
            x: ``(n, d)`` test inputs (original units).
            level: Fidelity level, 0 = lowest; None (or -1) for the highest.

        Returns:
            ``(mean, std)``, numpy arrays of shape ``(n,)``, in that level's ``y`` units.
        """
        scaler = self._fitted()
        top = self.n_levels - 1
        lvl = top if level is None or level == -1 else level
        if not 0 <= lvl <= top:
            raise ValueError(f"NARGP.predict: level must be in 0..{top} (or None), got {level}")
        xt = torch.as_tensor(as_inputs(x, scaler.lower.numel(), "NARGP.predict X"), dtype=DTYPE)
        with torch.no_grad():
            mu, var = self._moments(scaler.to_unit(xt), lvl)[lvl]
        s = self._stds[lvl]
        return (mu * s.std + s.mean).numpy(), (var.sqrt() * s.std).numpy()

    def state_dict(self) -> dict[str, Any]:
        """Fitted hyperparameters of every level (JSON-serialisable), for warm starts."""
        self._fitted()
        return {"levels": [core.state() for core in self._cores]}
