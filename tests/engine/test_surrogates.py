from __future__ import annotations

import numpy as np
import pytest
import torch

from service.engine.gp import GP, base_kernel, compile_kernel, scaled
from service.engine.nargp import NARGP

pytestmark = pytest.mark.unit


def perdikaris(n_low: int = 50, n_high: int = 14, seed: int = 0):
    """Perdikaris et al. (2017) pair: f_l = sin(8 pi x), f_h = (x - sqrt 2) f_l^2, nested."""
    rng = np.random.default_rng(seed)
    x_lo = rng.uniform(0.0, 1.0, (n_low, 1))
    x_hi = x_lo[rng.permutation(n_low)[:n_high]]

    def f_low(x):
        return np.sin(8 * np.pi * x[:, 0])

    def f_high(x):
        return (x[:, 0] - np.sqrt(2.0)) * f_low(x) ** 2

    return x_lo, x_hi, f_low, f_high


def rel_l2(pred, truth):
    return float(np.linalg.norm(pred - truth) / np.linalg.norm(truth))


@pytest.mark.parametrize("kind", ["rbf", "matern52"])
def test_compiled_kernel_matches_gpytorch(kind):
    torch.manual_seed(0)
    kernel = scaled(base_kernel(kind, range(3)) * base_kernel(kind, [3]), 1.7) + scaled(
        base_kernel(kind, range(3)), 0.2
    )
    kernel = kernel.double()
    for module in kernel.modules():
        if hasattr(module, "raw_lengthscale"):
            module.raw_lengthscale.data = torch.randn_like(module.raw_lengthscale)
    x1 = torch.rand(9, 4, dtype=torch.float64)
    x2 = torch.rand(6, 4, dtype=torch.float64)
    k, diag = compile_kernel(kernel)
    assert torch.allclose(k(x1, x2), kernel(x1, x2).to_dense(), atol=1e-12)
    assert torch.allclose(k(x1, x1), kernel(x1, x1).to_dense(), atol=1e-12)
    assert torch.allclose(diag(x1, x1), kernel(x1, diag=True), atol=1e-12)
    # non-contiguous active dims take the fancy-indexing path
    odd = scaled(base_kernel(kind, [0, 2]), 0.7).double()
    k_odd, _ = compile_kernel(odd)
    assert torch.allclose(k_odd(x1, x2), odd(x1, x2).to_dense(), atol=1e-12)


def _gpytorch_negative_mll(core):
    """GPyTorch's own zero-mean exact GP and marginal likelihood on ``core``'s modules and data
    (a scalar tensor, differentiable in the raw hyperparameters)."""
    import gpytorch

    class Reference(gpytorch.models.ExactGP):
        def forward(self, z):
            return gpytorch.distributions.MultivariateNormal(
                gpytorch.means.ZeroMean()(z), core.model.covar_module(z)
            )

    reference = Reference(core.z, core.t, core.model.likelihood)
    reference.train()
    mll = gpytorch.mlls.ExactMarginalLogLikelihood(core.model.likelihood, reference)
    return -mll(reference(core.z), core.t) * core.t.numel()


def _check_likelihood_and_gradient(core, vec, rtol=1e-8):
    """Our negative log marginal likelihood and its analytic gradient at raw hyperparameters
    ``vec`` against GPyTorch's likelihood differentiated by autograd, to ``rtol`` of the
    likelihood's size (rounding grows with the kernel matrix's condition number)."""
    core._set_vector(vec)
    for param in core._params:
        param.grad = None
    theirs = _gpytorch_negative_mll(core)
    theirs.backward()
    their_grad = np.concatenate([p.grad.reshape(-1).numpy() for p in core._params])
    ours, our_grad = core._loss_at(vec, priors=False)
    scale = max(1.0, abs(ours))
    assert abs(theirs.item() - ours) < rtol * scale
    assert core.negative_mll() == pytest.approx(ours, rel=1e-12)
    assert np.allclose(our_grad, their_grad, rtol=100 * rtol, atol=100 * rtol * scale)


def test_likelihood_and_gradient_equal_gpytorch_exact_marginal_likelihood():
    rng = np.random.default_rng(3)
    x = rng.uniform(-40, 40, (25, 3))
    y = np.sin(x[:, 0] / 9) + 0.3 * np.cos(x[:, 1] / 7) * x[:, 2] / 40
    core = GP(kernel="matern52", noise=0.05).fit(x, y)._core  # learned noise
    fitted = core._vector()
    _check_likelihood_and_gradient(core, fitted)
    _check_likelihood_and_gradient(core, fitted + rng.normal(0.0, 0.5, fitted.shape))


@pytest.mark.parametrize("kind", ["rbf", "matern52"])
def test_nargp_level_likelihood_gradient_equals_gpytorch(kind):
    """The upper level's kernel (scale * product + scale, fixed jitter or learned nugget), and
    the prior on k_f's lengthscale adds its own term to the loss and the gradient."""
    from service.engine.nargp import CROSS_LENGTHSCALE_PRIOR

    rng = np.random.default_rng(4)
    x_lo = rng.uniform(size=(30, 3))
    x_hi = x_lo[:10]

    def low(x):
        return np.sin(4 * x[:, 0]) + x[:, 1] * x[:, 2]

    for nugget in (False, True):
        model = NARGP(seed=0, kernel=kind, nugget=nugget, restarts=0)
        model.fit([x_lo, x_hi], [low(x_lo), low(x_hi) ** 2 + x_hi[:, 0]])
        core = model._cores[1]
        vec = core._vector() + rng.normal(0.0, 0.3, core._vector().shape)
        # with deterministic data (jitter 1e-6) K's condition number is ~1e10 here
        _check_likelihood_and_gradient(core, vec, rtol=1e-6)
        k_f = core.model.covar_module.kernels[0].base_kernel.kernels[1]
        slot = core._slot_of(k_f.raw_lengthscale)
        mu, sd = CROSS_LENGTHSCALE_PRIOR
        with_prior, grad_with = core._loss_at(vec)
        without, grad_without = core._loss_at(vec, priors=False)
        assert with_prior - without == pytest.approx(0.5 * ((vec[slot][0] - mu) / sd) ** 2)
        assert grad_with[slot][0] - grad_without[slot][0] == pytest.approx(
            (vec[slot][0] - mu) / sd**2
        )


def test_gp_interpolates_and_is_uncertain_away_from_data():
    x = np.linspace(-40, 40, 9)[:, None]
    y = 5e6 + 1e5 * np.sin(x[:, 0] / 10.0)  # W-scale outputs: standardisation matters
    gp = GP(kernel="matern52", bounds=((-40.0,), (40.0,))).fit(x, y)
    mean, std = gp.predict(x)
    assert np.allclose(mean, y, rtol=0, atol=1e-3 * 1e5)
    assert (std < 1e-3 * 1e5).all()
    _, std_mid = gp.predict(np.array([[-35.0]]))
    assert std_mid[0] > 10 * std.max()
    # one-element lists are accepted too (the NARGP call shape)
    mean2, _ = GP(kernel="matern52", bounds=((-40.0,), (40.0,))).fit([x], [y]).predict(x)
    assert np.allclose(mean, mean2)


def test_gp_learns_noise_when_told_the_evaluator_is_noisy():
    rng = np.random.default_rng(1)
    x = rng.uniform(0, 1, (40, 1))
    y = np.sin(6 * x[:, 0]) + 0.1 * rng.standard_normal(40)
    gp = GP(noise=0.01).fit(x, y)
    noise_var = float(gp._core.model.likelihood.noise.item()) * gp._std.std**2
    assert 0.003 < noise_var < 0.03  # the true noise variance is 0.01
    mean, _ = gp.predict(x)
    assert np.abs(mean - y).max() > 0.05  # smooths instead of interpolating the noise


def test_warm_start_state_roundtrip():
    x = np.linspace(0, 1, 12)[:, None]
    y = np.cos(5 * x[:, 0])
    gp = GP(kernel="rbf").fit(x, y)
    state = gp.state_dict()
    warm = GP(kernel="rbf").fit(x, y, warm_start=state, restarts=0)
    for name, value in state["levels"][0].items():
        assert np.allclose(warm.state_dict()["levels"][0][name], value, atol=1e-3)


def test_nargp_beats_high_fidelity_gp_on_perdikaris_pair():
    x_lo, x_hi, f_low, f_high = perdikaris()
    x_test = np.linspace(0, 1, 1000)[:, None]
    model = NARGP(seed=0).fit([x_lo, x_hi], [f_low(x_lo), f_high(x_hi)])
    mean, std = model.predict(x_test)
    err_mf = rel_l2(mean, f_high(x_test))
    err_hf = rel_l2(GP(kernel="rbf").fit(x_hi, f_high(x_hi)).predict(x_test)[0], f_high(x_test))
    assert err_mf < 0.1, err_mf
    assert err_hf > 0.3, err_hf
    assert err_mf < 0.25 * err_hf
    mean_lo, _ = model.predict(x_test, level=0)
    assert rel_l2(mean_lo, f_low(x_test)) < 0.01
    assert std.shape == (1000,) and (std >= 0).all()
    with pytest.raises(ValueError, match="level must be in 0..1"):
        model.predict(x_test, level=2)


def test_nargp_three_levels_and_exact_gradients():
    rng = np.random.default_rng(2)
    xs = [rng.uniform(-2, 2, (n, 2)) for n in (40, 20, 8)]
    funcs = [
        lambda x: np.sin(x[:, 0]) + x[:, 1],
        lambda x: np.sin(x[:, 0]) ** 2 + x[:, 1],
        lambda x: np.sin(x[:, 0]) ** 2 + 1.2 * x[:, 1] + 0.1 * x[:, 0],
    ]
    model = NARGP(seed=0, kernel="matern52", restarts=1).fit(
        xs, [f(x) for f, x in zip(funcs, xs, strict=True)]
    )
    assert model.n_levels == 3
    x0 = torch.tensor([[0.3, -0.7], [1.1, 0.4]], dtype=torch.float64, requires_grad=True)
    mean, std = model.posterior(x0)
    assert mean.shape == (2, 3) and std.shape == (2, 3)
    objective = (mean[:, -1] + 2.0 * std[:, 0]).sum()
    (grad,) = torch.autograd.grad(objective, x0)
    eps = 1e-4  # central differences; smaller steps drown in rounding
    for i in range(2):
        for j in range(2):
            bump = torch.zeros_like(x0)
            bump[i, j] = eps
            with torch.no_grad():
                up = model.posterior(x0 + bump)
                dn = model.posterior(x0 - bump)
            fd = (
                (up[0][:, -1] + 2 * up[1][:, 0]).sum() - (dn[0][:, -1] + 2 * dn[1][:, 0]).sum()
            ) / (2 * eps)
            assert abs(grad[i, j].item() - fd.item()) < 1e-5 * max(1.0, abs(fd.item()))


def test_nargp_rejects_mismatched_data():
    with pytest.raises(ValueError, match="expected the same number"):
        NARGP().fit([np.zeros((3, 1))], [np.zeros(3), np.zeros(2)])
    with pytest.raises(ValueError, match=r"y_0: expected 3 values"):
        NARGP().fit([np.zeros((3, 1)), np.ones((2, 1))], [np.zeros(4), np.zeros(2)])


def test_nargp_scale_kernel_may_become_constant_in_x():
    """The Kennedy-O'Hagan limit (rho constant in x) is reachable: k_rho's lengthscales may go
    past the default bound of 1e2, and they do when the high fidelity is an exact multiple of
    the low one (5 HF points in 8-D, as in Borehole)."""
    from service.engine.nargp import RHO_LENGTHSCALE_MAX

    rng = np.random.default_rng(0)
    x_lo = rng.uniform(size=(60, 8))
    x_hi = x_lo[:5]

    def low(x):
        return np.sin(3 * x[:, 0]) + x[:, 1] ** 2 + 0.5 * x[:, 2] * x[:, 3]

    model = NARGP(seed=0).fit([x_lo, x_hi], [low(x_lo), 2.0 * low(x_hi)])
    core = model._cores[1]
    k_rho = core.model.covar_module.kernels[0].base_kernel.kernels[0]
    assert np.isclose(
        np.exp(core._bounds_of("k_rho", k_rho.raw_lengthscale)[1]), RHO_LENGTHSCALE_MAX
    )
    assert float(k_rho.lengthscale.detach().min()) > 100.0  # rho(x) is (nearly) constant
    x_test = rng.uniform(size=(500, 8))
    mean, _ = model.predict(x_test)
    truth = 2.0 * low(x_test)
    assert np.linalg.norm(mean - truth) / np.linalg.norm(truth) < 0.05
