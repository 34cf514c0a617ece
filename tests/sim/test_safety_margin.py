"""The safety margin (`sim.failure.step_margins`, `episode_margin`) agrees with the failure detector:
per state against `failure_reason`, and per episode against the failure flag on the fast task."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_hexa as mh
from mjx_hexa.sim import failure

CONTINUOUS = ("position_error", "speed", "angular_speed", "tilt", "penetration", "body_to_wall")
# The checks behind each failure reason (nonfinite: every margin NaN, the episode margin -1).
CHECKS_OF = {failure.DIVERGED: ("position_error", "speed", "angular_speed"),
             failure.CRASH_OR_FLIP: ("tilt", "penetration", "body_to_wall"),
             failure.LOST_CONTACT: ("no_contact",), failure.SATURATION: ("saturation",)}


def _with_rot(kr, kw):
    d = mh.DEFAULT_GAINS
    return np.r_[d[:3], [kr] * 3, [kw] * 3, d[9:]]


@pytest.fixture(scope="module")
def episodes(scene):
    """Default, expert and four gain sets whose attitude loop fails in four ways (benchmarks/
    stable_box.py's grid), and two 12-D draws from the thesis's box, on the fast circle."""
    rng = np.random.default_rng(1)
    gains = np.stack([mh.DEFAULT_GAINS, mh.EXPERT_GAINS, _with_rot(0.1, 0.1), _with_rot(6.0, 0.03),
                      _with_rot(9.0, 0.1), _with_rot(12.0, 0.1), *rng.uniform(0.01, 50.0, (2, 12))])
    task = mh.make_task("circle", "glass", preset="fast")
    spec = mh.spec_for(task, phases="fast")
    return spec, jax.tree_util.tree_map(np.asarray, mh.evaluate(scene, gains, task, spec))


def test_episode_fails_exactly_when_its_margin_is_not_positive(episodes):
    _, m = episodes
    assert m.failed[:2].tolist() == [False, False] and np.sum(m.failed) >= 4
    assert len(set(m.failure_reason[m.failed].tolist())) >= 3  # several kinds of failure
    np.testing.assert_array_equal(m.failed, m.safety_margin <= 0.0)
    assert np.all((m.safety_margin >= -1.0) & (m.safety_margin <= 1.0))


def test_each_check_margin_carries_its_failure(episodes):
    spec, m = episodes
    binding = np.min(np.stack([m.margins[k] for k in failure.MARGIN_NAMES]), axis=0)
    # the checks alone (no time term): > 0 for a safe episode, <= 0 for a failed one
    np.testing.assert_array_equal(binding > 0.0, ~m.failed)
    for i in np.flatnonzero(m.failed):
        assert min(m.margins[k][i] for k in CHECKS_OF[int(m.failure_reason[i])]) <= 0.0
    # a run-length failure stops as its run reaches the limit: margin exactly 0, run = the limit
    dt = mh.HexaParams().timestep_s * spec.control_decimation
    sat = m.failure_reason == failure.SATURATION
    assert np.any(sat)
    np.testing.assert_array_equal(m.margins["saturation"][sat], 0.0)
    np.testing.assert_allclose(m.longest_saturation_s[sat], spec.max_saturation_s, atol=dt / 2)
    # a failed episode's margin also says how early it failed: -(share of the episode lost)
    lost = m.failure_time_s[m.failed] / spec.duration_s - 1.0
    assert np.all(m.safety_margin[m.failed] <= lost + 1e-6)
    # the physical figures are the margins' own
    n_nc, _ = failure.run_limits(spec, mh.HexaParams())
    np.testing.assert_allclose(m.longest_no_contact_s, (1 - m.margins["no_contact"]) * n_nc * dt, atol=1e-5)
    c = math.cos(spec.max_tilt_rad)
    np.testing.assert_allclose(np.cos(m.peak_tilt_rad), c + m.margins["tilt"] * (1 - c), atol=1e-5)


def test_step_margins_have_the_sign_of_the_checks():
    """On random states around every threshold: failure_reason flags a continuous check iff its
    margin < 0, a run-length check iff its margin <= 0."""
    spec, params = mh.EpisodeSpec(trace_s=1.0), mh.HexaParams()
    n_nc, n_sat = failure.run_limits(spec, params)
    rng = np.random.default_rng(0)
    n = 4000
    c = math.cos(spec.max_tilt_rad)
    qpos = np.zeros((n, 7), np.float32)
    qpos[:, 0] = params.wall_x_m - params.arm_length_m + rng.normal(0, 0.01, n)
    qvel = rng.normal(0, 1, (n, 6)) * np.r_[[spec.max_speed_mps / 1.7] * 3, [spec.max_angular_speed_radps / 1.7] * 3]
    rot = np.tile(np.eye(3), (n, 1, 1))
    rot[:, 2, 2] = c + rng.normal(0, 0.02, n)
    tip = np.zeros((n, 3))
    tip[:, 0] = params.wall_x_m + spec.max_penetration_m + rng.normal(0, 0.005, n)
    cmd = tip + rng.normal(0, spec.max_position_error_m / 1.7, (n, 3))
    runs = (rng.integers(n_nc - 3, n_nc + 3, n), rng.integers(n_sat - 3, n_sat + 3, n))
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731

    def one(q, v, r, t, cp, nc, sat):
        def reason(nc_, sat_):
            return failure.failure_reason(spec, params, q, v, r, t, cp, nc_, sat_)
        margins = failure.step_margins(spec, params, q, v, r, t, cp, (nc, sat))
        continuous_fail = reason(False, False) != failure.OK
        return (continuous_fail, jnp.min(jnp.stack([margins[k] for k in CONTINUOUS])),
                margins["no_contact"], margins["saturation"])

    fail, m_cont, m_nc, m_sat = jax.jit(jax.vmap(one))(f32(qpos), f32(qvel), f32(rot), f32(tip), f32(cmd),
                                                       jnp.asarray(runs[0], jnp.int32), jnp.asarray(runs[1], jnp.int32))
    fail = np.asarray(fail)
    assert 0.2 < fail.mean() < 0.98  # both sides of the thresholds are sampled
    np.testing.assert_array_equal(fail, np.asarray(m_cont) < 0.0)
    np.testing.assert_array_equal(runs[0] >= n_nc, np.asarray(m_nc) <= 0.0)
    np.testing.assert_array_equal(runs[1] >= n_sat, np.asarray(m_sat) <= 0.0)


def test_onset_force_is_the_mean_normal_force_of_the_slides_first_second(scene):
    """Metrics.onset_force_n against the traced force (every control step): the mean over the first
    ONSET_WINDOW_S of the trace of the force of the steps the episode lived, 0 after a failure."""
    import dataclasses

    from mjx_hexa.sim.rollout import ONSET_WINDOW_S

    task = mh.make_task("circle", "glass", preset="fast")
    spec = dataclasses.replace(mh.spec_for(task, phases="fast"), record_every=1)
    weak = np.r_[[0.05] * 3, mh.DEFAULT_GAINS[3:]]  # a soft normal stiffness: never holds the wall
    # softer than the default: holds the wall, then loses it inside the window (fails at 2.17 s)
    late = np.r_[[1.5] * 3, mh.DEFAULT_GAINS[3:9], [2.0] * 3]
    m = jax.tree_util.tree_map(np.asarray, mh.evaluate(scene, np.stack([mh.DEFAULT_GAINS, mh.EXPERT_GAINS, weak, late]),
                                                       task, spec))
    t = m.trace["time_s"][0]
    dt = mh.HexaParams().timestep_s * spec.control_decimation
    window = m.trace["tracing"][0] & (t < spec.trace_start_s + ONSET_WINDOW_S)
    for i in range(4):
        lived = (t + dt <= m.failure_time_s[i] + 1e-6) if m.failed[i] else np.ones_like(window)
        expected = np.sum(m.trace["contact_force_n"][i][window & lived]) / np.sum(window)
        np.testing.assert_allclose(m.onset_force_n[i], expected, rtol=1e-5, atol=1e-7)
    assert m.onset_force_n[0] > 0 and m.onset_force_n[1] > 0  # both keep the wall
    assert m.failed[2:].tolist() == [True, True] and m.onset_force_n[2] == 0.0  # never touched
    fail_t = m.failure_time_s[3]  # touched, then failed inside the window: its force counts until then
    assert spec.trace_start_s < fail_t < spec.trace_start_s + ONSET_WINDOW_S and m.onset_force_n[3] > 0
    assert np.all(m.onset_force_n <= m.peak_contact_force_n + 1e-6)
