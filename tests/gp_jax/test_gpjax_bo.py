"""The BO loop: vmapped runs, performance against random search, hooks, recompilation, bad input."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gp_jax as gj
from gp_jax import bo
from gp_jax import fit as gj_fit

SMALL = dict(fit_restarts=3, fit_steps=50, num_raw_samples=512, num_restarts=4, num_steps=20)


def test_vmapped_runs_equal_one_by_one():
    f = gj.branin()
    # Adam's fixed steps: vmapped and single runs agree to 1e-8. (With the default L-BFGS fit the
    # last-bit differences of batched and single linear algebra change line-search decisions, and
    # later points differ by 1e-7..1e-6 relative: equal in distribution, not to the bit.)
    cfg = bo.BOConfig(dims=2, budget=16, n_init=6, acquisition="ei", acq_param=0.0, fit_optimizer="adam",
                      **SMALL)
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    many = jax.jit(jax.vmap(lambda k: bo.run_bo(cfg, f, f.bounds, k)))(keys)
    one = jax.jit(lambda k: bo.run_bo(cfg, f, f.bounds, k))
    for i, k in enumerate(keys):
        s = one(k)
        np.testing.assert_allclose(many.X[i], s.X, atol=1e-8)
        np.testing.assert_allclose(many.y[i], s.y, atol=1e-8)
        np.testing.assert_array_equal(many.obs_round[i], s.obs_round)
    assert many.X.shape == (3, 16, 2) and bool(np.all(many.mask))
    # History: initial design in round 0, then one observation per round.
    np.testing.assert_array_equal(many.obs_round[0], [0] * 6 + list(range(1, 11)))


# Hartmann-6 costs ~100 s on the 2-core CPU: it runs with `make test-slow`.
@pytest.mark.parametrize("fn,seeds", [(gj.branin, 5),
                                      pytest.param(gj.hartmann6, 5, marks=pytest.mark.slow)])
def test_bo_beats_random_search_in_50_evaluations(fn, seeds):
    f = fn()
    cfg = bo.BOConfig(dims=f.dims, budget=50, n_init=10, acquisition="logei", acq_param=0.0,
                      fit_restarts=4, fit_steps=50, num_raw_samples=1024, num_restarts=6, num_steps=25)
    keys = jax.random.split(jax.random.PRNGKey(42), seeds)
    S = jax.jit(jax.vmap(lambda k: bo.run_bo(cfg, f, f.bounds, k)))(keys)
    R = jax.jit(jax.vmap(lambda k: bo.run_random_search(cfg, f, f.bounds, k)))(keys)
    regret_bo = f.optimum_value - np.asarray(jax.vmap(bo.metrics)(S)["best"])
    regret_rs = f.optimum_value - np.asarray(jax.vmap(bo.metrics)(R)["best"])
    assert np.all(np.asarray(jnp.sum(S.mask, 1)) == 50)
    assert np.median(regret_bo) < 0.5 * np.median(regret_rs), (regret_bo, regret_rs)
    assert np.all(S.X >= f.bounds[0]) and np.all(S.X <= f.bounds[1])


def test_second_run_with_new_key_and_acq_param_does_not_recompile():
    f = gj.branin()
    cfg = bo.BOConfig(dims=2, budget=12, n_init=8, acquisition="ucb", acq_param=2.0, **SMALL)
    traces = []

    @jax.jit
    def run(key, kappa):
        traces.append(1)
        return bo.run_bo(cfg, f, f.bounds, key, acq_param=kappa)

    s1 = run(jax.random.PRNGKey(0), 1.0)
    s2 = run(jax.random.PRNGKey(1), 5.0)
    assert len(traces) == 1 and run._cache_size() == 1
    assert float(s2.acq_param) == 5.0 and not np.allclose(s1.X, s2.X)


def test_batched_rounds_local_optimizer_and_partial_last_round():
    f = gj.hartmann6()
    for method in ("kriging_believer", "thompson"):
        cfg = bo.BOConfig(dims=6, budget=19, n_init=5, q=4, optimizer="local", box_frac=0.05,
                          num_samples_per_box=32, num_restarts_per_box=2, batch_method=method,
                          thompson_features=128, thompson_candidates=128, **SMALL)
        assert cfg.num_rounds == 4  # 14 points in rounds of 4: the last round stores only 2
        s = jax.jit(lambda k: bo.run_bo(cfg, f, f.bounds, k))(jax.random.PRNGKey(3))
        assert int(s.count) == 19 and bool(np.all(s.mask))
        X = np.asarray(s.X)
        assert np.all(X >= 0) and np.all(X <= 1)
        D = np.max(np.abs(X[:, None] - X[None]), -1) + np.eye(19)
        assert D.min() > 1e-9
        np.testing.assert_array_equal(s.obs_round, [0] * 5 + [1] * 4 + [2] * 4 + [3] * 4 + [4] * 2)


def test_local_bo_proposals_stay_in_boxes_around_observations():
    f = gj.branin()
    cfg = bo.BOConfig(dims=2, budget=9, n_init=8, optimizer="local", box_frac=0.1,
                      num_samples_per_box=64, num_restarts_per_box=2, **SMALL)
    state = bo.init(cfg, f.bounds, jax.random.PRNGKey(0))
    X0 = bo.initial_points(cfg, state)
    state = bo.tell(cfg, state, X0, f(X0))
    x = np.asarray(jax.jit(functools.partial(bo.ask, cfg))(state, jax.random.PRNGKey(1)))
    half = 0.05 * (f.bounds[1] - f.bounds[0])
    assert x.shape == (1, 2)
    assert np.any(np.all(np.abs(x - np.asarray(X0)) <= half + 1e-9, axis=1))


def test_failure_hook_and_logistic_conditioning():
    cfg = bo.BOConfig(dims=2, budget=10, n_init=4, conditioning="logistic", logistic_l=0.5,
                      failure_value=-100.0, **SMALL)
    bounds = np.array([[0.0, 0.0], [1.0, 1.0]])
    state = bo.init(cfg, bounds, jax.random.PRNGKey(0))
    X0 = bo.initial_points(cfg, state)
    y0 = np.array([-3.0, np.nan, -1.0, np.inf])
    state = bo.tell(cfg, state, X0, y0)
    np.testing.assert_array_equal(state.failed[:4], [False, True, False, True])
    np.testing.assert_allclose(state.y[:4], [-3.0, -100.0, -1.0, -100.0])
    assert np.isnan(state.y_raw[1]) and np.isinf(state.y_raw[3])  # raw kept as returned
    assert float(state.r0) == -1.0  # best initial reward
    S = 1.0 / (1.0 + np.exp(-0.5 * (np.array([-3.0, -100.0, -1.0, -100.0]) + 1.0)))
    np.testing.assert_allclose(state.y_model[:4], S, rtol=1e-12)
    assert np.all(np.isfinite(state.y_model))
    # Explicitly flagged failures also get the failure value.
    state = bo.tell(cfg, state, np.array([[0.5, 0.5]]), np.array([2.0]), failed=np.array([True]))
    assert bool(state.failed[4]) and float(state.y[4]) == -100.0 and float(state.y_raw[4]) == 2.0
    m = bo.metrics(state)
    assert int(m["num_failures"]) == 3 and float(m["worst_seen"]) == -100.0
    np.testing.assert_allclose(m["best_so_far"][:5], [-3, -3, -1, -1, -1])
    np.testing.assert_allclose(m["mean_seen"], np.mean([-3, -100, -1, -100, -100]))
    # The GP can be fitted and asked on that state: no NaN reaches it. (ask is jitted here: eagerly,
    # each of its few hundred operations would compile on its own.)
    x = jax.jit(functools.partial(bo.ask, cfg))(state, jax.random.PRNGKey(1))
    assert np.all(np.isfinite(x)) and np.all((x >= 0) & (x <= 1))


def test_objective_returning_failed_flags_and_float32():
    cfg = bo.BOConfig(dims=2, budget=10, n_init=6, **SMALL)
    bounds = np.array([[0.0, 0.0], [1.0, 1.0]])

    def objective(x):
        y = -jnp.sum((x - 0.3) ** 2, axis=1).astype(jnp.float32)
        return y, x[:, 0] > 0.9  # "crashed" episodes

    s = jax.jit(lambda k: bo.run_bo(cfg, objective, bounds, k))(jax.random.PRNGKey(0))
    assert s.y.dtype == jnp.float64
    np.testing.assert_array_equal(s.failed, np.asarray(s.X[:, 0] > 0.9))
    assert np.all(np.where(s.failed, s.y == -100.0, True))


def test_bad_input_raises_value_error_naming_the_field():
    bounds = np.array([[0.0, 0.0], [1.0, 1.0]])
    cfg = bo.BOConfig(dims=2, budget=10, n_init=4, **SMALL)
    with pytest.raises(ValueError, match="bounds.*dimension 0"):
        bo.init(cfg, np.array([[1.0, 0.0], [0.0, 1.0]]), jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="bounds"):
        bo.init(cfg, np.zeros((2, 3)), jax.random.PRNGKey(0))
    state = bo.init(cfg, bounds, jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"x\[0, 1\].*outside bounds.*\[0.0, 1.0\]"):
        bo.tell(cfg, state, np.array([[0.5, 1.5]]), np.array([1.0]))
    with pytest.raises(ValueError, match="x must have 2 columns"):
        bo.tell(cfg, state, np.zeros((1, 3)), np.array([1.0]))
    with pytest.raises(ValueError, match="y must have length 1"):
        bo.tell(cfg, state, np.zeros((1, 2)), np.array([1.0, 2.0]))
    with pytest.raises(ValueError, match="failed must have shape"):
        bo.tell(cfg, state, np.zeros((1, 2)), np.array([1.0]), failed=np.array([True, False]))
    with pytest.raises(ValueError, match="no observations"):
        bo.ask(cfg, state, jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="n_init"):
        bo.BOConfig(dims=2, budget=5, n_init=6)
    with pytest.raises(ValueError, match="acquisition"):
        bo.BOConfig(dims=2, acquisition="thompson")
    # Eager GP entry points reject NaN observations and mismatched shapes.
    X = np.random.default_rng(0).uniform(size=(5, 2))
    y = np.array([0.1, np.nan, 0.3, 0.2, 0.0])
    p = gj.GPParams.create(gj.make_kernel("rbf", [0.3, 0.3]))
    with pytest.raises(ValueError, match="y must be finite"):
        gj.posterior(p, X, y, np.ones(5, bool))
    with pytest.raises(ValueError, match="y must be finite"):
        gj.fit_gp(jax.random.PRNGKey(0), X, y, np.ones(5, bool))
    with pytest.raises(ValueError, match="mask must have shape"):
        gj.log_marginal_likelihood(p, X, np.zeros(5), np.ones(4, bool))
    with pytest.raises(ValueError, match="kernel_kind"):
        gj.fit_gp(jax.random.PRNGKey(0), X, np.zeros(5), np.ones(5, bool), kernel_kind="linear")
    # NaN in a padded (masked-out) row is allowed: it never reaches the algebra.
    m = np.array([True, False, True, True, True])
    assert np.isfinite(float(gj.log_marginal_likelihood(p, X, np.where(m, y, 0.0), m)))


def test_test_functions_carry_their_facts():
    for f in (gj.branin(), gj.hartmann6(), gj.ackley(3), gj.rosenbrock(4)):
        vals = np.asarray(f(f.optimizers))
        np.testing.assert_allclose(vals, f.optimum_value, atol=1e-5)
        X = gj.uniform(jax.random.PRNGKey(0), 256, f.bounds)
        assert np.all(np.asarray(f(X)) <= f.optimum_value + 1e-9)  # maximisation form
        g = f.minimization()
        np.testing.assert_allclose(np.asarray(g(X)), -np.asarray(f(X)))
    assert dataclasses.is_dataclass(gj.branin())


def test_propose_keeps_the_fit_and_warm_start_starts_from_it():
    f = gj.branin()
    base = dict(dims=2, budget=12, n_init=6, acquisition="ei", acq_param=0.0, fit_restarts=1,
                fit_steps=0, num_raw_samples=64, num_restarts=2, num_steps=5)
    X0 = np.asarray(f.bounds[0]) + np.linspace(0.1, 0.9, 6)[:, None] * np.ptp(np.asarray(f.bounds), 0)
    key = jax.random.PRNGKey(3)
    custom = gj.GPParams.create(gj.make_kernel("matern52", jnp.asarray([0.2, 0.7]), 1.7), 0.03)
    leaves = lambda p: [np.asarray(a) for a in jax.tree_util.tree_leaves(p)]  # noqa: E731
    for warm in (False, True):
        cfg = bo.BOConfig(**base, fit_warm_start=warm)
        s = bo.tell(cfg, bo.init(cfg, f.bounds, key), X0, f(jnp.asarray(X0)))
        s = dataclasses.replace(s, gp_params=custom)
        # one program for both (eagerly, ask's few hundred operations would each compile)
        (x, s2), x_ask = jax.jit(lambda s_, k_, c=cfg: (bo.propose(c, s_, k_), bo.ask(c, s_, k_)))(s, key)
        # Zero fit steps from one start: the fit is its starting point, the stored state's
        # hyperparameters (warm) or the fixed default (cold); only gp_params changes.
        want = custom if warm else gj_fit.default_init(2, "matern52")
        for a, b in zip(leaves(s2.gp_params), leaves(want)):
            np.testing.assert_allclose(a, b, rtol=1e-12)
        np.testing.assert_array_equal(s2.X, s.X)
        np.testing.assert_array_equal(x, x_ask)
    # Inside run_bo the stored fit moves away from the default once there are fit steps.
    cfg = bo.BOConfig(**dict(base, fit_steps=20), fit_warm_start=True)
    s = jax.jit(lambda k: bo.run_bo(cfg, f, f.bounds, k))(key)
    assert not np.allclose(s.gp_params.kernel.lengthscale, 0.3)


def test_fit_options_are_validated():
    with pytest.raises(ValueError, match="fit_optimizer"):
        bo.BOConfig(dims=2, fit_optimizer="sgd")
    with pytest.raises(ValueError, match="fit_restarts"):
        bo.BOConfig(dims=2, fit_restarts=0)
