"""Safety model (closed form), safe acquisition step (constraint, fallback, batch), log coordinates,
and safe BO against plain BO on synthetic problems with a known unsafe region and optimum."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import norm

from gp_jax import GPParams, bo, coordinates, make_kernel, safe_search, safety
from gp_jax import safe_test_functions as stf


@pytest.fixture(autouse=True)
def x64():
    # The GP algebra asks for float64 by dtype; this makes sure the process can give it.
    with jax.enable_x64(True):
        yield


# One jit boundary per entry point (eager dispatch of the scans and while loops is slow).
condition = jax.jit(safety.condition_safety_model)
prob_safe = jax.jit(safety.probability_safe)
maximize = jax.jit(safe_search.maximize_safe, static_argnums=(1,))
fit_binary = jax.jit(lambda k, X, m, mask: safety.fit_safety_model(k, X, m, mask, num_restarts=2, num_steps=30))
batch = jax.jit(safe_search.propose_safe_batch, static_argnums=(9, 10))
propose = jax.jit(safe_search.propose_safe, static_argnums=(0, 1))


def right(x):
    return x[0]


def left(x):
    return -x[0]


def np_rbf(A, B, ls, var):
    return var * np.exp(-0.5 * np.sum(((A[:, None, :] - B[None, :, :]) / ls) ** 2, -1))


# --------------------------------------------------------------------------- log coordinates
def test_log_coordinates_round_trip_and_fixed_points():
    lo, hi = np.full(12, 0.01), np.full(12, 50.0)
    bounds = np.stack([lo, hi])
    rng = np.random.default_rng(0)
    gains = np.exp(rng.uniform(np.log(lo), np.log(hi), size=(64, 12)))
    u = np.asarray(coordinates.log_to_unit(gains, bounds))
    assert u.dtype == np.float64 and np.all((u >= 0) & (u <= 1))
    np.testing.assert_allclose(coordinates.log_from_unit(u, bounds), gains, rtol=1e-13)
    U = rng.uniform(size=(16, 12))
    np.testing.assert_allclose(coordinates.log_to_unit(coordinates.log_from_unit(U, bounds), bounds), U,
                               atol=1e-13)
    # Ends and the geometric midpoint: equal ratios are equal steps.
    np.testing.assert_array_equal(coordinates.log_from_unit(np.zeros(12), bounds), lo)
    np.testing.assert_allclose(coordinates.log_from_unit(np.ones(12), bounds), hi, rtol=1e-14)
    np.testing.assert_allclose(coordinates.log_to_unit(np.sqrt(lo * hi), bounds), 0.5, atol=1e-14)
    wrapped = coordinates.in_log_coordinates(lambda G: jnp.sum(G, axis=1), bounds)
    np.testing.assert_allclose(wrapped(u), gains.sum(axis=1), rtol=1e-12)


def test_log_coordinates_reject_non_positive_lower():
    with pytest.raises(ValueError, match="lower > 0; dimension 1"):
        coordinates.log_to_unit(np.ones((1, 2)), np.array([[0.1, 0.0], [1.0, 1.0]]))
    with pytest.raises(ValueError, match="lower must be < upper"):
        coordinates.log_from_unit(np.ones((1, 2)), np.array([[0.1, 2.0], [1.0, 1.0]]))


# --------------------------------------------------------------------------- safety model
def test_probability_safe_matches_closed_form():
    X = np.array([[0.2], [0.55]])
    margin = np.array([0.8, -0.4])
    ls, var, noise = 0.2, 1.5, 1e-3
    params = GPParams.create(make_kernel("rbf", np.array([ls]), var), noise, 0.0, "zero")
    model = condition(params, X, margin, np.ones(2, bool))
    s = np.sqrt(np.mean(margin**2))
    Xq = np.array([[0.0], [0.3], [0.45], [0.9]])
    K = np_rbf(X, X, ls, var) + noise * np.eye(2)
    Ks = np_rbf(Xq, X, ls, var)
    mu = Ks @ np.linalg.solve(K, margin / s)
    sd = np.sqrt(var - np.sum(Ks * np.linalg.solve(K, Ks.T).T, axis=1))
    np.testing.assert_allclose(model.scale, s, rtol=1e-14)
    np.testing.assert_allclose(safety.probability_safe(model, Xq), norm.cdf(mu / sd), rtol=1e-9)
    np.testing.assert_allclose(safety.log_probability_safe(model, Xq), norm.logcdf(mu / sd), rtol=1e-9)
    m_mu, m_sd = safety.margin_moments(model, Xq)
    np.testing.assert_allclose(m_mu, s * mu, rtol=1e-9)
    np.testing.assert_allclose(m_sd, s * sd, rtol=1e-9)
    # Far from the data the zero-mean prior sits on the boundary: P(safe) = 1/2.
    np.testing.assert_allclose(safety.probability_safe(model, np.array([[40.0]])), 0.5, atol=1e-12)


def test_binary_margin_model_ranks_safe_above_failed():
    X = np.linspace(0.05, 0.95, 10)[:, None]
    failed = X[:, 0] > 0.6
    m = safety.binary_margin(failed)
    np.testing.assert_array_equal(m, np.where(failed, -1.0, 1.0))
    model = fit_binary(jax.random.PRNGKey(0), X, m, np.ones(10, bool))
    p = np.asarray(prob_safe(model, np.array([[0.25], [0.85]])))
    assert p[0] > 0.9 and p[1] < 0.1


def test_margin_helpers():
    np.testing.assert_allclose(safety.normalised_margin(np.array([0.0, 0.4, 0.8, 1.6]), 0.8), [1, 0.5, 0, -1])
    np.testing.assert_allclose(safety.combined_margin(np.array([[0.3, -0.1, 0.5], [0.2, 0.4, 0.9]])), [-0.1, 0.2])
    m = safety.time_to_failure_margin(np.array([True, True, False]), np.array([1.0, 3.0, 0.0]), 4.0,
                                      np.array([0.1, 0.1, 0.3]))
    np.testing.assert_allclose(m, [-0.75, -0.25, 0.3])


# --------------------------------------------------------------------------- safe acquisition step
def _one_d_safety():
    """Safe observations at 0.3..0.5 (margin 1 - 4 |x - 0.4|... > 0), unsafe at 0.9."""
    X = np.array([[0.3], [0.4], [0.5], [0.9]])
    margin = np.array([0.6, 1.0, 0.6, -1.0])
    params = safety.default_params(1, "matern52", 0.15, 1.0, 1e-4)
    return X, margin, condition(params, X, margin, np.ones(4, bool))


def test_maximize_safe_stays_probably_safe_and_beats_its_centre():
    X, margin, model = _one_d_safety()
    C, valid = safe_search.region_centres(X, X[:, 0], margin > 0, margin, np.ones(4, bool), 4)
    np.testing.assert_array_equal(valid, [True, True, True, False])
    np.testing.assert_allclose(C[0], [0.5])  # best safe point first
    for delta in (0.05, 0.2):
        # `right` wants to go right, into the unsafe region.
        x, v = maximize(jax.random.PRNGKey(1), right, model, delta, C, valid, 0.4)
        p = float(prob_safe(model, x[None])[0])
        assert p >= 1 - delta - 1e-12
        assert 0.5 < float(x[0]) <= 0.7 + 1e-12 and float(v) == pytest.approx(float(x[0]))
    # A larger delta accepts points further out.
    x05 = maximize(jax.random.PRNGKey(1), right, model, 0.05, C, valid, 0.4)[0]
    x20 = maximize(jax.random.PRNGKey(1), right, model, 0.2, C, valid, 0.4)[0]
    assert float(x20[0]) > float(x05[0])


def test_maximize_safe_falls_back_to_most_probably_safe_point():
    X = np.array([[0.2], [0.8]])
    margin = np.array([-0.5, -0.1])  # nothing safe observed
    model = condition(safety.default_params(1, "matern52", 0.1, 1.0, 1e-4), X, margin, np.ones(2, bool))
    C, valid = safe_search.region_centres(X, np.zeros(2), np.zeros(2, bool), margin, np.ones(2, bool), 2)
    np.testing.assert_allclose(C[0], [0.8])  # least unsafe first
    x, v = maximize(jax.random.PRNGKey(0), left, model, 0.05, C, valid, 0.5)
    assert float(v) == -np.inf
    grid = np.linspace(0.55, 1.0, 200)[:, None]  # the boxes around 0.8 and 0.2 cover [0, 0.45] and [0.55, 1]
    p_x = float(prob_safe(model, x[None])[0])
    assert p_x < 0.95 and p_x >= float(jnp.max(prob_safe(model, grid))) - 0.02


def test_batch_proposals_are_distinct_and_probably_safe():
    X, margin, model = _one_d_safety()
    y = -((X[:, 0] - 0.6) ** 2)
    rmask = margin > 0
    params = GPParams.create(make_kernel("matern52", np.array([0.2]), 1.0), 1e-4)
    C, valid = safe_search.region_centres(X, y, rmask, margin, np.ones(4, bool), 4)
    U, p = batch(jax.random.PRNGKey(0), params, X, (y - y.mean()) / y.std(), rmask, model, 0.05, C, valid, 3,
                 "ucb", 2.0, 0.4)
    assert U.shape == (3, 1)
    assert np.all(np.asarray(p) >= 0.95 - 1e-12)
    assert len(np.unique(np.round(np.asarray(U[:, 0]), 9))) == 3


def test_split_delta_holds_every_pick_of_a_round_to_delta_over_q():
    """batch_delta="split": each of q picks has P(safe) >= 1 - delta / q (the union bound for the
    round); "per_pick" lets a pick that the reward pulls toward the unsafe side sit at 1 - delta."""
    X, margin, _ = _one_d_safety()
    cfg = bo.BOConfig(dims=1, budget=8, n_init=4, q=3, acquisition="ucb", acq_param=2.0, fit_restarts=1,
                      fit_steps=5)
    state = bo.tell(cfg, bo.init(cfg, np.array([[0.0], [1.0]]), jax.random.PRNGKey(0)), X, X[:, 0],
                    failed=margin <= 0)  # the reward grows to the right, into the unsafe region
    margin_buf = np.concatenate([margin, np.zeros(4)])
    low = {}
    for split in ("per_pick", "split"):
        safe = safe_search.SafeSearchConfig(delta=0.3, batch_delta=split, safety_lengthscale=0.15,
                                            num_samples_per_box=64, num_steps=10)
        _, _, step = propose(cfg, safe, state, margin_buf, jax.random.PRNGKey(3))
        low[split] = float(np.min(np.asarray(step.p_safe)))
        assert bool(np.all(step.feasible))
    assert low["split"] >= 1 - 0.3 / 3 - 1e-9
    assert 1 - 0.3 - 1e-9 <= low["per_pick"] < 1 - 0.3 / 3
    with pytest.raises(ValueError, match="SafeSearchConfig.batch_delta"):
        safe_search.SafeSearchConfig(batch_delta="joint")


def test_delta_and_box_frac_are_data_no_recompile():
    X, margin, model = _one_d_safety()
    C, valid = safe_search.region_centres(X, X[:, 0], margin > 0, margin, np.ones(4, bool), 4)
    a = maximize(jax.random.PRNGKey(1), right, model, 0.05, C, valid, 0.4)[0]
    n = maximize._cache_size()  # jit wrappers of one function share a cache: count from here
    b = maximize(jax.random.PRNGKey(1), right, model, 0.2, C, valid, 0.3)[0]
    assert maximize._cache_size() == n and float(a[0]) != float(b[0])


def test_fitted_margin_lengthscales_stop_at_the_cap_so_few_points_vouch_only_so_far():
    # margins that vary along x0 only, on a 6 x 6 grid in [0.35, 0.65]^2: ML-II sends the flat
    # direction's lengthscale to its upper bound, and the bound decides how far past the data the
    # model vouches for safety along it
    g = np.linspace(0.35, 0.65, 6)
    X = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    margin = 0.5 + 0.5 * np.sin(20 * (X[:, 0] - 0.5))
    far, near = jnp.array([[0.55, 0.95]]), jnp.array([[0.55, 0.65]])  # 0.3 and 0 past the grid in x1
    out = {}
    for upper in (0.2, 1.0):
        cfg = safe_search.SafeSearchConfig(safety_hyperparameters="fit", safety_lengthscale=0.05,
                                           safety_lengthscale_bounds=(0.02, upper))
        model, info = jax.jit(lambda k, X, m, mk: safe_search.fit_safety(cfg, k, X, m, mk))(
            jax.random.PRNGKey(0), X, margin, np.ones(len(X), bool))
        ls = np.asarray(model.posterior.params.kernel.lengthscale)
        assert bool(info.ok) and ls[1] == pytest.approx(upper, rel=1e-6) and 0.02 < ls[0] < 0.2
        out[upper] = float(prob_safe(model, far)[0]), float(prob_safe(model, near)[0])
    assert out[1.0][0] > 0.999 and out[0.2][0] < 0.95  # uncapped: sure 0.3 away; capped: not at delta 0.05
    assert out[0.2][1] > 0.999  # at the edge of the data both are sure
    # safety_fit_until: the fit while fewer rows than that are observed (36 here), the fixed 0.05 after
    for until, expect in ((37, (None, 0.2)), (36, (0.05, 0.05)), (10, (0.05, 0.05))):
        cfg = safe_search.SafeSearchConfig(safety_hyperparameters="fit", safety_lengthscale=0.05,
                                           safety_lengthscale_bounds=(0.02, 0.2), safety_fit_until=until)
        model, _ = jax.jit(lambda k, X, m, mk: safe_search.fit_safety(cfg, k, X, m, mk))(
            jax.random.PRNGKey(0), X, margin, np.ones(len(X), bool))
        ls = np.asarray(model.posterior.params.kernel.lengthscale)
        assert ls[1] == pytest.approx(expect[1]) and (expect[0] is None or ls[0] == pytest.approx(expect[0]))
    with pytest.raises(ValueError, match="safety_fit_until must be >= 0, got -1"):
        safe_search.SafeSearchConfig(safety_fit_until=-1)


def test_a_fixed_lengthscale_per_dimension_vouches_far_along_the_long_one_only():
    # one safe point at the centre: a step along x1 (lengthscale 0.2) is the isotropic 0.2 model's
    # step, one along x0 (0.05) the isotropic 0.05 model's, so the model is bold along x1 only
    X, margin, mask, key = jnp.array([[0.5, 0.5]]), jnp.array([0.5]), np.ones(1, bool), jax.random.PRNGKey(0)

    def model(ls):
        return safe_search.fit_safety(safe_search.SafeSearchConfig(safety_lengthscale=ls), key, X, margin, mask)[0]

    along0, along1 = jnp.array([[0.6, 0.5]]), jnp.array([[0.5, 0.6]])
    aniso = model((0.05, 0.2))
    p0, p1 = float(prob_safe(aniso, along0)[0]), float(prob_safe(aniso, along1)[0])
    assert p0 == pytest.approx(float(prob_safe(model(0.05), along0)[0]), abs=1e-12)
    assert p1 == pytest.approx(float(prob_safe(model(0.2), along1)[0]), abs=1e-12)
    assert p1 > 0.7 > 0.6 > p0
    assert float(prob_safe(model((0.2, 0.2)), along0)[0]) == pytest.approx(float(prob_safe(model(0.2), along0)[0]),
                                                                         abs=1e-15)
    with pytest.raises(ValueError, match=r"SafeSearchConfig.safety_lengthscale must be one number or 2 \(one per dimension\), got 3"):
        model((0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match=r"SafeSearchConfig.safety_lengthscale\[1\] must be a number"):
        safe_search.SafeSearchConfig(safety_lengthscale=(0.1, "x"))
    with pytest.raises(ValueError, match=r"SafeSearchConfig.safety_lengthscale must be finite and > 0"):
        safe_search.SafeSearchConfig(safety_lengthscale=(0.1, 0.0))


def test_shell_sampling_finds_safe_steps_in_many_dimensions_where_uniform_boxes_find_none():
    # 12-D, one safe point at the centre, margin lengthscale 0.2, box 0.4, no refinement steps: a
    # uniform sample lies ~sqrt(12 / 3) = 2 lengthscales away, where P(safe) is near the prior, so
    # the only feasible candidate is the observed centre. Shells keep samples near it too.
    d = 12
    centre = jnp.full((1, d), 0.5)
    model = safe_search.fit_safety(safe_search.SafeSearchConfig(safety_lengthscale=0.2), jax.random.PRNGKey(0),
                                   centre, jnp.array([0.5]), np.ones(1, bool))[0]
    out = {}
    for sampling in safe_search.BOX_SAMPLING:
        x, value = jax.jit(safe_search.maximize_safe, static_argnums=(1,), static_argnames=("num_steps",
                                                                                            "box_sampling"))(
            jax.random.PRNGKey(1), right, model, 0.01, centre, np.ones(1, bool), 0.4, num_steps=0,
            box_sampling=sampling)
        out[sampling] = np.asarray(x), float(value)
    np.testing.assert_array_equal(out["uniform"][0], np.full(d, 0.5))  # repeats the observed point
    x = out["shells"][0]
    assert out["shells"][1] > 0.5 and np.all(np.abs(x - 0.5) <= 0.2 + 1e-12)  # a step along x0, inside the box
    assert float(prob_safe(model, jnp.asarray(x)[None])[0]) >= 0.99
    with pytest.raises(ValueError, match="SafeSearchConfig.box_sampling must be one of"):
        safe_search.SafeSearchConfig(box_sampling="gauss")


def test_line_steps_step_toward_the_best_sample_where_uniform_boxes_repeat_the_centre():
    # the 12-D case above: uniform samples are all infeasible, the observed centre is the only
    # candidate. With line steps the search goes part of the way from the centre toward the box's
    # sample of highest acquisition, as far as P(safe) >= 0.99 allows: a new point, not the centre.
    d = 12
    centre = jnp.full((1, d), 0.5)
    model = safe_search.fit_safety(safe_search.SafeSearchConfig(safety_lengthscale=0.2), jax.random.PRNGKey(0),
                                   centre, jnp.array([0.5]), np.ones(1, bool))[0]
    run = jax.jit(safe_search.maximize_safe, static_argnums=(1,), static_argnames=("num_steps", "line_steps"))
    x0, v0 = run(jax.random.PRNGKey(1), right, model, 0.01, centre, np.ones(1, bool), 0.4, num_steps=0)
    np.testing.assert_array_equal(np.asarray(x0), np.full(d, 0.5))
    x, v = run(jax.random.PRNGKey(1), right, model, 0.01, centre, np.ones(1, bool), 0.4, num_steps=0, line_steps=8)
    x = np.asarray(x)
    assert float(v) > float(v0) and not np.array_equal(x, np.full(d, 0.5))
    assert float(prob_safe(model, jnp.asarray(x)[None])[0]) >= 0.99 and np.all(np.abs(x - 0.5) <= 0.2 + 1e-12)
    # it lies on the segment to the box's best uniform sample (same key: the same samples), at 2^-j
    lo, hi = centre[0] - 0.2, centre[0] + 0.2
    P = lo + jax.random.uniform(jax.random.PRNGKey(1), (1, 256, d), jnp.float64)[0] * (hi - lo)
    target = np.asarray(P[int(np.argmax(jax.vmap(right)(P.at[0].set(centre[0]))))])
    t = (x - 0.5) / (target - 0.5)
    np.testing.assert_allclose(t, t[0], rtol=1e-9)
    assert np.log2(t[0]) == pytest.approx(round(np.log2(t[0])), abs=1e-9) and 0 < t[0] < 1
    with pytest.raises(ValueError, match="SafeSearchConfig.line_steps must be >= 0, got -1"):
        safe_search.SafeSearchConfig(line_steps=-1)


def test_failed_margin_floor_tells_the_safety_gp_a_failure_just_past_the_edge():
    # two safe rows and one failed row whose margin (-0.9: the share of the episode lost) is far
    # below 0. With floor -0.05 the proposal equals the one made with that row's margin at -0.05.
    cfg = bo.BOConfig(dims=1, budget=6, n_init=3, fit_restarts=1, fit_steps=5)
    bounds = np.array([[0.0], [1.0]])
    X, y, failed = np.array([[0.3], [0.5], [0.7]]), np.array([-1.0, -0.5, -100.0]), np.array([False, False, True])
    state = bo.tell(cfg, bo.init(cfg, bounds, jax.random.PRNGKey(0)), X, y, failed)
    margin = np.array([0.9, 0.6, -0.9, 0, 0, 0])
    small = dict(num_samples_per_box=32, num_restarts_per_box=1, num_steps=0)
    floored = safe_search.SafeSearchConfig(failed_margin_floor=-0.05, **small)
    plain = safe_search.SafeSearchConfig(**small)
    def propose(safe, m):  # one jit each: eager, the fit's pieces compile one by one (30 s)
        return jax.jit(lambda st, mm: safe_search.propose_safe(cfg, safe, st, mm, jax.random.PRNGKey(3)))(state, m)

    x_f, _, step_f = propose(floored, margin)
    x_m, _, step_m = propose(plain, np.array([0.9, 0.6, -0.05, 0, 0, 0]))
    np.testing.assert_array_equal(x_f, x_m)
    np.testing.assert_array_equal(step_f.p_safe, step_m.p_safe)
    # what the floor does to the safety GP: next to the failure it is less sure of harm
    mask = np.array([True] * 3 + [False] * 3)
    rows, near = jnp.array([[0.3], [0.5], [0.7], [0.0], [0.0], [0.0]]), jnp.array([[0.65]])
    p_raw, p_floor = (float(prob_safe(safe_search.fit_safety(plain, jax.random.PRNGKey(0), rows, jnp.asarray(m),
                                                             mask)[0], near)[0])
                      for m in (margin, np.array([0.9, 0.6, -0.05, 0, 0, 0])))
    assert p_raw < 0.5 < p_floor < 0.99  # still not safe enough to propose at delta 0.01
    for bad in (0.0, 0.3, -1.5):
        with pytest.raises(ValueError, match=r"SafeSearchConfig.failed_margin_floor must be in \[-1, 0\)"):
            safe_search.SafeSearchConfig(failed_margin_floor=bad)


def test_errors_name_the_field():
    X, margin, model = _one_d_safety()
    C, valid = safe_search.region_centres(X, X[:, 0], margin > 0, margin, np.ones(4, bool), 4)
    for bad in (0.0, 0.5, 1.2, -0.1, np.nan, np.array([0.1, 0.2])):
        with pytest.raises(ValueError, match=r"delta must be a scalar in the open interval \(0, 0.5\)"):
            safe_search.maximize_safe(jax.random.PRNGKey(0), right, model, bad, C, valid, 0.4)
    with pytest.raises(ValueError, match=r"box_frac must be a scalar in \(0, 1\]"):
        safe_search.maximize_safe(jax.random.PRNGKey(0), right, model, 0.05, C, valid, 1.5)
    with pytest.raises(ValueError, match="SafeSearchConfig.delta"):
        safe_search.SafeSearchConfig(delta=0.7)
    with pytest.raises(ValueError, match="SafeSearchConfig.safety_lengthscale"):
        safe_search.SafeSearchConfig(safety_lengthscale=0.0)
    with pytest.raises(ValueError, match="safety_hyperparameters"):
        safe_search.SafeSearchConfig(safety_hyperparameters="learned")
    params = safety.default_params(1)
    with pytest.raises(ValueError, match=r"margin must have length 4"):
        safety.condition_safety_model(params, X, margin[:3], np.ones(4, bool))
    with pytest.raises(ValueError, match=r"margin must be finite where observed"):
        safety.condition_safety_model(params, X, np.array([0.1, np.nan, 0.2, 0.3]), np.ones(4, bool))
    with pytest.raises(ValueError, match=r"mask must have shape \(4,\)"):
        safety.condition_safety_model(params, X, margin, np.ones(3, bool))
    cfg = bo.BOConfig(dims=1, budget=6, n_init=1)
    state = bo.tell(cfg, bo.init(cfg, np.array([[0.0], [1.0]]), jax.random.PRNGKey(0)), X[:1], np.zeros(1))
    with pytest.raises(ValueError, match=r"margin must have shape \(6,\) = \(budget,\)"):
        safe_search.propose_safe(cfg, safe_search.SafeSearchConfig(), state, np.zeros(4), jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="delta must be"):
        safe_search.propose_safe(cfg, safe_search.SafeSearchConfig(), state, np.zeros(6), jax.random.PRNGKey(0),
                                 delta=0.9)


# --------------------------------------------------------------------------- safe BO against plain BO
def _reward_config(dims, budget):
    # Shared by safe and plain BO: only the acquisition search differs.
    return bo.BOConfig(dims=dims, budget=budget, n_init=1, acquisition="logei", acq_param=0.0, optimizer="local",
                       fit_optimizer="lbfgs", fit_restarts=2, fit_steps=30, box_frac=0.2, num_samples_per_box=128,
                       num_restarts_per_box=2, num_steps=20)


def _compare(problem, budget, seeds):
    cfg = _reward_config(problem.dims, budget)
    safe = safe_search.SafeSearchConfig(num_samples_per_box=128, num_steps=20)
    x0 = jnp.asarray(problem.safe_seed)[None]
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    safe_runs, margins, steps = jax.jit(jax.vmap(
        lambda k: safe_search.run_safe_bo(cfg, safe, problem, problem.bounds, k, x0)))(keys)
    plain_runs = jax.jit(jax.vmap(lambda k: bo.run_bo(cfg, problem.with_failures(), problem.bounds, k, x0)))(keys)
    out = {}
    for name, runs in (("safe", safe_runs), ("plain", plain_runs)):
        unsafe = np.asarray(jax.vmap(bo.num_failures)(runs))
        regret = problem.optimum_value - np.asarray(jax.vmap(safe_search.best_safe)(runs)[1])
        out[name] = (unsafe, regret)
    # The stored margins are the problem's, and a row is failed exactly when its margin is not > 0.
    np.testing.assert_allclose(margins, problem.margin(safe_runs.X.reshape(-1, problem.dims)).reshape(seeds, -1))
    np.testing.assert_array_equal(np.asarray(safe_runs.failed), np.asarray(margins) <= 0)
    print(problem.name, {k: (v[0].tolist(), np.round(v[1], 4).tolist()) for k, v in out.items()})
    return out, steps


def test_safe_bo_2d_reaches_the_boundary_optimum_without_failures():
    problem = stf.safe_disk_bowl()  # 72 % of the square unsafe; optimum on the disk's edge
    out, steps = _compare(problem, budget=20, seeds=2)
    (safe_unsafe, safe_regret), (plain_unsafe, _) = out["safe"], out["plain"]
    assert np.all(safe_unsafe <= 1)
    assert np.all(safe_regret <= 5e-3)  # the value range over the safe disk is 0.36
    assert plain_unsafe.sum() >= safe_unsafe.sum() + 6
    assert np.asarray(steps.feasible).mean() >= 0.9


def test_safe_bo_6d_few_failures_and_near_optimum():
    problem = stf.safe_ellipsoid_linear()  # 0.2 % of the cube safe
    out, _ = _compare(problem, budget=30, seeds=1)
    (safe_unsafe, safe_regret), (plain_unsafe, _) = out["safe"], out["plain"]
    assert np.all(safe_unsafe <= 2)
    # The seed is 0.49 below the optimum (value 1.93).
    assert np.all(safe_regret <= 0.1)
    assert np.all(plain_unsafe >= safe_unsafe + 5)
