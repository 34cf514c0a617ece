"""Acquisition optimisers, batch proposals and initial designs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import qmc

import gp_jax as gj

BOUNDS = np.array([[-2.0, 0.0, 1.0], [3.0, 1.0, 5.0]])
TARGET = np.array([0.7, 0.25, 4.2])


def quadratic(x):
    return -jnp.sum(((x - TARGET) / (BOUNDS[1] - BOUNDS[0])) ** 2)


def test_global_optimizer_finds_known_argmax():
    run = jax.jit(lambda k: gj.optimize_global(k, quadratic, BOUNDS, 2048, 8, 100))
    for seed in range(2):
        x, v = run(jax.random.PRNGKey(seed))
        np.testing.assert_allclose(x, TARGET, atol=1e-3 * (BOUNDS[1] - BOUNDS[0]).max())
        assert float(v) > -1e-6


def test_global_optimizer_respects_bounds_for_boundary_optimum():
    f = lambda x: jnp.sum(x)  # noqa: E731  argmax is the upper corner
    x, _ = jax.jit(lambda k: gj.optimize_global(k, f, BOUNDS, 512, 4, 50, sampler="uniform"))(
        jax.random.PRNGKey(0))
    assert np.all(x <= BOUNDS[1]) and np.all(x >= BOUNDS[0])
    np.testing.assert_allclose(x, BOUNDS[1], atol=1e-9)


def test_local_optimizer_never_leaves_its_boxes_or_bounds():
    box_frac = 0.1
    half = 0.5 * box_frac * (BOUNDS[1] - BOUNDS[0])

    @jax.jit
    def run(key, X, mask):
        f = lambda x: -jnp.sum((x - jnp.array([3.0, 0.0, 1.0])) ** 2)  # noqa: E731  far corner
        return gj.optimize_local(key, f, X, mask, BOUNDS, box_frac, 64, 2, 20)

    for seed in range(8):
        k1, k2, k3 = jax.random.split(jax.random.PRNGKey(seed), 3)
        X = gj.uniform(k1, 6, BOUNDS)
        # Points on the faces too, so clipping at the bounds matters.
        X = X.at[0].set(jnp.where(jax.random.bernoulli(k3, 0.5, (3,)), BOUNDS[0], BOUNDS[1]))
        mask = jnp.arange(6) < 2 + seed % 4
        # Masked rows are placed at the optimum: using them would be detectable.
        X = jnp.where(mask[:, None], X, jnp.array([3.0, 0.0, 1.0]))
        x, v = run(k2, X, mask)
        x = np.asarray(x)
        assert np.all(x >= BOUNDS[0]) and np.all(x <= BOUNDS[1])
        in_box = np.all(np.abs(x[None] - np.asarray(X)) <= half + 1e-12, axis=1) & np.asarray(mask)
        assert in_box.any(), (x, X, mask)
        assert float(v) < -1e-3  # the masked point at the optimum was not used


def test_local_optimizer_requires_an_observation():
    with pytest.raises(ValueError, match="mask"):
        gj.optimize_local(jax.random.PRNGKey(0), quadratic, np.zeros((2, 3)) + 1.5, np.zeros(2, bool), BOUNDS)


def _fitted_model(n=12, d=2, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(size=(n + 4, d))
    y = np.sin(5 * X[:, 0]) * np.cos(3 * X[:, 1])
    mask = np.arange(n + 4) < n
    p = gj.GPParams.create(gj.make_kernel("matern52", [0.2] * d), 1e-4)
    return p, jnp.asarray(X), jnp.asarray(np.where(mask, y, 0.0)), jnp.asarray(mask)


def _assert_distinct_in_unit_cube(Xq, q):
    Xq = np.asarray(Xq)
    assert Xq.shape[0] == q
    assert np.all(Xq >= 0) and np.all(Xq <= 1)
    D = np.max(np.abs(Xq[:, None] - Xq[None]), -1) + np.eye(q)
    assert D.min() > 1e-9


@pytest.mark.parametrize("liar", ["believer", "min"])
def test_greedy_batch_distinct_and_in_bounds(liar):
    p, X, y, mask = _fitted_model()
    unit = jnp.array([[0.0, 0.0], [1.0, 1.0]])
    maximize = lambda k, a, Xb, mb: gj.optimize_global(k, a, unit, 256, 4, 20)  # noqa: E731
    Xq = jax.jit(lambda k: gj.propose_batch_greedy(k, p, X, y, mask, 4, maximize, "ei", 0.0, liar))(
        jax.random.PRNGKey(0))
    _assert_distinct_in_unit_cube(Xq, 4)


def test_thompson_batch_distinct_and_in_bounds_large_q():
    p, X, y, mask = _fitted_model()
    q = 1000
    Xq = jax.jit(lambda k: gj.propose_batch_thompson(k, p, X, y, mask, q, num_features=256,
                                                     num_candidates=256, num_steps=5))(jax.random.PRNGKey(1))
    _assert_distinct_in_unit_cube(Xq, q)


def test_make_distinct_moves_duplicates_towards_observations():
    X_obs = jnp.array([[0.2, 0.2], [0.8, 0.8]])
    Xq = jnp.array([[0.5, 0.5], [0.5, 0.5], [0.9, 0.9]])
    out = np.asarray(gj.make_distinct(jax.random.PRNGKey(0), Xq, X_obs, jnp.array([True, True])))
    np.testing.assert_allclose(out[[0, 2]], np.asarray(Xq)[[0, 2]])
    assert np.max(np.abs(out[1] - out[0])) > 1e-3


def test_rff_features_approximate_kernel():
    for kind in ("rbf", "matern52", "matern32"):
        k = gj.make_kernel(kind, [0.3, 0.5], 1.3)
        phi = gj.rff_features(jax.random.PRNGKey(0), k, 20000)
        X = jnp.asarray(np.random.default_rng(0).uniform(size=(5, 2)))
        F = jax.vmap(phi)(X)
        np.testing.assert_allclose(F @ F.T, k.gram(X, X), atol=0.05)


# --------------------------------------------------------------------------- designs
def test_latin_hypercube_one_point_per_stratum():
    for n, seed in [(10, 0), (25, 1), (7, 2)]:
        X = np.asarray(gj.latin_hypercube(jax.random.PRNGKey(seed), n, BOUNDS))
        U = (X - BOUNDS[0]) / (BOUNDS[1] - BOUNDS[0])
        strata = np.floor(U * n).astype(int)
        for j in range(3):
            assert sorted(strata[:, j]) == list(range(n))


def test_sobol_matches_scipy_net_and_scrambles():
    unit = np.array([[0.0] * 4, [1.0] * 4])
    S = np.asarray(gj.sobol(jax.random.PRNGKey(0), 64, unit, scramble=False))
    ref = qmc.Sobol(4, scramble=False).random(64)
    np.testing.assert_allclose(np.sort(S, 0), np.sort(ref, 0) + 0.5 / 2**32, atol=1e-12)
    A = np.asarray(gj.sobol(jax.random.PRNGKey(1), 64, unit))
    B = np.asarray(gj.sobol(jax.random.PRNGKey(2), 64, unit))
    assert np.all((A > 0) & (A < 1)) and not np.allclose(A, B)
    # A digitally shifted net still has one point per 1/64 stratum in each dimension.
    for j in range(4):
        assert sorted(np.floor(A[:, j] * 64).astype(int)) == list(range(64))


def test_initial_design_puts_given_points_first():
    P = np.array([[0.0, 0.5, 2.0]])
    for kind in ("uniform", "lhs", "sobol"):
        X = np.asarray(gj.initial_design(jax.random.PRNGKey(0), kind, 5, BOUNDS, P))
        assert X.shape == (5, 3)
        np.testing.assert_allclose(X[0], P[0])
        assert np.all(X >= BOUNDS[0]) and np.all(X <= BOUNDS[1])


def test_bad_bounds_and_points_raise_naming_the_field():
    with pytest.raises(ValueError, match="bounds.*dimension 1"):
        gj.latin_hypercube(jax.random.PRNGKey(0), 4, np.array([[0.0, 2.0], [1.0, 1.0]]))
    with pytest.raises(ValueError, match="bounds"):
        gj.uniform(jax.random.PRNGKey(0), 4, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="initial_points"):
        gj.initial_design(jax.random.PRNGKey(0), "lhs", 5, BOUNDS, np.array([[9.0, 0.5, 2.0]]))
    with pytest.raises(ValueError, match="design"):
        gj.initial_design(jax.random.PRNGKey(0), "grid", 5, BOUNDS)


def test_acquisition_batch_form_equals_its_pointwise_form_in_every_chunking():
    """make_acquisition's `batch` (one matrix product over the rows) gives the per-point values;
    evaluate_batch uses it whole or in chunks (a last chunk padded), and a function without it is
    vmapped as before."""
    params, X, y, mask = _fitted_model(n=12, d=3)
    post = gj.gp.posterior(params, X, y, mask)
    P = jax.random.uniform(jax.random.PRNGKey(3), (1001, 3), jnp.float64)
    for name in ("pi", "ei", "ucb", "logei"):
        acq = gj.acquisition.make_acquisition(name, post, jnp.max(y), 0.01)
        pointwise = gj.optimize.evaluate_batch(lambda x, a=acq: a(x), P)  # no batch attribute
        for chunk in (None, 1001, 100, 7):
            np.testing.assert_allclose(np.asarray(gj.optimize.evaluate_batch(acq, P, chunk)),
                                       np.asarray(pointwise), rtol=1e-10, atol=1e-12, err_msg=f"{name} {chunk}")
