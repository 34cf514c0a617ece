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


# --- The fused step (mjx_hexa/sim/fused.py): the same physics, written out for this scene ---------

def _random_states(rng, fm, n, wall_x=1.0, radius=0.01):
    """n states near the wall (tip from 2 mm inside to 4 mm outside it), tilted up to ~0.2 rad,
    moving, with random motor states, and one of the four surfaces' friction."""
    import mujoco as mj

    for _ in range(n):
        quat = rng.normal(size=4) * np.array([1, 0.1, 0.1, 0.1])
        quat[0] = abs(quat[0]) + 1
        quat /= np.linalg.norm(quat)
        rot = np.zeros(9)
        mj.mju_quat2Mat(rot, quat)
        centre_x = wall_x - radius + rng.uniform(-0.002, 0.004)
        pos = np.array([centre_x, rng.uniform(-0.5, 0.5), rng.uniform(0.5, 1.5)]) - rot.reshape(3, 3) @ np.asarray(fm.tip)
        yield (np.concatenate([pos, quat]), rng.normal(size=6) * np.array([.2, .2, .2, .5, .5, .5]),
               rng.uniform(0, 8, size=6), float(rng.choice(list(mh.FRICTION_PRESETS.values()))))


# Airframes and settings the fused step must follow from the MJCF: the default, the Euler motor
# filter with another wall, timestep and tool, no tool mass, a stiff contact that refsafe clamps,
# and a rotor layout of one's own (docs/own_airframe.md).
_FUSED_PARAMS = [
    mh.HexaParams(),
    mh.HexaParams(motor_dyntype="filter", wall_x_m=1.7, timestep_s=0.001, tool_length_m=0.5),
    mh.HexaParams(tool_mass_kg=0.0, airframe_mass_kg=1.84),
    mh.HexaParams(contact_solref=(0.002, 0.5)),
    mh.HexaParams(rotor_positions_m=tuple((0.3 * np.cos(a), 0.3 * np.sin(a), 0.02 * (-1) ** i)
                                          for i, a in enumerate(np.radians([270, 90, 30, 210, 330, 150])))),
]


def test_fused_step_equals_mjx_on_other_airframes_and_settings():
    """In float64, on 8 random states of each setting of _FUSED_PARAMS: the accelerations and the
    4 pyramid edge forces equal `mjx.forward`'s, and one whole step (motor update, semi-implicit
    Euler, quaternion) equals `mjx.step`'s, to 1e-9; both regimes, in and out of contact, occur."""
    import dataclasses

    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    from mjx_hexa.sim import fused
    from mjx_hexa.sim.model import with_friction

    forward, step = jax.jit(mjx.forward), jax.jit(mjx.step)
    acc, fstep = jax.jit(fused.accelerations), jax.jit(fused.step)
    touching = 0
    with jax.enable_x64(True):
        for k, params in enumerate(_FUSED_PARAMS):
            scene = mh.make_scene(params, jnp.float64)
            fm = fused.scene_model(scene)
            rng = np.random.default_rng(k)
            for qpos, qvel, act, mu in _random_states(rng, fm, 8, wall_x=params.wall_x_m,
                                                       radius=params.tool_tip_radius_m):
                ctrl = rng.uniform(0, params.thrust_max_n, 6)
                model = with_friction(scene.model, jnp.float64(mu))
                d = scene.data0.replace(qpos=jnp.asarray(qpos), qvel=jnp.asarray(qvel),
                                        act=jnp.asarray(act), ctrl=jnp.asarray(ctrl))
                state = dataclasses.replace(fused.initial_state(qpos, act, jnp.float64),
                                            qvel=jnp.asarray(qvel), ctrl=jnp.asarray(ctrl))
                ref = forward(model, d)
                qacc, force = acc(fm, state, mu)
                np.testing.assert_allclose(np.asarray(qacc), np.asarray(ref.qacc), atol=1e-9, rtol=1e-9)
                np.testing.assert_allclose(np.asarray(force), np.asarray(ref._impl.efc_force), atol=1e-9, rtol=1e-9)
                nxt, mine = step(model, d), fstep(fm, state, mu)
                for name in ("qpos", "qvel", "act"):
                    np.testing.assert_allclose(np.asarray(getattr(mine, name)), np.asarray(getattr(nxt, name)),
                                               atol=1e-9, rtol=1e-9, err_msg=f"{name}, params {k}")
                touching += int(np.sum(np.asarray(force)) > 0)
    n = 8 * len(_FUSED_PARAMS)
    assert 0.2 * n <= touching <= 0.9 * n  # both regimes were checked


def test_fused_step_in_the_gpus_elementwise_form_equals_mjx():
    """The GPU's form of the fused step (`small.forced_forms("elementwise")`, on this CPU) in
    float64: one step from 10 random states near the wall equals `mjx.step` to 1e-9, in and out
    of contact (the CPU's form is the test above)."""
    import dataclasses

    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    from mjx_hexa.sim import fused, small
    from mjx_hexa.sim.model import with_friction

    touching = 0
    with jax.enable_x64(True), small.forced_forms("elementwise"):
        scene = mh.make_scene(mh.HexaParams(), jnp.float64)
        fm = fused.scene_model(scene)
        step, fstep = jax.jit(mjx.step), jax.jit(fused.step)
        rng = np.random.default_rng(3)
        for qpos, qvel, act, mu in _random_states(rng, fm, 10, radius=scene.params.tool_tip_radius_m):
            ctrl = rng.uniform(0, scene.params.thrust_max_n, 6)
            d = scene.data0.replace(qpos=jnp.asarray(qpos), qvel=jnp.asarray(qvel), act=jnp.asarray(act),
                                    ctrl=jnp.asarray(ctrl))
            state = dataclasses.replace(fused.initial_state(qpos, act, jnp.float64), qvel=jnp.asarray(qvel),
                                        ctrl=jnp.asarray(ctrl))
            ref, mine = step(with_friction(scene.model, jnp.float64(mu)), d), fstep(fm, state, mu)
            for name in ("qpos", "qvel", "act"):
                np.testing.assert_allclose(np.asarray(getattr(mine, name)), np.asarray(getattr(ref, name)),
                                           atol=1e-9, rtol=1e-9, err_msg=name)
            touching += int(float(mine.contact_force) > 0)
    assert 2 <= touching <= 9  # in and out of contact


@pytest.fixture(scope="session")
def fused_run(cpu_scene, check_setup):
    gains, task, spec = check_setup
    return mh.evaluate(cpu_scene, gains, task, spec, options=mh.RolloutOptions(physics="fused"), num_devices=1)


def test_fused_episodes_equal_mjx_in_float64(check_setup):
    """The check set's 8 episodes (2,250 control steps, 3 failure reasons) in float64: the tip of
    the fused step stays within 1e-8 m of mjx.step's (issue 14 asks 1e-4 m; measured 2.3e-11 m, benchmarks/fused_check.py),
    with the same failure reasons and times."""
    import jax
    import jax.numpy as jnp

    gains, task, spec = check_setup
    with jax.enable_x64(True):
        scene = mh.make_scene(mh.HexaParams(), jnp.float64)
        runs = [mh.evaluate(scene, gains, task, spec, options=mh.RolloutOptions(physics=p), num_devices=1)
                for p in ("mjx", "fused")]
    runs = [jax.tree_util.tree_map(np.asarray, r) for r in runs]
    np.testing.assert_array_equal(runs[1].failure_reason, runs[0].failure_reason)
    np.testing.assert_allclose(runs[1].failure_time_s, runs[0].failure_time_s, atol=1e-9)
    assert _max_tip_difference(runs[0], runs[1], mh.HexaParams().timestep_s) < 1e-8
    np.testing.assert_allclose(runs[1].mean_contact_force_n, runs[0].mean_contact_force_n, rtol=1e-6, atol=1e-9)


def test_fused_float32_episodes_keep_failure_reasons_and_errors(default_run, fused_run):
    """In float32 the contact's onset is resolved to ~1e-7 m (positions near 1 m), so either step's
    float32 episode can differ from its float64 one by millimetres (MJX's own: up to 2.7 mm on this
    set, docs/latency.md); what must hold is what the studies score: the failure reasons, and E_t
    to 0.5 % (different episodes of the set differ by > 10 %)."""
    np.testing.assert_array_equal(np.asarray(fused_run.failure_reason), np.asarray(default_run.failure_reason))
    np.testing.assert_allclose(np.asarray(fused_run.tracking_error_m),
                               np.asarray(default_run.tracking_error_m), rtol=5e-3)


def test_fused_refuses_what_it_does_not_model():
    from mjx_hexa.sim import fused

    with pytest.raises(ValueError, match="HexaParams.wall_contact"):
        fused.fused_model(mh.HexaParams(wall_contact=False))
    with pytest.raises(ValueError, match="pyramidal cone"):
        fused.fused_model(mh.HexaParams(contact_cone="elliptic"))
    with pytest.raises(ValueError, match="RolloutOptions.physics"):
        mh.RolloutOptions(physics="warp")
    with pytest.raises(ValueError, match="HexaParams.solver_iterations"):  # the bouncing 1-iteration contact
        fused.fused_model(mh.HexaParams(solver_iterations=1))
    scene = mh.make_scene()
    assert fused.scene_model(scene).mass.shape == ()
    with pytest.raises(ValueError, match="scene.model"):  # a flag the fused step would not see
        fused.scene_model(with_step_options(scene, StepOptions(disable=("contact",))))
    m = mh.build_model(mh.HexaParams())
    m.dof_armature[:] = 0.01
    with pytest.raises(ValueError, match="armature"):
        fused._check_model(m)
