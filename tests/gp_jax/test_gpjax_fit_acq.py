"""Hyperparameter fitting and acquisition functions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import norm

import gp_jax as gj


def _gp_draw(key, n, lengthscale, noise=1e-3):
    k1, k2 = jax.random.split(key)
    X = jnp.sort(jax.random.uniform(k1, (n, 1), jnp.float64), axis=0)
    K = gj.RBF.create(lengthscale, 1.0).gram(X, X) + noise * jnp.eye(n)
    y = jnp.linalg.cholesky(K) @ jax.random.normal(k2, (n,), jnp.float64)
    return X, y


def test_fit_recovers_known_lengthscale_within_30_percent():
    true_ls = 0.15
    fit = jax.jit(lambda k, X, y, m: gj.fit_gp(k, X, y, m, kernel_kind="rbf", num_restarts=3, num_steps=100))
    errs = []
    for seed in range(4):  # n = 200 points in 1D per data set
        X, y = _gp_draw(jax.random.PRNGKey(seed), 200, true_ls)
        p = fit(jax.random.PRNGKey(100 + seed), X, y, jnp.ones(200, bool))
        errs.append(abs(float(p.kernel.lengthscale[0]) / true_ls - 1.0))
    assert fit._cache_size() == 1  # new data values reuse the compiled fit
    assert max(errs) < 0.30, errs
    assert np.median(errs) < 0.15, errs


def test_fit_is_vmappable_and_ignores_padding():
    X, y = _gp_draw(jax.random.PRNGKey(0), 40, 0.2)
    mask = jnp.arange(40) < 30
    y_garbage = jnp.where(mask, y, 1e6)
    fit = jax.jit(jax.vmap(lambda k: gj.fit_gp(k, X, y_garbage, mask, num_restarts=2, num_steps=50)))
    ps = fit(jax.random.split(jax.random.PRNGKey(1), 2))
    ref = jax.jit(lambda k: gj.fit_gp(k, X[:30], y[:30], jnp.ones(30, bool), num_restarts=2, num_steps=50))(
        jax.random.split(jax.random.PRNGKey(1), 2)[0])
    np.testing.assert_allclose(ps.kernel.lengthscale[0], ref.kernel.lengthscale, rtol=1e-6)
    assert np.all(np.isfinite(ps.noise))


def test_lengthscale_prior_pulls_towards_its_mode():
    X, y = _gp_draw(jax.random.PRNGKey(3), 12, 0.2)
    m = jnp.ones(12, bool)
    fit = jax.jit(lambda pp: gj.fit_gp(jax.random.PRNGKey(0), X, y, m, num_restarts=2, num_steps=100,
                                       prior="lognormal", prior_params=pp))
    free = fit(jnp.array([np.log(2.0), 1e3]))  # flat prior
    tight = fit(jnp.array([np.log(2.0), 0.05]))
    assert fit._cache_size() == 1  # prior parameters are data
    assert abs(np.log(float(tight.kernel.lengthscale[0]) / 2.0)) < 0.3
    assert abs(np.log(float(tight.kernel.lengthscale[0]) / 2.0)) < abs(np.log(float(free.kernel.lengthscale[0]) / 2.0))


# --------------------------------------------------------------------------- acquisitions
@pytest.mark.parametrize("mu,sigma,best,xi", [(0.3, 0.5, 0.1, 0.01), (-1.0, 0.2, 0.5, 0.0), (2.0, 1.5, 2.5, 0.1)])
def test_pi_ei_ucb_match_hand_computation(mu, sigma, best, xi):
    z = (mu - best - xi) / sigma
    am = gj.acquisition_from_moments
    np.testing.assert_allclose(am("pi", mu, sigma, best, xi), norm.cdf(z), rtol=1e-12)
    ei = (mu - best - xi) * norm.cdf(z) + sigma * norm.pdf(z)
    np.testing.assert_allclose(am("ei", mu, sigma, best, xi), ei, rtol=1e-12)
    np.testing.assert_allclose(am("ucb", mu, sigma, best, 2.5), mu + 2.5 * sigma, rtol=1e-12)
    np.testing.assert_allclose(am("logei", mu, sigma, best, xi), np.log(ei), rtol=1e-10)
    np.testing.assert_allclose(am("logpi", mu, sigma, best, xi), norm.logcdf(z), rtol=1e-10)


def test_logei_equals_log_ei_over_a_range_of_z():
    z = np.linspace(-25, 6, 311)
    h = norm.pdf(z) + z * norm.cdf(z)
    ok = h > 1e-250
    np.testing.assert_allclose(np.asarray(gj.log_h(jnp.asarray(z)))[ok], np.log(h[ok]), rtol=1e-8)


def test_logei_logpi_finite_with_gradient_far_below_incumbent():
    sigma, best = 0.1, 4.0
    mu = best - 40 * sigma  # z = -40
    am = gj.acquisition_from_moments
    assert float(am("ei", mu, sigma, best, 0.0)) == 0.0  # plain EI underflows
    for name in ("logei", "logpi"):
        v, g = jax.value_and_grad(lambda m: am(name, m, sigma, best, 0.0))(mu)
        assert np.isfinite(v) and v < -700
        assert np.isfinite(g) and g > 1.0  # dlogEI/dmu ~ |z| / sigma = 400
    g = jax.grad(lambda m: am("logei", m, sigma, best, 0.0))(mu)
    np.testing.assert_allclose(g, 40.05 / sigma, rtol=1e-3)
    # Far beyond: still finite.
    assert np.isfinite(float(am("logei", best - 1e4, 1.0, best, 0.0)))


def test_make_acquisition_closure_and_param_is_data():
    rng = np.random.default_rng(0)
    X = rng.uniform(size=(8, 2))
    y = np.sin(4 * X[:, 0])
    p = gj.GPParams.create(gj.make_kernel("matern52", [0.3, 0.3]), 1e-4)
    post = gj.posterior(p, X, y, np.ones(8, bool))
    x = jnp.array([0.4, 0.6])
    mu, var = gj.mean_and_var(post, x)
    traces = []

    @jax.jit
    def ucb(post, kappa, x):
        traces.append(1)
        return gj.make_acquisition("ucb", post, 0.0, kappa)(x)

    np.testing.assert_allclose(ucb(post, 1.0, x), mu + np.sqrt(var), rtol=1e-10)
    np.testing.assert_allclose(ucb(post, 3.0, x), mu + 3 * np.sqrt(var), rtol=1e-10)
    assert len(traces) == 1
    ei = gj.make_acquisition("ei", post, float(y.max()), 0.01)(x)
    np.testing.assert_allclose(
        ei, gj.acquisition_from_moments("ei", mu, np.sqrt(var), y.max(), 0.01), rtol=1e-12)
    with pytest.raises(ValueError, match="acquisition"):
        gj.make_acquisition("foo", post, 0.0, 0.1)
