"""Known per-point noise (an LES run's paired standard error) in the GP, NARGP and engine."""

from __future__ import annotations

import hashlib

import gpytorch
import numpy as np
import pytest
import torch

from service.engine import Engine, FidelityConfig, Observation, Problem
from service.engine.gp import GP
from service.engine.nargp import NARGP
from service.engine.records import StopDecision
from service.engine.suggest import _data_key

pytestmark = pytest.mark.unit

# GPyTorch raises fixed noise below 1e-6 (double) to 1e-6; the exact points here have 0
NO_NOISE_CLAMP = gpytorch.settings.min_fixed_noise(float_value=0.0, double_value=0.0)


def _gpytorch_reference(core):
    """GPyTorch's zero-mean exact GP on ``core``'s kernel and data, with a
    ``FixedNoiseGaussianLikelihood`` of the core's known variances whose additional noise is
    the core's own noise module (the fixed jitter, or the learned noise)."""
    with NO_NOISE_CLAMP:
        likelihood = gpytorch.likelihoods.FixedNoiseGaussianLikelihood(
            noise=core.known_var, learn_additional_noise=True
        ).to(torch.float64)
    likelihood.second_noise_covar = core.model.likelihood.noise_covar

    class Reference(gpytorch.models.ExactGP):
        def forward(self, z):
            return gpytorch.distributions.MultivariateNormal(
                gpytorch.means.ZeroMean()(z), core.model.covar_module(z)
            )

    return Reference(core.z, core.t, likelihood), likelihood


def _check_against_gpytorch(core, vec, zq, rtol=1e-8):
    core._set_vector(vec)
    reference, likelihood = _gpytorch_reference(core)
    reference.train()
    for param in core._params:
        param.grad = None
    mll = gpytorch.mlls.ExactMarginalLogLikelihood(likelihood, reference)
    theirs = -mll(reference(core.z), core.t) * core.t.numel()
    theirs.backward()
    their_grad = np.concatenate([p.grad.reshape(-1).numpy() for p in core._params])
    ours, our_grad = core._loss_at(vec, priors=False)
    scale = max(1.0, abs(ours))
    assert abs(theirs.item() - ours) < rtol * scale
    assert np.allclose(our_grad, their_grad, rtol=100 * rtol, atol=100 * rtol * scale)

    core.condition(core.z, core.t, core.known_var)
    reference.eval()
    with torch.no_grad():
        latent = reference(zq)
        mean, var = core.predict(zq)
    if not core.learn_noise:  # the jitter is taken off a deterministic model's variance
        var = var + core.noise_floor
    assert torch.allclose(mean, latent.mean, rtol=1e-7, atol=1e-9)
    assert torch.allclose(var, latent.variance, rtol=1e-6, atol=1e-9)


def _noisy_data(rng, n=20, d=2):
    x = rng.uniform(-40, 40, (n, d))
    y = 5e6 + 1e5 * np.sin(x[:, 0] / 9) + 3e4 * np.cos(x[:, 1] / 7)
    se = np.where(np.arange(n) % 3 == 0, 0.0, rng.uniform(5e3, 4e4, n))  # a third exact
    return x, y + se * rng.standard_normal(n), se


@pytest.mark.parametrize("learned", [False, True])
def test_gp_with_known_noise_equals_gpytorch_fixed_noise_likelihood(learned):
    """Marginal likelihood, its gradient in every hyperparameter (the learned noise's too)
    and the posterior, at the fit and away from it, with the jitter or a learned noise."""
    rng = np.random.default_rng(5)
    x, y, se = _noisy_data(rng)
    gp = GP(kernel="matern52", noise=2e3 if learned else None, bounds=((-40, -40), (40, 40)))
    core = gp.fit(x, y, known_noise=se)._core
    assert core.learn_noise is learned
    assert torch.equal(core.known_var, torch.as_tensor((se / gp._std.std) ** 2))
    zq = torch.cat([core.z[:5], torch.rand(7, 2, dtype=torch.float64)])
    fitted = core._vector()
    _check_against_gpytorch(core, fitted, zq)
    _check_against_gpytorch(core, fitted + rng.normal(0.0, 0.5, fitted.shape), zq)


def test_nargp_levels_take_their_own_known_noise():
    """The upper level's kernel (scale * product + scale) with a known noise of its own,
    standardised with the statistics that level uses; the lower level has none."""
    rng = np.random.default_rng(6)
    x_lo = rng.uniform(-40, 40, (25, 2))
    x_hi = x_lo[:9]
    low = 5e6 + 1e5 * np.sin(x_lo[:, 0] / 9)
    se = rng.uniform(1e3, 2e4, 9)
    high = 1.02 * low[:9] + 2e4 * np.cos(x_hi[:, 1] / 7) + se * rng.standard_normal(9)
    model = NARGP(seed=0, kernel="matern52", restarts=0).fit(
        [x_lo, x_hi], [low, high], known_noise=[None, se]
    )
    assert model._cores[0].known_var is None
    core = model._cores[1]
    assert torch.equal(core.known_var, torch.as_tensor((se / model._stds[1].std) ** 2))
    zq = torch.cat([core.z[:4], core.z[:4] + 0.05])
    vec = core._vector()
    _check_against_gpytorch(core, vec + rng.normal(0.0, 0.3, vec.shape), zq, rtol=1e-7)


def test_noisy_points_are_smoothed_and_stay_uncertain():
    """1-D toy: two points 3 standard errors off a smooth curve, told their SE; the other
    points are exact. The posterior passes through the exact points, not the noisy ones
    (it comes back to the curve), and stays uncertain at the noisy ones."""
    x = np.linspace(-40.0, 40.0, 17)[:, None]
    truth = 5e6 + 1e5 * np.sin(x[:, 0] / 12.0)
    noisy = np.array([5, 11])
    se = np.zeros(17)
    se[noisy] = 3e4
    y = truth.copy()
    y[noisy] += np.array([3.0, -3.0]) * 3e4
    box = ((-40.0,), (40.0,))
    gp = GP(kernel="matern52", bounds=box).fit(x, y, known_noise=se)
    mean, std = gp.predict(x)
    exact = np.setdiff1d(np.arange(17), noisy)
    assert np.abs(mean[exact] - y[exact]).max() < 1e2  # interpolates the exact points
    assert (np.abs(mean[noisy] - y[noisy]) > 2e4).all()  # smooths the noisy ones ...
    assert (np.abs(mean[noisy] - truth[noisy]) < 0.5 * np.abs(y[noisy] - truth[noisy])).all()
    # ... and stays unsure there: less than the SE (exact neighbours 5 deg away pin the
    # smooth curve), far more than at the exact points (zero but for rounding)
    assert (std[noisy] > 1e2).all() and (std[noisy] < 3e4).all()
    assert std[exact].max() < 1e-2 * std[noisy].min()
    # told nothing, the same GP interpolates the outliers: the noise made the difference
    plain_mean, plain_std = GP(kernel="matern52", bounds=box).fit(x, y).predict(x)
    assert np.abs(plain_mean[noisy] - y[noisy]).max() < 1e2
    assert plain_std[noisy].max() < 1e-2 * std[noisy].min()


def test_no_known_noise_gives_exactly_the_numbers_of_no_noise():
    """All-zero (or absent) known noise adds nothing: the same fit and posterior, bit for bit."""
    rng = np.random.default_rng(7)
    x, y, _ = _noisy_data(rng)
    xq = rng.uniform(-40, 40, (9, 2))
    plain = GP(kernel="matern52").fit(x, y)
    zero = GP(kernel="matern52").fit(x, y, known_noise=np.zeros(len(y)))
    assert zero._core.known_var is None
    assert plain.state_dict() == zero.state_dict()
    for a, b in zip(plain.predict(xq), zero.predict(xq), strict=True):
        assert np.array_equal(a, b)


def _problem(noise: float | None = None) -> Problem:
    return Problem(
        lower=(-40.0,),
        upper=(40.0,),
        fidelities=(FidelityConfig(name="les", initial_points=5, noise=noise, max_in_flight=2),),
        beta=2.0,
        seed=1,
    )


def _observations(se: float | None):
    xs = [-30.0, -12.0, 0.0, 9.0, 22.0, 35.0]
    return [Observation(x=(x,), fidelity=0, y=5e6 + 1e5 * np.sin(x / 12.0), noise=se) for x in xs]


def test_engine_fits_with_each_observations_noise():
    engine = Engine(_problem(), restarts=0, n_raw=64, n_starts=2)
    obs = _observations(2e4)
    obs[2] = Observation(x=obs[2].x, fidelity=0, y=obs[2].y)  # one with no known noise
    model = engine.fit(obs)
    var = model._core.known_var.numpy()
    assert var[2] == 0.0 and (var[[0, 1, 3, 4, 5]] > 0).all()
    assert np.allclose(var * model._std.std**2, [2e4**2] * 2 + [0.0] + [2e4**2] * 3)


def test_the_data_key_holds_the_noise_and_is_unchanged_without_it():
    """A stored fit belongs to its data, noise included; without noise the digest is the one
    states stored before the noise existed carry (they stay valid)."""
    plain = _observations(None)
    before = hashlib.sha256()
    for o in plain:
        before.update(repr((o.fidelity, o.x, o.y)).encode())
    assert _data_key(plain) == before.hexdigest()
    assert _data_key(_observations(2e4)) != _data_key(plain)
    assert _data_key(_observations(2e4)) != _data_key(_observations(3e4))


def test_a_fantasy_gets_zero_known_noise(monkeypatch):
    engine = Engine(_problem(), restarts=0, n_raw=64, n_starts=2)
    obs = _observations(2e4)
    seen = []
    original = GP.condition

    def spy(self, xs, ys, known_noise=None):
        seen.append(None if known_noise is None else np.array(known_noise))
        return original(self, xs, ys, known_noise)

    monkeypatch.setattr(GP, "condition", spy)
    first = engine.suggest(obs)[0]
    engine.suggest(obs, pending=[first])
    with_fantasy, back_to_real = seen[-2], seen[-1]
    assert with_fantasy.tolist() == [2e4] * 6 + [0.0]
    assert back_to_real.tolist() == [2e4] * 6


def test_a_known_noise_changes_the_proposal_and_a_zero_one_nothing():
    """A large known noise changes what the model believes, hence the proposal; noise 0 on
    every point is no noise: the same proposal and state, bit for bit."""
    plain, zero, noisy = (Engine(_problem(), restarts=0) for _ in range(3))
    proposal = plain.suggest(_observations(None))
    assert zero.suggest(_observations(0.0)) == proposal
    assert zero.state_dict()["model"] == plain.state_dict()["model"]
    assert noisy.suggest(_observations(8e4))[0].x != proposal[0].x


def test_observation_noise_must_be_a_standard_deviation():
    with pytest.raises(ValueError, match="Observation.noise"):
        Observation(x=(0.0,), fidelity=0, y=1.0, noise=-1.0)
    with pytest.raises(ValueError, match="Observation.noise"):
        Observation(x=(0.0,), fidelity=0, y=1.0, noise=float("nan"))
    assert Observation(x=(0.0,), fidelity=0, y=1.0, noise=3).noise == 3.0


# -- the loop ----------------------------------------------------------------------------
def test_observation_noise_prefers_the_paired_standard_error():
    from service.loop import observation_noise

    assert observation_noise({"gain_se": 1.5, "farm_power_se": 9.0}) == 1.5
    assert observation_noise({"gain_se": None, "farm_power_se": 9.0}) == 9.0  # < 2 blocks
    assert observation_noise({"farm_power_se": 9}) == 9.0
    assert observation_noise({"gain_se": 0.0, "farm_power_se": 9.0}) == 0.0  # the reference
    assert observation_noise({"wake_model": "gch", "batch_size": 4}) is None  # FLORIS
    assert observation_noise(None) is None
    assert observation_noise({"gain_se": float("nan")}) is None


def test_the_loop_gives_each_record_its_noise(monkeypatch):
    from pathlib import Path

    from service import loop
    from service.spec import load_spec

    root = Path(__file__).resolve().parents[2]
    spec = load_spec(root / "cases" / "two_turbines_mf.yaml")
    records = [
        loop.Record(level=0, x=(5.0,), source="initial", farm_power=4e6, key=1),
        loop.Record(level=1, x=(0.0,), source="baseline", farm_power=3.5e6, key=2, noise=0.0),
        loop.Record(level=1, x=(9.0,), source="initial", farm_power=3.6e6, key=3, noise=2e4),
    ]
    seen = {}

    def should_stop(self, observations, pending=(), failed=()):
        seen["observations"] = list(observations)
        return StopDecision(stop=True, converged=True, reason="test")

    monkeypatch.setattr(Engine, "should_stop", should_stop)
    assert loop.plan(spec, records).action == loop.Action.STOP
    assert [o.noise for o in seen["observations"]] == [None, 0.0, 2e4]
