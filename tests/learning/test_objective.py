"""The objective: candidates of a search space become simulated episodes and the simulator's reward;
robust scoring is a mean over surfaces; several spaces share one joint batch."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_hexa as mh
from mjx_hexa.learning import GainObjective, Robust, evaluate_jointly

TASK = mh.make_task("circle", "glass", preset="fast", radius_m=0.05, speed_mps=0.5)
SPEC = mh.spec_for(TASK, phases="fast", settle_s=0.2, ramp_s=0.2, hold_s=0.1)
S4, S2 = mh.search_space("4d"), mh.search_space("2d")
# (runs = 2, k = 3, d = 4): the default gains, a stiffer set, and one that loses contact (soft and
# undamped normal to the wall, heavily damped along it)
X4 = np.array([[[6.0, 6.0, 8.0, 8.0], [12.0, 20.0, 6.0, 12.0], [0.78, 3.32, 0.01, 42.83]]] * 2)
X2 = np.array([[[6.0, 6.0], [3.0, 20.0]]] * 2)
FRICTIONS = (0.4, 1.4)


def _tasks(*mus):
    return jax.tree_util.tree_map(jnp.asarray, mh.stack_tasks(
        [dataclasses.replace(TASK, friction=np.asarray(mu)) for mu in mus]))


@pytest.fixture(scope="module")
def observed(scene):
    """The 4-D objective on three task batches, its robust wrapper, and a joint 2-D + 4-D batch. Each
    objective is jitted on its own: the three 4-D batches of one shape share one compiled program
    (one jit of all six calls compiled six rollouts: docs/testing.md, sixth session)."""
    o4, o2 = GainObjective(S4, SPEC), GainObjective(S2, SPEC)
    robust = Robust(o4, FRICTIONS)
    four = jax.jit(lambda sc, x, tasks: o4(sc, x, tasks))
    out = dict(single=four(scene, X4, _tasks(0.4, 1.4)), lo=four(scene, X4, _tasks(0.4, 0.4)),
               hi=four(scene, X4, _tasks(1.4, 1.4)),
               robust=jax.jit(lambda sc, x, tasks: robust(sc, x, tasks))(scene, X4, _tasks(0.4, 1.4)),
               joint=jax.jit(lambda sc, x2, x4, tasks: evaluate_jointly(sc, (o2, o4), (x2, x4), tasks))(
                   scene, X2, X4, _tasks(0.4, 1.4)),
               alone2=jax.jit(lambda sc, x, tasks: o2(sc, x, tasks))(scene, X2, _tasks(0.4, 1.4)))
    return jax.tree_util.tree_map(np.asarray, out)


def test_observation_is_the_simulators_reward(scene, observed):
    obs = observed["single"]
    assert obs.y.shape == (2, 3) and obs.y.dtype == np.float64
    gains = np.asarray(S4.expand(X4.reshape(6, 4)))
    tasks = mh.stack_tasks([dataclasses.replace(TASK, friction=np.asarray(mu)) for mu in (0.4,) * 3 + (1.4,) * 3])
    m = mh.evaluate(scene, gains, tasks, SPEC, learned_mask=S4.learned_mask())
    np.testing.assert_allclose(obs.y.ravel(), np.asarray(m.reward), rtol=1e-6)
    np.testing.assert_array_equal(obs.failed.ravel(), np.asarray(m.failed))
    np.testing.assert_allclose(obs.aux["tracking_error_m"].ravel(), np.asarray(m.tracking_error_m), rtol=1e-5)
    # the gains term is over the learned values (SPEC §4), so tied gains count once
    ok = ~obs.failed
    np.testing.assert_allclose(obs.aux["terms"]["gains"][ok], -0.15 * X4.mean(-1)[ok], rtol=1e-6)
    # a failed episode scores the failure reward, which is what the GP is told for it
    assert obs.failed[0, 2] and obs.y[0, 2] == mh.FAILURE_REWARD == GainObjective(S4, SPEC).failure_value
    assert not obs.failed[:, :2].any()


def test_robust_is_the_mean_over_surfaces(observed):
    r, lo, hi = observed["robust"], observed["lo"], observed["hi"]
    np.testing.assert_allclose(r.y, 0.5 * (lo.y + hi.y), rtol=1e-5)
    np.testing.assert_array_equal(r.failed, lo.failed | hi.failed)
    # the peak of the hopping contact force is the touchiest figure of a batch: float32 rounding of
    # another batch composition moves it by ~1e-4
    np.testing.assert_allclose(r.aux["peak_contact_force_n"],
                               np.maximum(lo.aux["peak_contact_force_n"], hi.aux["peak_contact_force_n"]),
                               rtol=1e-3)
    # the surfaces are really different: friction changes the score of a working gain set
    assert abs(lo.y[0, 1] - hi.y[0, 1]) > 1e-3


def test_joint_batch_equals_each_space_alone(observed):
    joint2, joint4 = observed["joint"]
    np.testing.assert_allclose(joint4.y, observed["single"].y, rtol=1e-5)
    np.testing.assert_allclose(joint2.y, observed["alone2"].y, rtol=1e-5)
    # each episode's gains term uses its own space: the 2-D one is the mean of (Kt_xx, Kt_yy)
    np.testing.assert_allclose(joint2.aux["terms"]["gains"], -0.15 * X2.mean(-1), rtol=1e-6)


def test_joint_batch_needs_one_episode_spec(scene):
    other = GainObjective(S2, dataclasses.replace(SPEC, hold_s=0.2))
    with pytest.raises(ValueError, match="one episode spec"):
        evaluate_jointly(scene, (GainObjective(S4, SPEC), other), (X4, X2), _tasks(0.4, 1.4))


def test_onset_margin_caps_a_safe_episodes_margin_at_its_onset_force():
    """GainObjective(onset_margin_n=F): a safe episode's margin is min(margin, clip(onset / F, 0, 1)),
    a failed one's stays as the rollout gave it; F must be a force > 0."""
    from mjx_hexa.learning.objective import AUX_FIELDS, ONSET_MARGIN_FLOOR
    from mjx_hexa.sim.rollout import Metrics

    n = 5
    fields = {k: np.zeros(n, np.float32) for k in AUX_FIELDS}
    fields.update(safety_margin=np.array([0.9, 0.9, 0.05, -0.8, 0.9], np.float32),
                  onset_force_n=np.array([0.02, 0.5, 0.5, 0.0, 0.0], np.float32),
                  failure_reason=np.zeros(n, np.int32))
    m = Metrics(reward=np.zeros(n, np.float32), terms={}, failed=np.array([False, False, False, True, False]),
                **{k: v for k, v in fields.items() if k != "failed"})
    space = mh.search_space("4d")
    spec = mh.spec_for(mh.make_task("circle", "glass", preset="fast"), phases="fast")
    plain = GainObjective(space, spec).observe(m, (1, n)).aux["safety_margin"]
    onset = GainObjective(space, spec, onset_margin_n=0.1).observe(m, (1, n)).aux["safety_margin"]
    np.testing.assert_allclose(plain[0], [0.9, 0.9, 0.05, -0.8, 0.9], rtol=1e-6)
    # 0.02 / 0.1; capped at 1; the margin; failed: as given; a safe episode with no onset force keeps
    # the floor, > 0 (the safe set's rows are those with margin > 0)
    np.testing.assert_allclose(onset[0], [0.2, 0.9, 0.05, -0.8, ONSET_MARGIN_FLOOR], rtol=1e-6)
    assert onset[0, 4] > 0
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="GainObjective.onset_margin_n: must be None or a force > 0"):
            GainObjective(space, spec, onset_margin_n=bad)
