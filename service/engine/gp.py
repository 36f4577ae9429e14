"""Exact Gaussian-process regression in GPyTorch, with the fitting and caching the engine needs.

``GPCore`` is one exact GP on already-scaled inputs and standardised targets: it fits its
hyperparameters by maximising the exact marginal likelihood with multi-start L-BFGS-B (scipy,
on exact gradients derived by hand in numpy, with box bounds on the log-hyperparameters), can
be re-conditioned on new data with its hyperparameters held fixed (used for fantasies), and
predicts with a cached Cholesky factor, differentiably in its inputs (torch). ``GP`` is the
public single-fidelity surrogate: inputs are scaled from their box to the unit cube and
outputs standardised. NARGP (``nargp.py``) stacks ``GPCore`` levels.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gpytorch
import numpy as np
import torch
from scipy.linalg import lapack
from scipy.optimize import minimize

from ._threads import single_threaded_blas

DTYPE = torch.float64
VAR_FLOOR = 1e-20  # smallest variance returned (standardised units); keeps sqrt finite
SCREEN_FACTOR = 8  # random hyperparameter draws screened per L-BFGS-B restart
JITTER = 1e-6  # fixed noise variance (standardised units) for deterministic evaluators
_LOG_BOUNDS = {  # box bounds on the log of each hyperparameter kind
    "raw_lengthscale": (math.log(1e-2), math.log(1e2)),
    "raw_outputscale": (math.log(1e-6), math.log(1e4)),
    "raw_noise": (math.log(1e-10), math.log(1.0)),
}
_LOG_INIT_RANGE = {  # where random restarts draw the log of each hyperparameter
    "raw_outputscale": (math.log(0.05), math.log(2.0)),
    "raw_noise": (math.log(1e-4), math.log(1e-1)),
}


def _log_positive() -> gpytorch.constraints.Positive:
    # exp/log parametrisation: the optimiser works on log-hyperparameters with plain box bounds
    return gpytorch.constraints.Positive(transform=torch.exp, inv_transform=torch.log)


def base_kernel(kind: str, active_dims: Sequence[int]) -> gpytorch.kernels.Kernel:
    """An ARD stationary kernel (no output scale) on the given input columns.

    Args:
        kind: ``"rbf"`` or ``"matern52"``.
        active_dims: Input columns the kernel reads.
    """
    dims = tuple(int(i) for i in active_dims)
    common = {
        "ard_num_dims": len(dims),
        "active_dims": dims,
        "lengthscale_constraint": _log_positive(),
    }
    if kind == "rbf":
        return gpytorch.kernels.RBFKernel(**common)
    if kind == "matern52":
        return gpytorch.kernels.MaternKernel(nu=2.5, **common)
    raise ValueError(f"unknown kernel {kind!r}; expected 'rbf' or 'matern52'")


def scaled(kernel: gpytorch.kernels.Kernel, outputscale: float = 1.0) -> gpytorch.kernels.Kernel:
    """``kernel`` times a learned output scale (initialised to ``outputscale``)."""
    out = gpytorch.kernels.ScaleKernel(kernel, outputscale_constraint=_log_positive())
    out.outputscale = outputscale
    return out


_SQRT5 = math.sqrt(5.0)
KernelFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
RowsFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # k(x1[i], x2[i]), i = 0..n-1


def _reflector(perm: Sequence[int]) -> Callable[[torch.Tensor], torch.Tensor]:
    """The mirror ``T`` of unit-cube inputs: column ``perm[j]`` of ``T z`` is ``1 - z[:, j]``
    for the first ``len(perm)`` columns (the yaw angles of a box symmetric about zero); the
    other columns (NARGP's lower-level outputs) are left as they are."""
    d = len(perm)
    inverse = [0] * d
    for j, c in enumerate(perm):
        inverse[c] = j

    def reflect(z: torch.Tensor) -> torch.Tensor:
        image = 1.0 - z[..., inverse]
        return image if z.shape[-1] == d else torch.cat([image, z[..., d:]], dim=-1)

    return reflect


class MirrorKernel(gpytorch.kernels.Kernel):
    """A kernel for a function that a mirror ``T`` (an involution) leaves unchanged:

        k_T(a, b) = [k(a, b) + k(Ta, b) + k(a, Tb) + k(Ta, Tb)] / 2,

    the covariance of ``(g(z) + g(Tz)) / sqrt(2)`` for ``g`` a GP with kernel ``k``. It is
    positive semi-definite for any ``k``, every sample of it has ``f(Tz) = f(z)`` exactly,
    and one observation at ``z`` informs ``Tz`` as much as ``z``. Away from the mirror's
    fixed points (where ``k(Ta, a)`` is small) its prior variance is ``k``'s; at a fixed
    point it is twice that.

    ``T`` acts on unit-cube inputs (``_reflector``): the yaw set ``Y'[pi(i)] = -Y[i]`` of a
    case whose power is the same at ``Y'`` as at ``Y`` (``service.loop.study_mirror``),
    ``perm`` the map of the study's inputs.
    """

    def __init__(self, base_kernel: gpytorch.kernels.Kernel, perm: Sequence[int]) -> None:
        super().__init__()
        perm = tuple(int(c) for c in perm)
        if sorted(perm) != list(range(len(perm))):
            raise ValueError(f"MirrorKernel: perm must be a permutation of 0..d-1, got {perm}")
        if any(perm[perm[j]] != j for j in range(len(perm))):
            raise ValueError(f"MirrorKernel: perm must be its own inverse, got {perm}")
        self.base_kernel = base_kernel
        self.perm = perm
        self.reflect = _reflector(perm)

    def forward(
        self, x1: torch.Tensor, x2: torch.Tensor, diag: bool = False, **params: Any
    ) -> torch.Tensor:
        t1, t2 = self.reflect(x1), self.reflect(x2)
        parts = [self.base_kernel(a, b, diag=diag) for a in (x1, t1) for b in (x2, t2)]
        if not diag:
            parts = [p.to_dense() for p in parts]
        return 0.5 * (parts[0] + parts[1] + parts[2] + parts[3])


def compile_kernel(kernel: gpytorch.kernels.Kernel) -> tuple[KernelFn, RowsFn]:
    """Direct torch evaluators of a GPyTorch kernel: ``k(x1, x2)`` (dense ``n x m``) and
    ``rows(x1, x2)`` (``k(x1[i], x2[i])``, ``n``; ``rows(x, x)`` is the prior variance).

    They read the kernel modules' own raw hyperparameters through their constraints at every
    call, so they follow the fit; they skip GPyTorch's lazy-tensor and module-attribute
    machinery, whose per-call overhead dominates at the sizes BO works with (a few hundred
    points, thousands of posterior evaluations per acquisition optimisation). Supports
    Mirror, Scale, Product and Additive kernels over ARD RBF and Matern-5/2; a test checks
    them against GPyTorch's own evaluation. The hyperparameter fit uses :func:`fit_inputs`.
    """
    if isinstance(kernel, MirrorKernel):
        base, base_rows = compile_kernel(kernel.base_kernel)
        reflect = kernel.reflect

        def mirror_k(x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
            t1, t2 = reflect(x1), reflect(x2)
            return 0.5 * (base(x1, x2) + base(t1, x2) + base(x1, t2) + base(t1, t2))

        def mirror_rows(x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
            t1, t2 = reflect(x1), (reflect(x2) if x2 is not x1 else None)
            if t2 is None:  # k(x, Tx) = k(Tx, x) for the symmetric kernels here
                return 0.5 * (base_rows(x1, x1) + base_rows(t1, t1)) + base_rows(t1, x1)
            return 0.5 * (
                base_rows(x1, x2) + base_rows(t1, x2) + base_rows(x1, t2) + base_rows(t1, t2)
            )

        return mirror_k, mirror_rows
    if isinstance(kernel, gpytorch.kernels.ScaleKernel):
        base, base_rows = compile_kernel(kernel.base_kernel)
        raw, constraint = kernel.raw_outputscale, kernel.raw_outputscale_constraint

        def scale_k(x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
            return constraint.transform(raw) * base(x1, x2)

        def scale_rows(x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
            return constraint.transform(raw) * base_rows(x1, x2)

        return scale_k, scale_rows
    if isinstance(kernel, gpytorch.kernels.ProductKernel | gpytorch.kernels.AdditiveKernel):
        parts = [compile_kernel(sub) for sub in kernel.kernels]
        product = isinstance(kernel, gpytorch.kernels.ProductKernel)

        def combine(values: list[torch.Tensor]) -> torch.Tensor:
            out = values[0]
            for value in values[1:]:
                out = out * value if product else out + value
            return out

        def combo_k(x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
            return combine([k(x1, x2) for k, _ in parts])

        def combo_rows(x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
            return combine([rows(x1, x2) for _, rows in parts])

        return combo_k, combo_rows
    if isinstance(kernel, gpytorch.kernels.RBFKernel | gpytorch.kernels.MaternKernel):
        matern = isinstance(kernel, gpytorch.kernels.MaternKernel)
        if matern and kernel.nu != 2.5:
            raise NotImplementedError(f"compile_kernel: Matern nu={kernel.nu}; only 2.5 is used")
        raw, constraint = kernel.raw_lengthscale, kernel.raw_lengthscale_constraint
        columns = _columns(kernel.active_dims)

        def profile(sq: torch.Tensor) -> torch.Tensor:
            if not matern:
                return torch.exp(-0.5 * sq)
            r = sq.clamp_min(1e-30).sqrt()
            return (1.0 + _SQRT5 * r + (5.0 / 3.0) * sq) * torch.exp(-_SQRT5 * r)

        def stationary_k(x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
            ls = constraint.transform(raw).reshape(1, -1)
            a, b = x1[:, columns] / ls, x2[:, columns] / ls
            sq = ((a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T).clamp_min(0.0)
            return profile(sq)

        def stationary_rows(x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
            if x2 is x1:  # k(x, x) = 1
                return torch.ones(x1.shape[0], dtype=DTYPE)
            ls = constraint.transform(raw).reshape(1, -1)
            return profile((((x1[:, columns] - x2[:, columns]) / ls) ** 2).sum(1))

        return stationary_k, stationary_rows
    raise NotImplementedError(f"compile_kernel: unsupported kernel {type(kernel).__name__}")


def _columns(active_dims: torch.Tensor | None) -> slice | list[int]:
    """A slice for contiguous ``active_dims`` (cheaper than fancy indexing), else a list."""
    if active_dims is None:
        return slice(None)
    dims = [int(i) for i in active_dims]
    if dims == list(range(dims[0], dims[0] + len(dims))):
        return slice(dims[0], dims[0] + len(dims))
    return dims


# A kernel for the fit: ``evaluate(sqdiff, vec) -> (K, backward)`` on the training inputs'
# per-column squared differences ``sqdiff`` (``q x n x n``) and the raw (log) hyperparameter
# vector ``vec``; ``backward(G, grad)`` adds ``sum(G * dK/dvec_i)`` into ``grad`` for a loss
# with ``dloss/dK = G``.
Backward = Callable[[np.ndarray, np.ndarray], None]
FitKernelFn = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, Backward]]


def fit_kernel(
    kernel: gpytorch.kernels.Kernel, slot_of: Callable[[torch.Tensor], slice]
) -> FitKernelFn:
    """Numpy evaluator of a GPyTorch kernel's training matrix with its exact gradient in the
    raw (log) hyperparameters, for the marginal-likelihood fit.

    The same kernels as :func:`compile_kernel`, differentiated by hand (reverse mode through
    Scale, Product and Additive nodes; ARD RBF and Matern-5/2 leaves with
    ``dK/dlog l_j = K'(r^2) * (-2 d_j / l_j^2)``). A fit evaluates the likelihood a few
    hundred times on a few dozen points, where torch's autograd and per-op overhead outweigh
    the arithmetic; the prediction stays in torch (differentiable in ``x``).

    Args:
        kernel: The kernel (``exp``-parametrised hyperparameters, see ``_log_positive``).
        slot_of: Where a raw hyperparameter tensor sits in the fit's parameter vector.
    """
    if isinstance(kernel, MirrorKernel):
        raise NotImplementedError("fit_kernel: a MirrorKernel goes outermost (fit_inputs)")
    if isinstance(kernel, gpytorch.kernels.ScaleKernel):
        base = fit_kernel(kernel.base_kernel, slot_of)
        scale_slot = slot_of(kernel.raw_outputscale)

        def scale_k(sqdiff: np.ndarray, vec: np.ndarray) -> tuple[np.ndarray, Backward]:
            scale = math.exp(vec[scale_slot][0])
            k_base, base_back = base(sqdiff, vec)
            k = scale * k_base

            def back(g: np.ndarray, grad: np.ndarray) -> None:
                grad[scale_slot] += np.vdot(g, k)
                base_back(scale * g, grad)

            return k, back

        return scale_k
    if isinstance(kernel, gpytorch.kernels.ProductKernel | gpytorch.kernels.AdditiveKernel):
        parts = [fit_kernel(sub, slot_of) for sub in kernel.kernels]
        product = isinstance(kernel, gpytorch.kernels.ProductKernel)

        def combo_k(sqdiff: np.ndarray, vec: np.ndarray) -> tuple[np.ndarray, Backward]:
            values, backs = zip(*(part(sqdiff, vec) for part in parts), strict=True)
            k = values[0]
            for value in values[1:]:
                k = k * value if product else k + value

            def back(g: np.ndarray, grad: np.ndarray) -> None:
                for i, part_back in enumerate(backs):
                    g_i = g
                    if product:
                        for j, value in enumerate(values):
                            if j != i:
                                g_i = g_i * value
                    part_back(g_i, grad)

            return k, back

        return combo_k
    if isinstance(kernel, gpytorch.kernels.RBFKernel | gpytorch.kernels.MaternKernel):
        matern = isinstance(kernel, gpytorch.kernels.MaternKernel)
        if matern and kernel.nu != 2.5:
            raise NotImplementedError(f"fit_kernel: Matern nu={kernel.nu}; only 2.5 is used")
        columns = _columns(kernel.active_dims)
        ls_slot = slot_of(kernel.raw_lengthscale)

        def stationary_k(sqdiff: np.ndarray, vec: np.ndarray) -> tuple[np.ndarray, Backward]:
            inv_ls2 = np.exp(-2.0 * vec[ls_slot])
            diffs = sqdiff[columns]  # k x n x n
            sq = np.tensordot(inv_ls2, diffs, axes=1)
            if matern:
                r = np.sqrt(sq)
                decay = np.exp(-_SQRT5 * r)
                k = (1.0 + _SQRT5 * r + (5.0 / 3.0) * sq) * decay
                dk_dsq = (-5.0 / 6.0) * (1.0 + _SQRT5 * r) * decay
            else:
                k = np.exp(-0.5 * sq)
                dk_dsq = -0.5 * k

            def back(g: np.ndarray, grad: np.ndarray) -> None:
                weighted = (g * dk_dsq).reshape(-1)
                grad[ls_slot] += -2.0 * inv_ls2 * (diffs.reshape(diffs.shape[0], -1) @ weighted)

            return k, back

        return stationary_k
    raise NotImplementedError(f"fit_kernel: unsupported kernel {type(kernel).__name__}")


def _sqdiff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-column squared differences ``q x n x m`` of inputs ``a`` (``n x q``), ``b``."""
    return (a.T[:, :, None] - b.T[:, None, :]) ** 2


def fit_inputs(
    kernel: gpytorch.kernels.Kernel, slot_of: Callable[[torch.Tensor], slice]
) -> Callable[[np.ndarray], Callable[[np.ndarray], tuple[np.ndarray, Backward]]]:
    """:func:`fit_kernel` on a set of training inputs: ``prepare(z)`` (``n x q``, numpy) does
    the work that depends on ``z`` alone, once per data set, and returns ``evaluate(vec)``.

    A :class:`MirrorKernel` (outermost) adds the mirror's cross terms: with ``S`` the inputs'
    squared differences and ``S_T`` those between ``z`` and ``T z``, its matrix is
    ``(K(S) + K(S') + K(S_T) + K(S_T)^T) / 2``, where ``S'`` (between ``Tz`` and ``Tz``) is
    ``S`` with its columns permuted; the gradient pulls back through each term.
    """
    if not isinstance(kernel, MirrorKernel):
        evaluate = fit_kernel(kernel, slot_of)

        def prepare(z: np.ndarray) -> Callable[[np.ndarray], tuple[np.ndarray, Backward]]:
            sq = _sqdiff(z, z)
            return lambda vec: evaluate(sq, vec)

        return prepare
    base = fit_kernel(kernel.base_kernel, slot_of)
    perm, reflect = kernel.perm, kernel.reflect

    def prepare_mirror(z: np.ndarray) -> Callable[[np.ndarray], tuple[np.ndarray, Backward]]:
        sq = _sqdiff(z, z)
        sq_image = sq.copy()
        sq_image[list(perm)] = sq[: len(perm)]
        sq_cross = _sqdiff(z, reflect(torch.as_tensor(z)).numpy())

        def evaluate(vec: np.ndarray) -> tuple[np.ndarray, Backward]:
            (k1, b1), (k2, b2), (k3, b3) = (base(s, vec) for s in (sq, sq_image, sq_cross))
            k = 0.5 * (k1 + k2 + k3 + k3.T)

            def back(g: np.ndarray, grad: np.ndarray) -> None:
                b1(0.5 * g, grad)
                b2(0.5 * g, grad)
                b3(0.5 * (g + g.T), grad)

            return k, back

        return evaluate

    return prepare_mirror


class Hyperparameters(torch.nn.Module):
    """A GP's hyperparameters as GPyTorch modules: its kernel and its Gaussian likelihood.

    The GP is evaluated by :class:`GPCore`'s closed form (Cholesky factor of the kernel
    matrix; the paper's zero-mean prior): in torch for the posterior, which the acquisition
    differentiates in ``x``, and in numpy for the marginal likelihood and its gradient in the
    hyperparameters, which the fit needs; the modules hold the parameters, their constraints
    and their names (the warm-start state). ``tests/engine/test_surrogates.py`` checks both
    against GPyTorch's own ``ExactGP`` and marginal likelihood on these modules.
    """

    def __init__(
        self,
        likelihood: gpytorch.likelihoods.GaussianLikelihood,
        covar_module: gpytorch.kernels.Kernel,
    ) -> None:
        super().__init__()
        self.likelihood = likelihood
        self.covar_module = covar_module


class GPCore:
    """One exact GP on scaled inputs ``z`` (``n x q``) and standardised targets ``t`` (``n``).

    The kernel matrix of the data is ``K + (s2 + e) I + diag(v)``: ``s2`` the fixed jitter or
    the learned (homoscedastic) noise above its floor, ``e`` the jitter retried only when
    rounding makes the matrix indefinite, and ``v`` an optional known noise variance per point
    (``known_var``, standardised units: an LES run's standard error). ``v`` is data, not a
    hyperparameter: it enters the likelihood and the posterior as GPyTorch's
    ``FixedNoiseGaussianLikelihood`` (with ``learn_additional_noise`` when the noise is
    learned), and leaves the form of the gradient unchanged. Without ``known_var`` nothing is
    added, so deterministic data give exactly the numbers they gave before it existed.

    Args:
        covar_module: The kernel (with its output scales).
        noise_floor: Lower bound of the noise variance (standardised units).
        learn_noise: Learn the noise above the floor; otherwise it is fixed at the floor.
        default_init: Raw-parameter values of the default starting point (name -> value);
            parameters not listed keep the kernel's initial values.
        log_normal_priors: ``(parameter, mean, std)`` triples: a normal prior on the log of a
            hyperparameter (its raw value), which turns the fit into a MAP estimate for it.
        log_bounds: ``(parameter, lower, upper)`` triples: box bounds on the log of a
            hyperparameter that replace the default ones of its kind.
    """

    def __init__(
        self,
        covar_module: gpytorch.kernels.Kernel,
        noise_floor: float = JITTER,
        learn_noise: bool = False,
        default_init: Mapping[str, float] | None = None,
        log_normal_priors: Sequence[tuple[torch.nn.Parameter, float, float]] = (),
        log_bounds: Sequence[tuple[torch.nn.Parameter, float, float]] = (),
    ) -> None:
        self._bound_overrides = {id(param): (float(lo), float(hi)) for param, lo, hi in log_bounds}
        likelihood = gpytorch.likelihoods.GaussianLikelihood(
            noise_constraint=gpytorch.constraints.GreaterThan(
                noise_floor, transform=torch.exp, inv_transform=torch.log
            )
        )
        empty = torch.zeros(0, 1, dtype=DTYPE)
        self.model = Hyperparameters(likelihood, covar_module).to(DTYPE)
        self.learn_noise = learn_noise
        self.noise_floor = noise_floor
        raw_noise = likelihood.noise_covar.raw_noise
        with torch.no_grad():
            raw_noise.fill_(math.log(1e-3) if learn_noise else math.log(1e-12))
        raw_noise.requires_grad_(learn_noise)
        self._names = [n for n, p in self.model.named_parameters() if p.requires_grad]
        self._params = [p for _, p in self.model.named_parameters() if p.requires_grad]
        with torch.no_grad():
            for name, param in zip(self._names, self._params, strict=True):
                param.clamp_(*self._bounds_of(name, param))
                if default_init and name in default_init:
                    param.fill_(default_init[name])
        self._default = self._vector()
        self._k, self._rows = compile_kernel(self.model.covar_module)
        noise_covar = likelihood.noise_covar
        self._noise = lambda: noise_covar.raw_noise_constraint.transform(noise_covar.raw_noise)
        self._slots: dict[int, slice] = {}
        offset = 0
        for param in self._params:
            self._slots[id(param)] = slice(offset, offset + param.numel())
            offset += param.numel()
        self._priors = [
            (self._slot_of(param), float(mu), float(sd)) for param, mu, sd in log_normal_priors
        ]
        self._fit_on = fit_inputs(self.model.covar_module, self._slot_of)
        self._noise_slot = self._slots.get(id(raw_noise))
        self._fixed_noise = float(self._noise().detach())
        self._set_data(empty, empty[:, 0])
        self._chol: torch.Tensor | None = None
        self._alpha: torch.Tensor | None = None

    # -- hyperparameter vector -------------------------------------------------------------
    def _bounds_of(self, name: str, param: torch.nn.Parameter) -> tuple[float, float]:
        if id(param) in self._bound_overrides:
            return self._bound_overrides[id(param)]
        for key, bounds in _LOG_BOUNDS.items():
            if name.endswith(key):
                return bounds
        raise KeyError(f"no bounds for hyperparameter {name}")  # pragma: no cover

    def _vector(self) -> np.ndarray:
        return np.concatenate([p.detach().reshape(-1).numpy() for p in self._params])

    def _set_vector(self, vec: np.ndarray) -> None:
        offset = 0
        with torch.no_grad():
            for param in self._params:
                size = param.numel()
                param.copy_(torch.as_tensor(vec[offset : offset + size]).reshape(param.shape))
                offset += size

    def _bounds(self) -> list[tuple[float, float]]:
        return [
            self._bounds_of(n, p)
            for n, p in zip(self._names, self._params, strict=True)
            for _ in range(p.numel())
        ]

    def _random_vector(self, rng: np.random.Generator) -> np.ndarray:
        parts = []
        for name, param in zip(self._names, self._params, strict=True):
            if name.endswith("raw_lengthscale"):
                # lengthscales relative to the unit cube, widened with the kernel's dimension
                lo, hi = math.log(0.05), math.log(1.0 * math.sqrt(param.numel()))
            else:
                lo, hi = next(v for k, v in _LOG_INIT_RANGE.items() if name.endswith(k))
            parts.append(rng.uniform(lo, hi, size=param.numel()))
        return np.concatenate(parts)

    def state(self) -> dict[str, list[float]]:
        """The raw (log) hyperparameters, JSON-serialisable: name -> flat list."""
        return {
            n: p.detach().reshape(-1).tolist()
            for n, p in zip(self._names, self._params, strict=True)
        }

    def load_state(self, state: Mapping[str, Sequence[float]]) -> bool:
        """Load hyperparameters saved by ``state()``; returns False (and loads nothing) if the
        names or sizes do not match this model."""
        if set(state) != set(self._names):
            return False
        vec = []
        for name, param in zip(self._names, self._params, strict=True):
            values = list(state[name])
            if len(values) != param.numel():
                return False
            vec.extend(values)
        self._set_vector(np.clip(np.asarray(vec, dtype=float), *np.array(self._bounds()).T))
        return True

    # -- likelihood and fitting --------------------------------------------------------------
    def _slot_of(self, param: torch.Tensor) -> slice:
        if id(param) not in self._slots:
            raise NotImplementedError("GPCore: every kernel hyperparameter must be learned")
        return self._slots[id(param)]

    def _set_data(
        self, z: torch.Tensor, t: torch.Tensor, known_var: torch.Tensor | None = None
    ) -> None:
        self.z, self.t = z.to(DTYPE), t.to(DTYPE)
        self.known_var = _known_variance(known_var, self.t.shape[0])
        self._fit_k: Callable[[np.ndarray], tuple[np.ndarray, Backward]] | None = None  # lazily

    def _kernel_matrix(self, z: torch.Tensor) -> torch.Tensor:
        k = self._k(z, z)
        k = k + self._noise().reshape(()) * torch.eye(z.shape[0], dtype=DTYPE)
        if self.known_var is not None:
            k = k + torch.diag(self.known_var)
        return k

    def _cholesky(self, k: torch.Tensor) -> torch.Tensor:
        # retry with growing jitter if rounding makes K numerically indefinite
        eye = torch.eye(k.shape[0], dtype=DTYPE)
        for extra in (0.0, 1e-8, 1e-6, 1e-4):
            chol, info = torch.linalg.cholesky_ex(k + extra * eye)
            if int(info) == 0:
                return chol
        raise torch.linalg.LinAlgError("kernel matrix is not positive definite")

    def _loss_at(
        self, vec: np.ndarray, *, gradient: bool = True, priors: bool = True
    ) -> tuple[float, np.ndarray | None]:
        """Negative log marginal likelihood (plus the log-normal priors) of the training data
        at raw hyperparameters ``vec``, and its gradient in ``vec``: ``dL/dK = (K^-1 - a a^T)/2``
        with ``a = K^-1 t``, pulled back through the kernel by hand (see ``fit_kernel``).

        Raises:
            LinAlgError: if the kernel matrix is not positive definite even with added jitter.
        """
        if self._fit_k is None:  # the data's squared differences, once per data set
            self._fit_k = self._fit_on(self.z.numpy())
        k, back = self._fit_k(vec)
        t = self.t.numpy()
        n = t.shape[0]
        noise = self._fixed_noise
        if self._noise_slot is not None:
            noise = self.noise_floor + math.exp(vec[self._noise_slot][0])
        known = self.known_var.numpy() if self.known_var is not None else None
        for extra in (0.0, 1e-8, 1e-6, 1e-4):  # as in _cholesky
            a = k.copy()
            a.flat[:: n + 1] += noise + extra
            if known is not None:  # a constant of the fit: dL/dK above covers it
                a.flat[:: n + 1] += known
            chol, info = lapack.dpotrf(a, lower=1, clean=1, overwrite_a=1)
            if info == 0:
                break
        else:
            raise torch.linalg.LinAlgError("kernel matrix is not positive definite")
        alpha, _ = lapack.dpotrs(chol, t, lower=1)
        loss = 0.5 * float(t @ alpha) + float(np.log(np.diagonal(chol)).sum())
        loss += 0.5 * n * math.log(2 * math.pi)
        if priors:
            for slot, mu, sd in self._priors:
                loss += 0.5 * float((((vec[slot] - mu) / sd) ** 2).sum())
        if not gradient:
            return loss, None
        k_inv, _ = lapack.dpotri(chol, lower=1)
        k_inv = np.tril(k_inv) + np.tril(k_inv, -1).T
        g = 0.5 * (k_inv - np.outer(alpha, alpha))
        grad = np.zeros_like(vec)
        back(g, grad)
        if self._noise_slot is not None:
            grad[self._noise_slot] += np.trace(g) * (noise - self.noise_floor)
        if priors:
            for slot, mu, sd in self._priors:
                grad[slot] += (vec[slot] - mu) / sd**2
        return loss, grad

    def negative_mll(self) -> float:
        """Negative exact log marginal likelihood of the training data at the current
        hyperparameters."""
        return self._loss_at(self._vector(), gradient=False, priors=False)[0]

    def loss(self) -> float:
        """What the fit minimises: the negative log marginal likelihood plus the priors."""
        return self._loss_at(self._vector(), gradient=False)[0]

    def _objective(self, vec: np.ndarray) -> tuple[float, np.ndarray]:
        try:
            loss, grad = self._loss_at(vec)
        except torch.linalg.LinAlgError:
            return 1e25, np.zeros_like(vec)
        if not np.isfinite(grad).all() or not math.isfinite(loss):
            return 1e25, np.zeros_like(vec)
        return loss, grad

    def fit(
        self,
        z: torch.Tensor,
        t: torch.Tensor,
        *,
        known_var: torch.Tensor | None = None,
        rng: np.random.Generator,
        restarts: int = 3,
        warm_start: Mapping[str, Sequence[float]] | None = None,
        maxiter: int = 200,
        ftol: float = 1e-6,
        optimize: bool = True,
    ) -> float:
        """Set the data and fit the hyperparameters by multi-start L-BFGS-B on the exact MLL.

        Starts: the warm start if given and compatible, the default initial values (unless
        a warm start is the only start, ``restarts == 0``), and the ``restarts`` most likely
        of ``SCREEN_FACTOR * restarts`` random draws from ``rng``. The best final likelihood
        wins. A warm start from the previous fit typically converges in a handful of
        iterations; but it can also hold a fit in a basin the data have left (a chain of
        warm starts never sees the default start again), so a multi-start fit keeps that
        start too.

        Args:
            z: ``n x q`` scaled inputs.
            t: ``n`` standardised targets.
            known_var: ``n`` known noise variances (standardised units, >= 0), or None.
            rng: Generator for the random starts.
            restarts: Number of random starts.
            warm_start: Hyperparameters from a previous fit (``state()``).
            maxiter: L-BFGS-B iterations per start.
            ftol: L-BFGS-B relative tolerance on the likelihood.
            optimize: False to take the warm start's hyperparameters as they are (no fit).

        Returns:
            The best negative log marginal likelihood.
        """
        self._set_data(z, t, known_var)
        starts: list[np.ndarray] = []
        if warm_start is not None and self.load_state(warm_start):
            if not optimize:
                self.condition(self.z, self.t, self.known_var)
                return self.loss()
            starts.append(self._vector())
            if restarts > 0:
                starts.append(self._default)
        else:
            starts.append(self._default)
        bounds = self._bounds()
        if restarts > 0:
            starts.extend(self._screened_starts(rng, restarts, bounds))
        with single_threaded_blas():
            best_vec, best_loss = self._multistart(starts, bounds, maxiter, ftol)
        self._set_vector(best_vec)
        self.condition(self.z, self.t, self.known_var)
        return best_loss

    def _screened_starts(
        self, rng: np.random.Generator, restarts: int, bounds: list[tuple[float, float]]
    ) -> list[np.ndarray]:
        """The ``restarts`` best of ``SCREEN_FACTOR * restarts`` random hyperparameter draws,
        ranked by the likelihood alone (no gradients: cheap), so that the L-BFGS-B runs start
        in good basins rather than wherever a single draw lands."""
        lo, hi = np.array(bounds).T
        draws = [np.clip(self._random_vector(rng), lo, hi) for _ in range(SCREEN_FACTOR * restarts)]
        scores = []
        for vec in draws:
            try:
                scores.append(self._loss_at(vec, gradient=False)[0])
            except torch.linalg.LinAlgError:
                scores.append(math.inf)
        order = np.argsort(scores, kind="stable")[:restarts]
        return [draws[i] for i in order]

    def _multistart(
        self, starts: list[np.ndarray], bounds: list[tuple[float, float]], maxiter: int, ftol: float
    ) -> tuple[np.ndarray, float]:
        best_vec, best_loss = starts[0], math.inf
        for start in starts:
            start = np.clip(start, *np.array(bounds).T)
            res = minimize(
                self._objective,
                start,
                jac=True,
                method="L-BFGS-B",
                bounds=bounds,
                options={"maxiter": maxiter, "ftol": ftol},
            )
            if res.fun < best_loss:
                best_vec, best_loss = res.x, float(res.fun)
        return best_vec, best_loss

    def condition(
        self, z: torch.Tensor, t: torch.Tensor, known_var: torch.Tensor | None = None
    ) -> None:
        """Use data ``(z, t)`` (and their known noise variances ``known_var``, ``n`` or None)
        with the current hyperparameters (no refit): cache the factor."""
        self._set_data(z, t, known_var)
        with torch.no_grad():
            self._chol = self._cholesky(self._kernel_matrix(self.z))
            self._alpha = torch.cholesky_solve(self.t[:, None], self._chol)[:, 0]

    def predict(self, zq: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Latent posterior mean and variance at ``zq`` (``m x q``), differentiable in ``zq``.

        For a fixed-jitter (deterministic) model the jitter is taken off the variance, so an
        observed point has (numerically) zero variance. A known noise variance is not taken
        off: it is real uncertainty, so a point observed with noise keeps a variance between
        zero and its noise variance (the latent function's, not a new observation's).

        Returns:
            ``(mean, var)``, each of shape ``m``, in standardised units.
        """
        if self._chol is None or self._alpha is None:
            raise RuntimeError("GPCore.predict called before fit() or condition()")
        k_star = self._k(zq, self.z)
        mean = k_star @ self._alpha
        v = torch.linalg.solve_triangular(self._chol, k_star.T, upper=False)
        prior_var = self._rows(zq, zq)
        var = prior_var - (v * v).sum(0)
        if not self.learn_noise:
            # For deterministic data the jitter is a numerical device, not uncertainty: without
            # this, an observed point keeps a std of sqrt(jitter), which MFUCB's gamma would
            # amplify into a spurious preference for re-evaluating known low-fidelity points.
            var = var - self.noise_floor
        return mean, var.clamp_min(VAR_FLOOR)


def _known_variance(known_var: torch.Tensor | None, n: int) -> torch.Tensor | None:
    """``known_var`` as an ``n`` float64 tensor, checked (finite, >= 0); None stays None."""
    if known_var is None:
        return None
    v = torch.as_tensor(known_var, dtype=DTYPE).reshape(-1)
    if v.shape[0] != n or not bool(torch.isfinite(v).all()) or bool((v < 0).any()):
        raise ValueError(
            f"GPCore: known_var must be {n} finite variances >= 0 (one per point), got "
            f"{v.shape[0]} values, min {float(v.min()) if v.numel() else 'n/a'}"
        )
    return v


class BoxScaler:
    """Affine map of a box ``[lower, upper]`` to the unit cube (and back)."""

    def __init__(self, lower: Sequence[float], upper: Sequence[float]) -> None:
        self.lower = torch.as_tensor(np.asarray(lower, dtype=float), dtype=DTYPE)
        self.span = torch.as_tensor(np.asarray(upper, dtype=float), dtype=DTYPE) - self.lower
        if not bool((self.span > 0).all()):
            raise ValueError(
                f"BoxScaler: every upper bound must exceed its lower bound, got {lower}, {upper}"
            )

    @classmethod
    def from_data(cls, xs: Sequence[np.ndarray]) -> BoxScaler:
        """The bounding box of all points (widened where a column is constant)."""
        allx = np.concatenate([np.asarray(x, dtype=float) for x in xs], axis=0)
        lo, hi = allx.min(axis=0), allx.max(axis=0)
        pad = np.where(hi > lo, 0.0, 0.5)
        return cls(lo - pad, hi + pad)

    def to_unit(self, x: torch.Tensor) -> torch.Tensor:
        """``n x d`` points in the box -> unit cube."""
        return (x - self.lower) / self.span


def as_inputs(x: Any, d: int | None, where: str) -> np.ndarray:
    """Validate an ``n x d`` input array (a 1-D array is read as ``n x 1``)."""
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ValueError(f"{where}: expected an (n, d) array, got shape {arr.shape}")
    if d is not None and arr.shape[1] != d:
        raise ValueError(f"{where}: expected {d} columns, got {arr.shape[1]}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{where}: inputs must be finite")
    return arr


def as_targets(y: Any, n: int, where: str) -> np.ndarray:
    """Validate an ``n`` target vector."""
    arr = np.asarray(y, dtype=float).reshape(-1)
    if arr.shape[0] != n:
        raise ValueError(f"{where}: expected {n} values (one per input row), got {arr.shape[0]}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{where}: targets must be finite")
    return arr


class Standardizer:
    """``y -> (y - mean) / std`` with the statistics of the data it was built from."""

    def __init__(self, y: np.ndarray) -> None:
        self.mean = float(np.mean(y))
        std = float(np.std(y))
        self.std = std if std > 1e-12 * max(1.0, abs(self.mean)) else 1.0

    def forward(self, y: np.ndarray) -> torch.Tensor:
        """Standardise ``y`` (numpy) into a float64 tensor."""
        return torch.as_tensor((np.asarray(y, dtype=float) - self.mean) / self.std, dtype=DTYPE)


def known_variance(noise: Any, n: int, y_std: float, where: str) -> torch.Tensor | None:
    """Known noise standard deviations ``noise`` (``n``, ``y`` units; None: none known) as
    the standardised variances ``(noise / y_std)^2`` that :class:`GPCore` adds to its kernel
    matrix's diagonal. All zeros (no point has a known noise) gives None, so that nothing is
    added and deterministic data keep their numbers exactly."""
    if noise is None:
        return None
    sd = np.asarray(noise, dtype=float).reshape(-1)
    if sd.shape[0] != n or not np.isfinite(sd).all() or (sd < 0).any():
        raise ValueError(
            f"{where}: expected {n} finite noise standard deviations >= 0 (one per point, "
            f"y units), got {sd.shape[0]} values {sd.tolist()[:5]}"
        )
    if not sd.any():
        return None
    return torch.as_tensor((sd / y_std) ** 2, dtype=DTYPE)


def noise_floor(noise: float | None, y_std: float) -> tuple[float, bool]:
    """Noise-variance floor (standardised units) and whether to learn the noise.

    Args:
        noise: None for a deterministic evaluator, else the noise standard deviation in ``y`` units.
        y_std: Standard deviation used to standardise ``y``.
    """
    if noise is None:
        return JITTER, False
    return max(JITTER, (noise / y_std) ** 2), True


def check_mirror(
    mirror: Sequence[int] | None,
    bounds: tuple[Sequence[float], Sequence[float]] | None,
    where: str,
) -> tuple[int, ...] | None:
    """``mirror`` (:class:`MirrorKernel`'s ``perm``) checked against the input box: an
    involution of its columns that maps the box onto itself (``lower[perm[j]] =
    -upper[j]``), so that the mirror of the unit cube is ``z -> 1 - z`` permuted."""
    if mirror is None:
        return None
    perm = tuple(int(c) for c in mirror)
    if bounds is None:
        raise ValueError(f"{where}: a mirror symmetry needs the input box (bounds)")
    lower, upper = (np.asarray(b, dtype=float) for b in bounds)
    if sorted(perm) != list(range(lower.size)) or any(perm[c] != j for j, c in enumerate(perm)):
        raise ValueError(
            f"{where}: mirror must be an involution of the {lower.size} inputs, got {perm}"
        )
    if not np.allclose(lower[list(perm)], -upper, rtol=0.0, atol=1e-9):
        raise ValueError(
            f"{where}: the mirror {perm} does not map the box {lower.tolist()} .. "
            f"{upper.tolist()} onto itself"
        )
    return perm


class GP:
    """Single-fidelity exact GP surrogate (ARD kernel, standardised outputs).

    Args:
        kernel: ``"matern52"`` or ``"rbf"``.
        noise: None (deterministic; fixed jitter) or the noise standard deviation in ``y`` units
            (floor of a learned noise). Noise known per point goes to ``fit`` instead.
        bounds: ``(lower, upper)`` of the input box; None takes the data's bounding box.
        restarts: Random restarts of the hyperparameter fit (besides the default/warm starts).
        seed: Seed of the random restarts.
        mirror: A mirror symmetry of the function (:class:`MirrorKernel`): ``perm``, the
            input map of ``x'[perm[j]] = -x[j]``, under which it is unchanged; needs
            ``bounds`` that the map takes onto themselves.

    ``fit`` takes ``(X, y)`` arrays or one-element lists ``([X], [y])`` like NARGP, and
    optionally each point's known noise standard deviation (``known_noise``, the same form).
    """

    n_levels = 1

    def __init__(
        self,
        kernel: str = "matern52",
        noise: float | None = None,
        bounds: tuple[Sequence[float], Sequence[float]] | None = None,
        restarts: int = 3,
        seed: int = 0,
        mirror: Sequence[int] | None = None,
    ) -> None:
        base_kernel(kernel, [0])  # validates the name early
        self.kernel = kernel
        self.noise = noise
        self.bounds = bounds
        self.restarts = restarts
        self.seed = seed
        self.mirror = check_mirror(mirror, bounds, "GP")
        self._core: GPCore | None = None
        self._scaler: BoxScaler | None = None
        self._std: Standardizer | None = None

    @staticmethod
    def _single(xs: Any, ys: Any, known_noise: Any = None) -> tuple[Any, Any, Any]:
        if isinstance(xs, list | tuple):
            if len(xs) != 1 or not isinstance(ys, list | tuple) or len(ys) != 1:
                raise ValueError("GP.fit: expected arrays (X, y) or one-element lists ([X], [y])")
            if isinstance(known_noise, list | tuple):
                if len(known_noise) != 1:
                    raise ValueError("GP.fit: known_noise must be one array like y, or [array]")
                known_noise = known_noise[0]
            return xs[0], ys[0], known_noise
        return xs, ys, known_noise

    def fit(
        self,
        xs: Any,
        ys: Any,
        *,
        known_noise: Any = None,
        warm_start: Mapping[str, Any] | None = None,
        restarts: int | None = None,
        rng: np.random.Generator | None = None,
        optimize: bool = True,
    ) -> GP:
        """Fit to ``X`` (``n x d``, any box) and ``y`` (``n``); returns self.

        ``known_noise`` (``n``, ``y`` units, 0 where none is known; None: no point has one)
        is each observation's known noise standard deviation. ``warm_start`` (a
        ``state_dict()``) starts the hyperparameter fit; with ``optimize=False`` its
        hyperparameters are used as they are.
        """
        x, y, known_noise = self._single(xs, ys, known_noise)
        x = as_inputs(x, None, "GP.fit X")
        y = as_targets(y, x.shape[0], "GP.fit y")
        self._scaler = (
            BoxScaler(*self.bounds) if self.bounds is not None else BoxScaler.from_data([x])
        )
        self._std = Standardizer(y)
        floor, learn = noise_floor(self.noise, self._std.std)
        covar = scaled(base_kernel(self.kernel, range(x.shape[1])))
        if self.mirror is not None:
            covar = MirrorKernel(covar, self.mirror)
        self._core = GPCore(covar, floor, learn)
        self._core.fit(
            self._scaler.to_unit(torch.as_tensor(x, dtype=DTYPE)),
            self._std.forward(y),
            known_var=known_variance(known_noise, x.shape[0], self._std.std, "GP.fit known_noise"),
            rng=rng if rng is not None else np.random.default_rng(self.seed),
            restarts=self.restarts if restarts is None else restarts,
            warm_start=(warm_start or {}).get("levels", [None])[0] if warm_start else None,
            optimize=optimize,
        )
        return self

    def condition(self, xs: Any, ys: Any, known_noise: Any = None) -> GP:
        """Replace the data (and their known noise, as in ``fit``), keeping hyperparameters
        and scalings (for fantasies)."""
        core, scaler, std = self._fitted()
        x, y, known_noise = self._single(xs, ys, known_noise)
        x = as_inputs(x, scaler.lower.numel(), "GP.condition X")
        y = as_targets(y, x.shape[0], "GP.condition y")
        core.condition(
            scaler.to_unit(torch.as_tensor(x, dtype=DTYPE)),
            std.forward(y),
            known_variance(known_noise, x.shape[0], std.std, "GP.condition known_noise"),
        )
        return self

    def _fitted(self) -> tuple[GPCore, BoxScaler, Standardizer]:
        if self._core is None or self._scaler is None or self._std is None:
            raise RuntimeError("GP: call fit() before predicting")
        return self._core, self._scaler, self._std

    def posterior(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Differentiable posterior at ``x`` (``n x d`` tensor, original units).

        Returns:
            ``(mean, std)``, each ``n x 1`` (one column per level), in ``y`` units.
        """
        core, scaler, std = self._fitted()
        mean, var = core.predict(scaler.to_unit(x))
        return (mean * std.std + std.mean)[:, None], (var.sqrt() * std.std)[:, None]

    def predict(self, x: Any, level: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and standard deviation (numpy ``(n,)`` each) at ``x`` (``n x d``)."""
        if level not in (None, 0, -1):
            raise ValueError(f"GP.predict: a GP has one level; got level={level}")
        _, scaler, _ = self._fitted()
        xt = torch.as_tensor(as_inputs(x, scaler.lower.numel(), "GP.predict X"), dtype=DTYPE)
        with torch.no_grad():
            mean, sd = self.posterior(xt)
        return mean[:, 0].numpy(), sd[:, 0].numpy()

    def state_dict(self) -> dict[str, Any]:
        """Fitted hyperparameters (JSON-serialisable), for warm starts."""
        core, _, _ = self._fitted()
        return {"levels": [core.state()]}
