"""Faster paths keep the physics: MJX option variants against the default model, and the
small-batch placement against `evaluate` (issue 14)."""

import mujoco
import numpy as np
import pytest

import mjx_hexa as mh
from mjx_hexa.sim import failure
from mjx_hexa.sim.placement import DEFAULT_CPU_MAX_BATCH, Placement, evaluate_placed
from mjx_hexa.sim.step_options import (
    PHYSICS_NEUTRAL_FLAGS,
    StepOptions,
    apply_step_options,
    with_step_options,
)

# Largest tip distance (m) allowed between a variant and the default over the check episodes.
TIP_TOLERANCE_M = 1e-4


def _check_gains():
    """The benchmark's physics-check set (benchmarks/profile_step.py `check_gains`): 5 gain vectors
    that finish the fast silver circle, 3 that fail (lost_contact, saturation, crash_or_flip;
    asserted below, so that the set keeps covering failures)."""
    import os
    import sys

    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "benchmarks"))
    from profile_step import check_gains

    return check_gains()


@pytest.fixture(scope="session")
def check_setup():
    task = mh.make_task("circle", "silver", preset="fast")
    # Reference phases and a 1 s trace window: 2,250 control steps at 500 Hz, tip trace every step.
    spec = mh.EpisodeSpec(trace_s=1.0, partial_trace=True, record_every=1)
    return _check_gains(), task, spec


@pytest.fixture(scope="session")
def cpu_scene():
    """The default scene committed to the CPU device, as `evaluate_placed` moves it (so the placed
    evaluation below reuses this program instead of compiling its own)."""
    import jax

    return jax.device_put(mh.make_scene(), jax.devices("cpu")[0])


@pytest.fixture(scope="session")
def default_run(cpu_scene, check_setup):
    gains, task, spec = check_setup
    return mh.evaluate(cpu_scene, gains, task, spec, num_devices=1)


@pytest.fixture(scope="session")
def neutral_run(cpu_scene, check_setup):
    gains, task, spec = check_setup
    fast = with_step_options(cpu_scene, StepOptions(disable=PHYSICS_NEUTRAL_FLAGS))
    return mh.evaluate(fast, gains, task, spec)


def _max_tip_difference(a, b, dt_ctrl):
    """Largest tip distance (m) over each episode's steps before the first failure of either run
    (over the episodes of the smaller batch)."""
    tip_a, tip_b = np.asarray(a.trace["tool_pos"]), np.asarray(b.trace["tool_pos"])
    worst = 0.0
    for i in range(min(tip_a.shape[0], tip_b.shape[0])):
        ends = [f for f in (float(a.failure_time_s[i]), float(b.failure_time_s[i])) if f > 0]
        n = tip_a.shape[1] if not ends else int(round(min(ends) / dt_ctrl))
        worst = max(worst, float(np.max(np.linalg.norm(tip_a[i, :n] - tip_b[i, :n], axis=-1))))
    return worst


def test_check_set_covers_success_and_three_failure_reasons(default_run):
    reasons = set(np.asarray(default_run.failure_reason).tolist())
    assert {failure.OK, failure.LOST_CONTACT, failure.SATURATION, failure.CRASH_OR_FLIP} <= reasons


def test_neutral_flags_keep_trajectories_and_failure_reasons(default_run, neutral_run):
    np.testing.assert_array_equal(np.asarray(neutral_run.failure_reason),
                                  np.asarray(default_run.failure_reason))
    dt = mh.HexaParams().timestep_s
    assert _max_tip_difference(default_run, neutral_run, dt) < TIP_TOLERANCE_M
    np.testing.assert_allclose(np.asarray(neutral_run.tracking_error_m),
                               np.asarray(default_run.tracking_error_m), rtol=1e-4)


def test_tip_difference_separates_different_episodes(default_run):
    """The check can fail: the default and expert gains' episodes (rows 0, 1) differ beyond it."""
    import jax

    a = jax.tree_util.tree_map(lambda x: np.asarray(x)[:1], default_run)
    b = jax.tree_util.tree_map(lambda x: np.asarray(x)[1:2], default_run)
    assert _max_tip_difference(a, b, mh.HexaParams().timestep_s) > 100 * TIP_TOLERANCE_M


def test_step_options_set_the_flags_on_a_copy():
    base = mh.build_model(mh.HexaParams())
    m = apply_step_options(base, StepOptions(disable=("sensor", "refsafe"), ls_iterations=2,
                                             jacobian="sparse"))
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_SENSOR
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_REFSAFE
    assert m.opt.ls_iterations == 2 and m.opt.jacobian == mujoco.mjtJacobian.mjJAC_SPARSE
    assert not base.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_SENSOR
    assert base.opt.ls_iterations == mh.HexaParams().solver_ls_iterations


@pytest.mark.parametrize("kwargs, field", [(dict(disable=("nope",)), "disable"),
                                           (dict(ls_iterations=0), "ls_iterations"),
                                           (dict(jacobian="band"), "jacobian")])
def test_step_options_reject_bad_values(kwargs, field):
    with pytest.raises(ValueError, match=f"StepOptions.{field}"):
        StepOptions(**kwargs)


def test_placement_rule_is_the_threshold():
    rule = Placement()
    assert rule.cpu_max_batch == DEFAULT_CPU_MAX_BATCH
    assert rule.platform_for(1, "gpu") == "cpu"
    assert rule.platform_for(DEFAULT_CPU_MAX_BATCH, "gpu") == "cpu"
    assert rule.platform_for(DEFAULT_CPU_MAX_BATCH + 1, "gpu") == "gpu"
    assert rule.platform_for(10_000, "cpu") == "cpu"
    assert Placement(cpu_max_batch=0).platform_for(1, "gpu") == "gpu"
    with pytest.raises(ValueError, match="Placement.cpu_max_batch"):
        Placement(cpu_max_batch=-1)
    with pytest.raises(ValueError, match="batch"):
        rule.platform_for(0, "gpu")


def test_placed_evaluation_gives_evaluates_metrics(default_run, check_setup):
    """The batch of 8 is at most cpu_max_batch, so it runs on the CPU device, with the metrics of
    `evaluate` on a CPU scene: the same failure reasons, E_t within 1 %, on a CPU-only host equal
    to the bit (the same compiled program)."""
    import jax

    gains, task, spec = check_setup
    scene = mh.make_scene()
    m = evaluate_placed(scene, gains, task, spec)
    assert {d.platform for d in m.reward.devices()} == {"cpu"}
    np.testing.assert_array_equal(np.asarray(m.failure_reason), np.asarray(default_run.failure_reason))
    np.testing.assert_allclose(np.asarray(m.tracking_error_m), np.asarray(default_run.tracking_error_m),
                               rtol=1e-2)
    if jax.default_backend() == "cpu":
        np.testing.assert_array_equal(np.asarray(m.reward), np.asarray(default_run.reward))


def test_episode_command_has_no_loop():
    """The command (both paths, selected by shape_id) compiles without a while loop: on a GPU each
    loop iteration costs a round trip to the host, in every control step."""
    import jax
    import jax.numpy as jnp

    task = jax.tree_util.tree_map(jnp.asarray, mh.make_task("square", "glass"))
    fn = jax.jit(lambda t, task: mh.command(t, task, mh.DEFAULT_PATHS, 1.0, 1.0, 1.0, 0.5))
    assert " while(" not in fn.lower(jnp.float32(3.0), task).compile().as_text()
