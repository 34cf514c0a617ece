"""GP algebra against closed-form NumPy, masking, LML gradients, jitter and recompilation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gp_jax as gj

JIT = gj.JITTER_LADDER[0]  # the first ladder level (0: none) is what a well-conditioned gram gets


def np_matern52(A, B, ls, var):
    r = np.sqrt(np.sum(((A[:, None, :] - B[None, :, :]) / ls) ** 2, -1))
    s = np.sqrt(5.0) * r
    return var * (1 + s + s**2 / 3) * np.exp(-s)


def np_rbf(A, B, ls, var):
    return var * np.exp(-0.5 * np.sum(((A[:, None, :] - B[None, :, :]) / ls) ** 2, -1))


def _data(n=12, d=3, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(size=(n, d))
    y = np.sin(3 * X[:, 0]) + X[:, 1] ** 2 - X[:, 2]
    Xq = rng.uniform(size=(7, d))
    return X, y, Xq


def _params(kind="matern52", d=3):
    ls = np.array([0.3, 0.5, 0.8])[:d]
    return gj.GPParams.create(gj.make_kernel(kind, ls, 1.7), noise=0.01, mean=0.2), ls


def closed_form(X, y, Xq, kfun, ls, var, noise, mean):
    K = kfun(X, X, ls, var) + (noise + JIT) * np.eye(len(X))
    Ks = kfun(Xq, X, ls, var)
    Kinv = np.linalg.inv(K)
    mu = mean + Ks @ Kinv @ (y - mean)
    cov = kfun(Xq, Xq, ls, var) - Ks @ Kinv @ Ks.T
    _, logdet = np.linalg.slogdet(K)
    r = y - mean
    lml = -0.5 * r @ Kinv @ r - 0.5 * logdet - 0.5 * len(X) * np.log(2 * np.pi)
    return mu, cov, lml


@pytest.mark.parametrize("kind,kfun", [("matern52", np_matern52), ("rbf", np_rbf)])
def test_posterior_matches_closed_form(kind, kfun):
    X, y, Xq = _data()
    p, ls = _params(kind)
    mu_ref, cov_ref, lml_ref = closed_form(X, y, Xq, kfun, ls, 1.7, 0.01, 0.2)
    post = gj.posterior(p, X, y, np.ones(len(X), bool))
    mu, var = gj.predict(post, Xq)
    np.testing.assert_allclose(mu, mu_ref, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(var, np.diag(cov_ref), rtol=1e-8, atol=1e-10)
    m2, cov = gj.joint_covariance(post, Xq)
    np.testing.assert_allclose(m2, mu_ref, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(cov, cov_ref, rtol=1e-8, atol=1e-10)
    lml = gj.log_marginal_likelihood(p, X, y, np.ones(len(X), bool))
    np.testing.assert_allclose(lml, lml_ref, rtol=1e-10)


def test_padded_rows_do_not_change_posterior_or_lml():
    X, y, Xq = _data()
    p, _ = _params()
    rng = np.random.default_rng(5)
    # Interleave 5 garbage rows (huge y, random X) that are masked out.
    Xp = np.concatenate([X, rng.uniform(size=(5, 3))])
    yp = np.concatenate([y, 1e3 * np.ones(5)])
    mp = np.concatenate([np.ones(len(X), bool), np.zeros(5, bool)])
    perm = rng.permutation(len(Xp))
    Xp, yp, mp = Xp[perm], yp[perm], mp[perm]
    full = gj.predict(gj.posterior(p, X, y, np.ones(len(X), bool)), Xq)
    padded = gj.predict(gj.posterior(p, Xp, yp, mp), Xq)
    np.testing.assert_allclose(padded[0], full[0], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(padded[1], full[1], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(
        gj.log_marginal_likelihood(p, Xp, yp, mp),
        gj.log_marginal_likelihood(p, X, y, np.ones(len(X), bool)),
        rtol=1e-12,
    )


def test_kernel_sum_and_product_are_elementwise():
    X, _, Xq = _data()
    k1 = gj.RBF.create([0.3, 0.4, 0.5], 1.2)
    k2 = gj.Matern32.create(0.7, 0.5)
    np.testing.assert_allclose((k1 + k2).gram(X, Xq), k1.gram(X, Xq) + k2.gram(X, Xq), rtol=1e-12)
    np.testing.assert_allclose((k1 * k2).gram(X, Xq), k1.gram(X, Xq) * k2.gram(X, Xq), rtol=1e-12)
    np.testing.assert_allclose(k1.lengthscale, [0.3, 0.4, 0.5], rtol=1e-12)
    np.testing.assert_allclose(gj.make_kernel("matern52", [0.3, 0.5, 0.8], 1.7).gram(X, X),
                               np_matern52(X, X, np.array([0.3, 0.5, 0.8]), 1.7), rtol=1e-10)


def test_lml_gradient_matches_central_differences():
    X, y, _ = _data()
    p, _ = _params("matern52")
    mask = np.ones(len(X), bool)
    f = jax.jit(lambda q: gj.log_marginal_likelihood(q, X, y, mask))
    g = jax.grad(f)(p)
    leaves, tree = jax.tree_util.tree_flatten(p)
    gl = jax.tree_util.tree_leaves(g)
    h = 1e-6
    for li, (leaf, gleaf) in enumerate(zip(leaves, gl)):
        flat = np.atleast_1d(np.asarray(leaf, np.float64))
        for j in range(flat.size):
            def shifted(delta):
                v = flat.copy()
                v[j] += delta
                new = list(leaves)
                new[li] = jnp.asarray(v.reshape(np.shape(leaf)))
                return float(f(jax.tree_util.tree_unflatten(tree, new)))
            fd = (shifted(h) - shifted(-h)) / (2 * h)
            np.testing.assert_allclose(np.atleast_1d(gleaf)[j], fd, rtol=1e-5, atol=1e-6)


def test_jitter_ladder_factorises_singular_matrix():
    A = np.ones((4, 4)) - 3e-6 * np.eye(4)  # eigenvalues -3e-6 (x3): needs jitter > 3e-6
    assert not np.all(np.isfinite(np.asarray(jnp.linalg.cholesky(jnp.asarray(A)))))
    L, jitter = jax.jit(gj.cholesky_with_jitter)(jnp.asarray(A))
    assert np.all(np.isfinite(L))
    assert float(jitter) == 1e-5  # the first ladder level that makes it positive definite
    np.testing.assert_allclose(L @ L.T, A + float(jitter) * np.eye(4), atol=1e-10)


def test_duplicate_inputs_with_tiny_noise_stay_finite():
    X = np.repeat(np.random.default_rng(0).uniform(size=(5, 2)), 3, axis=0)
    y = np.arange(15.0) / 15
    p = gj.GPParams.create(gj.make_kernel("rbf", [0.2, 0.2]), noise=1e-6 + 1e-12, noise_floor=1e-6)
    mask = np.ones(15, bool)
    assert np.isfinite(float(gj.log_marginal_likelihood(p, X, y, mask)))
    mu, var = gj.predict(gj.posterior(p, X, y, mask), X[:4])
    assert np.all(np.isfinite(mu)) and np.all(var > 0)


def test_sample_joint_moments():
    X, y, Xq = _data()
    p, _ = _params()
    post = gj.posterior(p, X, y, np.ones(len(X), bool))
    S = gj.sample_joint(jax.random.PRNGKey(0), post, Xq[:3], 20000)
    mu, cov = gj.joint_covariance(post, Xq[:3])
    sd = np.sqrt(np.diag(cov))
    assert np.all(np.abs(S.mean(0) - mu) < 5 * sd / np.sqrt(20000) + 1e-9)
    np.testing.assert_allclose(np.cov(S.T), cov, atol=0.05 * np.max(np.diag(cov)))


def test_new_data_and_hyperparameters_do_not_recompile():
    traces = []

    @jax.jit
    def f(params, X, y, mask, Xq):
        traces.append(1)
        return gj.predict(gj.posterior(params, X, y, mask), Xq)[0], gj.log_marginal_likelihood(params, X, y, mask)

    X, y, Xq = _data()
    p, _ = _params()
    mask = np.ones(len(X), bool)
    f(p, X, y, mask, Xq)
    p2 = gj.GPParams.create(gj.make_kernel("matern52", [0.1, 0.2, 0.3], 3.0), noise=0.1, mean=-1.0)
    mask2 = mask.copy()
    mask2[:3] = False
    out2 = f(p2, X + 0.01, -y, mask2, Xq)
    assert len(traces) == 1
    assert f._cache_size() == 1
    assert np.all(np.isfinite(out2[0]))


def test_prepare_data_scales_to_unit_cube_and_standardises():
    rng = np.random.default_rng(1)
    bounds = np.array([[-5.0, 10.0], [5.0, 30.0]])
    X = rng.uniform(bounds[0], bounds[1], size=(9, 2))
    y = rng.normal(size=9) * 7 + 3
    mask = np.arange(9) < 7
    Xu, ys, s = gj.prepare_data(X, y, mask, bounds)
    assert np.all((Xu >= 0) & (Xu <= 1))
    np.testing.assert_allclose(np.mean(ys[mask]), 0, atol=1e-12)
    np.testing.assert_allclose(np.std(ys[mask]), 1, rtol=1e-12)
    np.testing.assert_allclose(ys[~mask], 0)
    np.testing.assert_allclose(s.from_unit(Xu), X, rtol=1e-12)
    np.testing.assert_allclose(s.unstandardize(ys)[mask], y[mask], rtol=1e-12)


def test_float64_keeps_scipys_blas_on_one_thread_and_restores_it():
    # jaxlib's CPU LAPACK kernels call scipy's BLAS; its own thread pool made a 32-40 row triangular
    # inverse 16 ms instead of 0.04-0.05 ms on a busy 2-core CPU (docs/bench/blas_threads.json).
    # Inside float64(): one thread, the same bits; outside: the setting it had before.
    from gp_jax import linalg

    blas = linalg._scipy_blas()
    if blas is None:
        pytest.skip("scipy uses a system BLAS here, which gp_jax leaves alone")
    threads = lambda: [lib["num_threads"] for lib in blas.info()]  # noqa: E731
    with gj.float64():  # the GP's dtype, at a size where the pool took over (docs/bench/blas_threads.json)
        L = jnp.linalg.cholesky(jnp.eye(40, dtype=jnp.float64) * 2.0 + 0.1)
    inv = jax.jit(linalg.lower_triangular_inverse)
    with blas.limit(limits=2):
        outside = threads()
        with gj.float64(blas_threads=None):
            assert threads() == outside
            many = np.asarray(inv(L))
        with gj.float64():
            assert threads() == [1] * len(outside)
            one = np.asarray(inv(L))
        assert threads() == outside
    np.testing.assert_array_equal(one, many)


def test_blas_threads_must_be_a_positive_integer():
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="blas_threads: must be an integer >= 1 or None"):
            with gj.float64(blas_threads=bad):
                pass
