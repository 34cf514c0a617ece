"""The sliding contact at the default solver setting is converged and physical (issue: physics fidelity).

Each test states a fact that the 1-iteration solver broke (benchmarks/contact_convergence.py measures
both): the tip bounced 2-3 mm off the wall, the mean normal force was 18-370 % above the spring's
press force, E_t was 9-21 % high on the circle, and the glass tasks lost contact.
"""

import mujoco
import numpy as np
import pytest

import mjx_hexa as mh
from mjx_hexa.sim import failure, reference


def _press_force_n(gains, params=mh.HexaParams(), depth_m=0.05):
    return gains[0] / params.total_mass_kg * depth_m  # Kt_xx / m * Delta


def test_default_solver_setting_is_the_converged_one():
    assert mh.HexaParams().solver_iterations == 4
    assert mh.DIFFERENTIABLE_ITERATIONS == 1


def test_mean_normal_force_while_sliding_is_the_spring_press_force(reference_results):
    _, _, m = reference_results
    press = _press_force_n(mh.DEFAULT_GAINS)
    np.testing.assert_allclose(np.asarray(m.mean_contact_force_n), press, rtol=0.03)


def test_contact_is_held_for_the_whole_trace_on_default_gains(reference_results):
    _, spec, m = reference_results
    assert not np.any(np.asarray(m.failed))
    np.testing.assert_array_equal(np.asarray(m.contact_fraction), 1.0)
    # The friction constraint still lifts the sliding tip, but by less than the soft-contact width
    # (1 mm); the 1-iteration solver bounced it 2-3 mm off the wall.
    assert np.all(np.asarray(m.max_gap_m) < spec.contact_margin_m)
    assert spec.contact_margin_m == pytest.approx(0.001)


def test_circle_tracking_error_matches_first_principles(reference_results):
    tasks, _, m = reference_results
    for i, surface in enumerate(mh.FRICTION_PRESETS):  # rows 0..3: the circle on the four surfaces
        task = mh.make_task("circle", surface)
        estimate = reference.circle_tracking_error_estimate_m(mh.DEFAULT_GAINS, task)
        assert float(m.tracking_error_m[i]) == pytest.approx(estimate, rel=0.10), surface
    # More friction, more lag: E_t grows from glass to silver.
    assert np.all(np.diff(np.asarray(m.tracking_error_m)[:4]) > 0)


@pytest.fixture(scope="module")
def fast_pair(scene):
    """Default gains, and gains too soft normal to the wall to reach it (Kt_xx at its lower bound:
    lost_contact half a second into the trace), on the fast circle (silver), in MJX and in C MuJoCo."""
    task = mh.make_task("circle", "silver", preset="fast")
    spec = mh.spec_for(task, phases="fast")
    bad = mh.DEFAULT_GAINS.copy()
    bad[0] = mh.GAIN_BOUNDS[0]
    gains = np.stack([mh.DEFAULT_GAINS, bad])
    m = mh.evaluate(scene, gains, task, spec)
    c = [reference.c_mujoco_episode(scene, g, task, spec) for g in gains]
    return m, c


def test_mjx_matches_c_mujoco_on_one_episode(fast_pair):
    m, c = fast_pair
    assert not bool(m.failed[0]) and not c[0]["failed"]
    assert c[0]["tracking_error_m"] == pytest.approx(float(m.tracking_error_m[0]), rel=0.02)
    assert c[0]["mean_contact_force_n"] == pytest.approx(float(m.mean_contact_force_n[0]), rel=0.05)


def test_mjx_and_c_mujoco_fail_for_the_same_reason(fast_pair):
    m, c = fast_pair
    assert bool(m.failed[1]) and c[1]["failed"]
    assert int(m.failure_reason[1]) == c[1]["failure_reason"] == failure.LOST_CONTACT
    assert np.isnan(float(m.tracking_error_m[1])) and np.isnan(c[1]["tracking_error_m"])
    assert c[1]["failure_time_s"] == pytest.approx(float(m.failure_time_s[1]), abs=0.01)


def test_failed_episode_has_no_tracking_error_but_a_finite_reward(fast_pair):
    m, _ = fast_pair
    assert float(m.reward[1]) == -100.0
    assert np.isnan(float(m.tracking_error_m[1])) and np.isnan(float(m.rotation_error_rad[1]))
    assert np.isfinite(float(m.tracking_error_m[0]))


@pytest.mark.parametrize("dyntype, tau_eff", [("filterexact", 0.0182), ("filter", 0.01718)])
def test_motor_lag_time_constant(dyntype, tau_eff):
    """Step the thrust command: after n steps the rotor reaches 1 - exp(-n dt / tau). The exact
    discretisation keeps the 0.0182 s constant at dt = 2 ms; MuJoCo's Euler filter shortens it."""
    params = mh.HexaParams(motor_dyntype=dyntype, wall_contact=False)
    model = mh.build_model(params)
    data = mujoco.MjData(model)
    data.ctrl[:] = 10.0
    n = 9  # 18 ms
    for _ in range(n):
        mujoco.mj_step(model, data)
    tau = -n * params.timestep_s / np.log(1.0 - data.act[0] / 10.0)
    assert tau == pytest.approx(tau_eff, rel=2e-3)


def test_bad_solver_settings_are_refused():
    with pytest.raises(ValueError, match="solver_iterations"):
        mh.HexaParams(solver_iterations=0)
    with pytest.raises(ValueError, match="motor_dyntype"):
        mh.HexaParams(motor_dyntype="integrator")
