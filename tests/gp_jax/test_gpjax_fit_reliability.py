"""The L-BFGS hyperparameter fit: it terminates, reaches scikit-learn's ML-II optimum, and flags
non-finite data and failed fits instead of returning quiet NaNs or defaults."""

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gp_jax as gj
from gp_jax import bo, fit, lbfgs
from gp_jax import test_functions as tf

SK_BOUNDS = (1e-5, 1e5)  # scikit-learn's default bounds on every hyperparameter


def _problem(name):
    spec = dict(tf.REGRESSION_PROBLEMS[name])
    kernel = spec.pop("kernel")
    X, y = tf.regression_problem(**spec)
    return kernel, X, y, np.ones(len(y), bool)


@pytest.fixture(scope="module")
def jit_fit():
    """One compiled zero-mean L-BFGS fit per kernel (the problems share their shapes)."""
    def make(kernel):
        return jax.jit(lambda key, X, y, m: fit.fit_gp(
            key, X, y, m, kernel_kind=kernel, mean_kind="zero", noise_bounds=SK_BOUNDS, return_info=True))
    return {k: make(k) for k in ("rbf", "matern52")}


# --------------------------------------------------------------------------- the optimiser itself
def test_minimize_finds_the_optimum_inside_and_on_the_box():
    def rosen(x):
        return jnp.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1.0 - x[:-1]) ** 2)

    r = jax.jit(lambda x0: lbfgs.minimize(jax.value_and_grad(rosen), x0, -2.0 * jnp.ones(4), 2.0 * jnp.ones(4),
                                          max_iterations=200))(jnp.array([-1.2, 1.0, -0.5, 0.3]))
    np.testing.assert_allclose(r.x, 1.0, atol=1e-4)
    assert bool(r.converged) and int(r.num_iterations) < 200
    # (x - 3)^2 summed, plus x0 x1, on [-1, 1]^2: the minimum is the corner (1, 1), value 9.
    f = lambda x: jnp.sum((x - 3.0) ** 2) + x[0] * x[1]  # noqa: E731
    r = lbfgs.minimize(jax.value_and_grad(f), jnp.zeros(2), -jnp.ones(2), jnp.ones(2), max_iterations=50)
    np.testing.assert_allclose(r.x, [1.0, 1.0])
    np.testing.assert_allclose(r.value, 9.0)


def test_minimize_is_bounded_when_the_objective_turns_nan():
    # log is NaN left of 0: trial points there are rejected, never accepted.
    f = lambda x: jnp.sum(x * x - jnp.log(x))  # noqa: E731  minimum at x = 1/sqrt(2)
    r = lbfgs.minimize(jax.value_and_grad(f), jnp.full(3, 3.0), -5.0 * jnp.ones(3), 5.0 * jnp.ones(3),
                       max_iterations=40, max_linesearch=8)
    np.testing.assert_allclose(r.x, 1.0 / np.sqrt(2.0), atol=1e-5)
    assert int(r.num_evaluations) <= 1 + 40 * 8
    # An evaluation budget stops it early, and it says so.
    r = lbfgs.minimize(jax.value_and_grad(f), jnp.full(3, 3.0), -5.0 * jnp.ones(3), 5.0 * jnp.ones(3),
                       max_iterations=40, max_evaluations=4)
    assert int(r.num_evaluations) == 4 and int(r.status) == lbfgs.MAX_EVALUATIONS
    assert float(r.value) < float(f(jnp.full(3, 3.0)))
    # Non-finite everywhere: stops before the first iteration and says why.
    r = lbfgs.minimize(jax.value_and_grad(lambda x: jnp.sum(x) * jnp.nan), jnp.ones(2), -jnp.ones(2), jnp.ones(2))
    assert int(r.num_iterations) == 0 and int(r.status) == lbfgs.NONFINITE_START
    assert not np.isfinite(float(r.value))


# --------------------------------------------------------------------------- issue 15, item 2
def test_lbfgs_fit_terminates_eagerly_and_under_jit_on_the_n50_rbf_case(jit_fit):
    """The optax L-BFGS fit this replaced hung here (a deadlock of vmapped batched Cholesky
    factorisations evaluated concurrently by its zoom line search)."""
    kernel, X, y, m = _problem("d5_two_irrelevant_rbf")
    key = jax.random.PRNGKey(0)
    p_eager, info_eager = fit.fit_gp(key, X, y, m, kernel_kind=kernel, mean_kind="zero", noise_bounds=SK_BOUNDS,
                                     num_steps=200, return_info=True)
    p_jit, info_jit = jit_fit[kernel](key, X, y, m)
    for info in (info_eager, info_jit):
        assert bool(info.ok) and bool(info.converged)
        assert 0 < int(info.num_iterations) <= int(info.num_evaluations) <= 201
    np.testing.assert_allclose(info_eager.log_posterior, info_jit.log_posterior, rtol=1e-9)
    np.testing.assert_allclose(info_jit.log_posterior, gj.log_marginal_likelihood(p_jit, X, y, m), rtol=1e-9)


# --------------------------------------------------------------------------- issue 15, item 6
def _sklearn_fit(kernel, X, y):
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Matern, WhiteKernel

    d = X.shape[1]
    base = RBF(np.ones(d), SK_BOUNDS) if kernel == "rbf" else Matern(np.ones(d), SK_BOUNDS, nu=2.5)
    # The same model as gp_jax's zero-mean GP: alpha is gp_jax's noise floor, WhiteKernel the rest.
    k = ConstantKernel(1.0, SK_BOUNDS) * base + WhiteKernel(1e-2, SK_BOUNDS)
    g = GaussianProcessRegressor(k, alpha=gj.NOISE_FLOOR, normalize_y=False, n_restarts_optimizer=8,
                                 random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ConvergenceWarning for lengthscales at the bound
        g.fit(X, y)
    return g


def _sklearn_theta(p):
    """gp_jax hyperparameters as scikit-learn's log theta (variance, lengthscales, white noise)."""
    return np.log(np.r_[float(p.kernel.variance), np.asarray(p.kernel.lengthscale),
                        float(p.noise) - gj.NOISE_FLOOR])


@pytest.mark.parametrize("name", sorted(tf.REGRESSION_PROBLEMS))
def test_fit_reaches_sklearn_lbfgsb_optimum_within_half_a_nat(name, jit_fit):
    pytest.importorskip("sklearn")
    kernel, X, y, m = _problem(name)
    p, info = jit_fit[kernel](jax.random.PRNGKey(0), X, y, m)
    sk = _sklearn_fit(kernel, X, y)
    lml_gj = float(gj.log_marginal_likelihood(p, X, y, m))
    lml_sk = float(sk.log_marginal_likelihood_value_)
    # Same model: scikit-learn's LML at gp_jax's hyperparameters is gp_jax's LML.
    np.testing.assert_allclose(sk.log_marginal_likelihood(_sklearn_theta(p)), lml_gj, rtol=1e-7, atol=1e-7)
    assert bool(info.ok) and bool(info.converged)
    assert lml_gj >= lml_sk - 0.5, (name, lml_gj, lml_sk)


def test_posterior_matches_sklearn_at_its_hyperparameters():
    """No jitter is added to a gram that factors as it is, so the predictions are scikit-learn's."""
    pytest.importorskip("sklearn")
    kernel, X, y, m = _problem("d5_two_irrelevant_matern52")
    sk = _sklearn_fit(kernel, X, y)
    var, *ls, white = np.exp(sk.kernel_.theta)
    p = gj.GPParams.create(gj.make_kernel(kernel, ls, var), white + gj.NOISE_FLOOR, 0.0, "zero")
    Xq = np.random.default_rng(7).uniform(size=(20, X.shape[1]))
    mean, latent_var = gj.predict(gj.posterior(p, X, y, m), Xq)
    sk_mean, sk_std = sk.predict(Xq, return_std=True)  # scikit-learn's variance includes the white noise
    np.testing.assert_allclose(mean, sk_mean, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(latent_var + white, sk_std**2, rtol=1e-8)


def test_adam_fit_stops_short_where_lbfgs_does_not():
    """The d = 5 case with two irrelevant inputs: Adam's 8 x 200 steps leave the irrelevant
    lengthscales far below the bound and the LML well below L-BFGS's."""
    kernel, X, y, m = _problem("d5_two_irrelevant_matern52")
    kw = dict(kernel_kind=kernel, mean_kind="zero", noise_bounds=SK_BOUNDS, return_info=True)
    fit2 = jax.jit(lambda key: (fit.fit_gp(key, X, y, m, optimizer="adam", **kw),
                                fit.fit_gp(key, X, y, m, optimizer="lbfgs", **kw)))
    (pa, ia), (pl, il) = fit2(jax.random.PRNGKey(0))
    assert float(il.log_posterior) > float(ia.log_posterior) + 1.0
    assert np.all(np.asarray(pl.kernel.lengthscale)[3:] > 1e3)
    assert np.all(np.asarray(pa.kernel.lengthscale)[3:] < 1e2)


# --------------------------------------------------------------------------- issue 15, item 3
def test_nan_in_y_or_x_under_jit_is_flagged_not_silent(jit_fit):
    kernel, X, y, m = _problem("d5_two_irrelevant_rbf")
    run = jit_fit[kernel]
    key = jax.random.PRNGKey(0)
    _, clean = run(key, X, y, m)
    assert bool(clean.ok) and bool(clean.data_finite)
    y_nan = y.copy()
    y_nan[3] = np.nan
    X_inf = X.copy()
    X_inf[5, 2] = np.inf
    for Xb, yb in ((X, y_nan), (X_inf, y)):
        p, info = run(key, Xb, yb, m)
        assert not bool(info.data_finite)
        assert not bool(info.ok) and int(info.num_finite) == 0
        assert float(info.log_posterior) == -np.inf
        assert np.all(np.isfinite(np.asarray(p.kernel.lengthscale)))  # a usable start, flagged
    # Padding may hold anything: NaN on unobserved rows changes nothing.
    m_pad = m.copy()
    m_pad[[3, 5]] = False
    y_pad, X_pad = y_nan.copy(), X_inf.copy()
    p, info = run(key, X_pad, y_pad, m_pad)
    y_zero, X_zero = y.copy(), X.copy()
    y_zero[[3, 5]], X_zero[[3, 5]] = 0.0, 0.0
    p_ref, _ = run(key, X_zero, y_zero, m_pad)
    assert bool(info.ok) and bool(info.data_finite)
    np.testing.assert_allclose(p.kernel.lengthscale, p_ref.kernel.lengthscale, rtol=1e-9)
    assert run._cache_size() == 1  # new data values, no recompilation
    assert bool(gj.data_finite(X, y, m)) and not bool(gj.data_finite(X, y_nan, m))


@pytest.mark.parametrize("optimizer", ["lbfgs", "adam"])
def test_fit_whose_restarts_all_fail_says_so(optimizer):
    kernel, X, y, m = _problem("d5_two_irrelevant_rbf")
    huge = y * 1e200  # finite data whose quadratic form overflows for every hyperparameter
    p, info = jax.jit(lambda k: fit.fit_gp(k, X, huge, m, kernel_kind=kernel, num_restarts=3, num_steps=20,
                                           optimizer=optimizer, return_info=True))(jax.random.PRNGKey(1))
    assert bool(info.data_finite)
    assert not bool(info.ok) and int(info.num_finite) == 0 and not bool(info.converged)
    start = fit.default_init(X.shape[1], kernel)
    np.testing.assert_allclose(p.kernel.lengthscale, start.kernel.lengthscale)  # restart 0's start
    np.testing.assert_allclose(p.noise, start.noise)


# --------------------------------------------------------------------------- in the BO loop
CFG = dict(dims=2, budget=14, n_init=6, acquisition="ei", acq_param=0.0, fit_restarts=2, fit_steps=30,
           num_raw_samples=256, num_restarts=3, num_steps=10)


def test_bo_state_counts_failed_fits():
    cfg = bo.BOConfig(**CFG, fit_optimizer="lbfgs")
    unit = np.stack([np.zeros(2), np.ones(2)])
    state = bo.init(cfg, unit, jax.random.PRNGKey(0))
    X0 = bo.initial_points(cfg, state)
    step = jax.jit(lambda s, y, k: bo.propose(cfg, bo.tell(cfg, s, X0, y), k))
    good_y = np.sin(3.0 * np.asarray(X0).sum(1))
    # Finite outputs whose standardisation overflows (their sum is inf): every restart fails.
    bad_y = np.full(6, 1.7e308)
    bad_y[:3] = 1.0
    x_good, s_good = step(state, good_y, jax.random.PRNGKey(1))
    x_bad, s_bad = step(state, bad_y, jax.random.PRNGKey(1))
    assert bool(s_good.fit_info.ok) and int(s_good.num_fit_failures) == 0
    assert not bool(s_bad.fit_info.ok) and int(s_bad.num_fit_failures) == 1
    assert bool(bo.init(cfg, unit, jax.random.PRNGKey(0)).fit_info.ok)  # before any fit
    for x in (x_good, x_bad):
        assert np.all(np.isfinite(np.asarray(x)))


def test_tell_flags_nonfinite_x_and_keeps_it_out_of_the_gp():
    f = gj.branin()
    for optimizer in ("lbfgs", "adam"):
        cfg = bo.BOConfig(**dict(CFG, fit_optimizer=optimizer))
        state = bo.init(cfg, f.bounds, jax.random.PRNGKey(0))
        X0 = np.asarray(bo.initial_points(cfg, state)).copy()
        y0 = np.asarray(f(X0))
        X0[2, 1] = np.nan  # e.g. a NaN gain from an upstream computation

        @jax.jit
        def one_round(state, X0, y0, key):
            s = bo.tell(cfg, state, X0, y0)
            x, s = bo.propose(cfg, s, key)
            return s, x

        s, x = one_round(state, X0, y0, jax.random.PRNGKey(1))
        assert bool(s.failed[2]) and int(bo.num_failures(s)) == 1
        assert not bool(bo.model_mask(s)[2]) and int(jnp.sum(bo.model_mask(s))) == 5
        assert bool(s.fit_info.ok) and bool(s.fit_info.data_finite)
        assert np.all(np.isfinite(np.asarray(x)))
        assert np.all((np.asarray(x) >= f.bounds[0]) & (np.asarray(x) <= f.bounds[1]))
        # The same fit as with that row never told (the key and the other rows are the same).
        keep = np.arange(6) != 2
        cfg5 = dataclasses.replace(cfg, n_init=5)
        s5 = bo.tell(cfg5, bo.init(cfg5, f.bounds, jax.random.PRNGKey(0)), X0[keep], y0[keep])
        p5 = jax.jit(lambda s_, k: bo.fit_model(cfg5, s_, k)[0])(s5, jax.random.split(jax.random.PRNGKey(1))[0])
        np.testing.assert_allclose(s.gp_params.kernel.lengthscale, p5.kernel.lengthscale, rtol=1e-6)


def test_boconfig_rejects_bad_fit_bounds():
    with pytest.raises(ValueError, match="fit_lengthscale_bounds"):
        bo.BOConfig(dims=2, fit_lengthscale_bounds=(1.0, 0.1))
    with pytest.raises(ValueError, match="noise_bounds"):
        fit.fit_gp(jax.random.PRNGKey(0), np.zeros((3, 1)), np.zeros(3), np.ones(3, bool), noise_bounds=(0.0, 1.0))
