"""The mirror-symmetric kernel (``service.engine.gp.MirrorKernel``) and the surrogates on it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from service.engine.gp import GP, MirrorKernel, base_kernel, compile_kernel, scaled
from service.engine.nargp import NARGP

from .test_surrogates import _check_likelihood_and_gradient

pytestmark = pytest.mark.unit


def _random_lengthscales(kernel):
    torch.manual_seed(1)
    for module in kernel.modules():
        if hasattr(module, "raw_lengthscale"):
            module.raw_lengthscale.data = torch.randn_like(module.raw_lengthscale)
    return kernel


@pytest.mark.parametrize("kind", ["rbf", "matern52"])
@pytest.mark.parametrize("perm", [(0, 1, 2), (1, 0, 2)])
def test_compiled_mirror_kernel_matches_gpytorch(kind, perm):
    """On 3 yaw inputs and one lower-level output column: the compiled kernel and its rows
    equal GPyTorch's evaluation of the module, and the kernel is unchanged by the mirror."""
    inner = scaled(base_kernel(kind, range(3)) * base_kernel(kind, [3]), 1.3) + scaled(
        base_kernel(kind, range(3)), 0.2
    )
    kernel = _random_lengthscales(MirrorKernel(inner, perm).double())
    x1 = torch.rand(9, 4, dtype=torch.float64)
    x2 = torch.rand(6, 4, dtype=torch.float64)
    k, rows = compile_kernel(kernel)
    assert torch.allclose(k(x1, x2), kernel(x1, x2).to_dense(), atol=1e-12)
    assert torch.allclose(rows(x1, x1), kernel(x1, diag=True), atol=1e-12)
    assert torch.allclose(rows(x1[:6], x2), torch.diagonal(kernel(x1[:6], x2).to_dense()))
    t1 = kernel.reflect(x1)
    assert torch.allclose(t1[:, list(perm)], 1.0 - x1[:, :3])
    assert torch.equal(t1[:, 3], x1[:, 3])
    assert torch.allclose(k(t1, x2), k(x1, x2), atol=1e-12)  # f(Tz) = f(z) for every sample
    assert torch.linalg.eigvalsh(k(x1, x1)).min() > -1e-10


def test_mirror_kernel_rejects_a_map_that_is_not_an_involution():
    with pytest.raises(ValueError, match="its own inverse"):
        MirrorKernel(scaled(base_kernel("rbf", range(3))), (1, 2, 0))
    with pytest.raises(ValueError, match="onto itself"):
        GP(bounds=([-30.0, -20.0], [30.0, 30.0]), mirror=(0, 1))
    with pytest.raises(ValueError, match="needs the input box"):
        GP(mirror=(0,))


def _symmetric(x):  # f(-x) = f(x), its peak off the mirror line at |x_1| = 15
    return np.exp(-(((np.abs(x[:, 0]) - 15.0) / 8.0) ** 2)) * np.cos(x[:, 1] / 25.0)


@pytest.mark.parametrize("perm", [(0, 1), (1, 0)])
def test_mirror_gp_likelihood_and_gradient_equal_gpytorch(perm):
    """Both maps: every input on the mirror line (x -> -x), and two turbines that are each
    other's image (x_1 <-> -x_2, where the ARD lengthscales make the permuted term differ)."""
    rng = np.random.default_rng(5)
    x = rng.uniform(-40, 40, (20, 2))
    bounds = ([-40.0, -40.0], [40.0, 40.0])
    y = _symmetric(x) if perm == (0, 1) else np.exp(-(((x[:, 0] - x[:, 1]) / 30.0) ** 2))
    core = GP(noise=0.02, bounds=bounds, mirror=perm).fit(x, y)._core
    fitted = core._vector()
    # the second fit ends with its noise at the floor, where the loss is most sensitive to
    # the noise (dL/ds2 ~ n / 2 s2 ~ 3500): the kernels agree to 2e-15, the losses to 3e-8
    _check_likelihood_and_gradient(core, fitted, rtol=1e-8 if perm == (0, 1) else 1e-7)
    _check_likelihood_and_gradient(core, fitted + rng.normal(0.0, 0.5, fitted.shape))


def test_mirror_nargp_level_likelihood_gradient_equals_gpytorch():
    rng = np.random.default_rng(8)
    bounds = ([-40.0, -40.0], [40.0, 40.0])
    x_lo = rng.uniform(-40.0, 40.0, (16, 2))
    x_hi = x_lo[:7]
    model = NARGP(seed=0, bounds=bounds, mirror=(1, 0), restarts=0)
    low = np.cos((x_lo[:, 0] + x_lo[:, 1]) / 20.0)  # f(x_1, x_2) = f(-x_2, -x_1)
    high = np.cos((x_hi[:, 0] + x_hi[:, 1]) / 20.0) ** 2
    model.fit([x_lo, x_hi], [low, high])
    core = model._cores[1]
    vec = core._vector() + rng.normal(0.0, 0.3, core._vector().shape)
    _check_likelihood_and_gradient(core, vec, rtol=1e-6)


def test_mirror_gp_is_symmetric_and_learns_from_the_image():
    """Points on one side only: the mirror GP predicts the other side exactly as it predicts
    its own (the plain GP, far worse there)."""
    rng = np.random.default_rng(6)
    bounds = ([-40.0, -40.0], [40.0, 40.0])
    x = rng.uniform(0.0, 40.0, (24, 2))
    y = _symmetric(x)
    test = rng.uniform(-40.0, 0.0, (200, 2))
    mirror = GP(bounds=bounds, mirror=(0, 1), seed=0).fit(x, y)
    plain = GP(bounds=bounds, seed=0).fit(x, y)
    m_test, s_test = mirror.predict(test)
    m_image, s_image = mirror.predict(-test)
    assert np.allclose(m_test, m_image, atol=1e-9) and np.allclose(s_test, s_image, atol=1e-9)
    err_mirror = np.sqrt(np.mean((m_test - _symmetric(test)) ** 2))
    err_plain = np.sqrt(np.mean((plain.predict(test)[0] - _symmetric(test)) ** 2))
    err_own = np.sqrt(np.mean((plain.predict(-test)[0] - _symmetric(test)) ** 2))
    assert err_mirror < 0.3 * err_plain and err_mirror < 2.0 * err_own, (
        err_mirror,
        err_plain,
        err_own,
    )


def test_mirror_nargp_levels_are_symmetric():
    rng = np.random.default_rng(7)
    bounds = ([-40.0], [40.0])
    x_lo = rng.uniform(-40.0, 40.0, (12, 1))
    x_hi = x_lo[:5]

    def low(x):
        return np.cos(x[:, 0] / 12.0)

    model = NARGP(seed=0, bounds=bounds, mirror=(0,), restarts=0)
    model.fit([x_lo, x_hi], [low(x_lo), 1.5 * low(x_hi) + 0.01 * x_hi[:, 0] ** 2 / 40])
    grid = np.linspace(-40.0, 40.0, 41)[:, None]
    for level in (0, 1):
        mean, sd = model.predict(grid, level=level)
        assert np.allclose(mean, mean[::-1], atol=1e-9) and np.allclose(sd, sd[::-1], atol=1e-9)
