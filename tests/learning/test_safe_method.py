"""The safe learning method in the driver: lock-step with plain BO on the fast task (real episodes),
every proposal chosen under its predicted-safety constraint, margins told as observed, resume as a
replay; its settings' validation (SafeSearchConfig, the [safe] config section)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_hexa as mh
from gp_jax import bo, safe_search
from gp_jax.validation import FieldError
from mjx_hexa.app import config as cfgm
from mjx_hexa.learning import GainObjective, Method, Observation, driver
from mjx_hexa.sim.gains import search_space

SMALL = dict(fit_restarts=1, fit_steps=5, num_raw_samples=32, num_restarts=2, num_steps=3,
             num_samples_per_box=8, num_restarts_per_box=1, optimizer="local")
SAFE = safe_search.SafeSearchConfig(delta=0.1, box_frac=0.3, max_centres=4, num_samples_per_box=16,
                                    num_restarts_per_box=1, num_steps=3, coordinates="log")
N_INIT, Q = 3, 2


@pytest.fixture(scope="module")
def lockstep(scene):
    """Safe 12-D (log coordinates, 12d_stable) and plain 4-D BO in lock-step, 2 runs, 2 rounds, on a
    short fast circle (tiny.toml's task)."""
    task = mh.make_task("circle", "glass", preset="fast", radius_m=0.05, speed_mps=0.5)
    spec = mh.spec_for(task, phases="fast", settle_s=0.2, ramp_s=0.2, hold_s=0.1)
    methods = []
    for name, kind, space in (("safe", "safe", "12d_stable"), ("bo", "bo", "4d")):
        s = search_space(space)
        config = bo.BOConfig(dims=s.dim, budget=N_INIT + 2 * Q, n_init=N_INIT, q=Q, acquisition="logei",
                             acq_param=0.0, **SMALL)
        methods.append(Method(name, config, GainObjective(s, spec), kind=kind,
                              initial_points=(tuple(s.project(mh.DEFAULT_GAINS)),),
                              safe=SAFE if kind == "safe" else None))
    tasks = mh.broadcast_task(task, 2)
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(2))
    rounds = []
    result = driver.run(methods, scene, tasks, keys, on_round=rounds.append)
    return methods, scene, tasks, keys, result, rounds


def test_every_proposal_met_its_safety_constraint(lockstep):
    methods, _, _, _, result, rounds = lockstep
    state, hist = result.states[0], result.history[0]
    assert isinstance(state, safe_search.SafeState) and np.all(state.count == N_INIT + 2 * Q)
    # the initial design: the default gains, then points around them (the seed of the safe set)
    lo, hi = methods[0].objective.bounds
    np.testing.assert_array_equal(state.X[:, 0], np.broadcast_to(mh.DEFAULT_GAINS, (2, 12)))
    step = np.abs(np.log(state.X[:, 1:N_INIT] / state.X[:, :1])) / np.log(hi / lo)
    assert np.all(step <= SAFE.box_frac / 2 + 1e-12)
    assert np.all(np.isnan(state.p_safe[:, :N_INIT]))
    # every later row was proposed where the safety GP gave P(safe) >= 1 - delta
    p = state.p_safe[:, N_INIT:]
    assert np.all(np.isfinite(p)) and np.all(p >= 1.0 - SAFE.delta), p
    assert np.all((state.X >= lo) & (state.X <= hi))
    # the safety GP was told the margins the episodes reported; failed <=> margin <= 0
    np.testing.assert_array_equal(state.margin, hist.aux["safety_margin"])
    np.testing.assert_array_equal(state.failed, state.margin <= 0.0)
    assert [r.x[0].shape for r in rounds] == [(2, N_INIT, 12), (2, Q, 12), (2, Q, 12)]


def test_safe_method_resumes_bit_for_bit(lockstep):
    methods, scene, tasks, keys, full, rounds = lockstep
    # round 0 restored from a checkpoint of the safe states (margins and P(safe) included), round 1
    # replayed through the round program, round 2 run: one resumed run covers both resume paths
    replay = [tuple((r.x[i], r.obs[i]) for i in range(2)) for r in rounds[:2]]
    ckpt = driver.Checkpoint(1, driver.state_leaves(rounds[0].states))
    assert any(k.endswith(".margin") for k in ckpt.leaves) and any(k.endswith(".p_safe") for k in ckpt.leaves)
    seen = []
    resumed = driver.run(methods, scene, tasks, keys, on_round=seen.append, replay=replay, checkpoint=ckpt)
    assert [r.replayed for r in seen] == [True, True, False]
    assert [r.states is None for r in seen] == [True, False, False]
    for a, b in zip(jax.tree_util.tree_leaves(full.states), jax.tree_util.tree_leaves(resumed.states)):
        np.testing.assert_array_equal(a, b)


@dataclasses.dataclass(frozen=True)
class _NoMargin:
    bounds = np.stack([np.full(2, 0.1), np.ones(2)])
    failure_value = -100.0

    def __call__(self, scene, x, tasks):
        y = -jnp.sum(x ** 2, -1)
        return Observation(y=y, failed=jnp.zeros(y.shape, bool), aux={})


def test_safe_method_needs_margins_and_its_own_kind():
    config = bo.BOConfig(dims=2, budget=3, n_init=2, **SMALL)
    with pytest.raises(ValueError, match="aux\\['safety_margin'\\]"):
        driver.run([Method("s", config, _NoMargin(), kind="safe", initial_points=((0.5, 0.5),))],
                   None, jnp.zeros((1, 1)), jax.random.PRNGKey(0)[None])
    with pytest.raises(ValueError, match="safe settings are for kind 'safe'"):
        Method("b", config, _NoMargin(), safe=SAFE)
    # a margin lengthscale per dimension must match the space, checked when the method is made
    with pytest.raises(ValueError, match=r"safety_lengthscale must be one number or 2 \(one per dimension\), got 3"):
        Method("s", config, _NoMargin(), kind="safe", safe=safe_search.SafeSearchConfig(safety_lengthscale=(0.1, 0.1, 0.1)))
    assert Method("s", config, _NoMargin(), kind="safe",
                  safe=safe_search.SafeSearchConfig(safety_lengthscale=[0.1, 0.3])).safe.safety_lengthscale == (0.1, 0.3)


@pytest.mark.parametrize("field, value, match", [
    ("delta", 0.5, r"SafeSearchConfig\.delta must be a scalar in the open interval \(0, 0\.5\), got 0\.5"),
    ("delta", 0.0, r"SafeSearchConfig\.delta must be a scalar in the open interval"),
    ("box_frac", 1.5, r"SafeSearchConfig\.box_frac must be a scalar in \(0, 1\], got 1\.5"),
    ("num_steps", -1, r"SafeSearchConfig\.num_steps must be >= 0, got -1"),
    ("max_centres", 0, r"SafeSearchConfig\.max_centres must be >= 1, got 0"),
    ("coordinates", "cubic", r"SafeSearchConfig\.coordinates must be one of \['linear', 'log'\]"),
    ("delta", "small", r"SafeSearchConfig\.delta must be a number"),
])
def test_bad_safe_settings_name_the_field_and_range(field, value, match):
    with pytest.raises(FieldError, match=match):
        safe_search.SafeSearchConfig(**{field: value})
    # the [safe] section of a run config goes through the same validation
    with pytest.raises(cfgm.ConfigError, match="safe." + match.removeprefix(r"SafeSearchConfig\.").replace(
            " must", ": must", 1)):
        cfgm.validate({"safe": {field: value}})


def test_safe_section_is_safesearchconfig():
    keys = set(cfgm.DEFAULTS["safe"]) - set(cfgm.SAFE_OWN_KEYS)
    assert keys == set(safe_search.settings()) and not set(cfgm.SAFE_OWN_KEYS) & keys
    cfg = cfgm.load(None, ["safe.enabled=true", "safe.delta=0.1", "safe.coordinates=log"])
    assert cfg["safe"]["delta"] == 0.1 and cfg["safe"]["coordinates"] == "log"
    with pytest.raises(cfgm.ConfigError, match=r"safe\.bogus: unknown key"):
        cfgm.validate({"safe": {"bogus": 1}})
    with pytest.raises(ValueError, match="lower > 0"):  # log coordinates need positive bounds
        safe_search.init_safe(bo.BOConfig(dims=2, budget=3, n_init=2), SAFE, np.stack([np.zeros(2), np.ones(2)]),
                              jax.random.PRNGKey(0))
