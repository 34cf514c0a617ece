"""Reverse-mode gradients through MJX: exact in free flight, measured (not trusted) in contact."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_hexa as mh


@pytest.fixture(autouse=True, scope="module")
def _float64():
    """Float64 scenes need JAX's 64-bit mode where they are made and used."""
    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="module")
def scene64():
    """Float64 scene without the tip/wall pair: free flight with no constraint rows at all."""
    return mh.make_scene(mh.HexaParams(wall_contact=False), dtype=jnp.float64)


@pytest.fixture(scope="module")
def moving_free_path():
    """A point 0.5 m in front of the wall moving sideways at the task speed (free flight)."""

    def pos_vel(t, task, wall_x_m):
        v = task.speed_mps
        p = jnp.stack([wall_x_m - 0.5 + 0.0 * t, task.center_y_m + task.radius_m + v * t, task.center_z_m])
        return p, jnp.stack([0.0 * v, v, 0.0 * v])

    return mh.Path("free_line", pos_vel, lambda task: 0.3 + 0.0 * task.radius_m)


def test_free_flight_gradient_matches_central_differences(scene64, moving_free_path):
    opts = mh.RolloutOptions(paths=(moving_free_path,))
    task = jax.tree_util.tree_map(jnp.asarray, mh.make_task(0, "glass", depth_m=0.0, speed_mps=0.5,
                                                            shapes=("free_line",)))
    spec = mh.EpisodeSpec(trace_s=0.3, settle_s=0.05, ramp_s=0.0, hold_s=0.0, standoff_m=0.0,
                          max_no_contact_s=100.0)
    gains = jnp.asarray(mh.EXPERT_GAINS)
    f = jax.jit(lambda g: mh.reward_and_grad(scene64, g, task, spec, opts, objective="tracking_error_m"))
    value, grad = f(gains)
    fd = jax.jit(lambda g: mh.finite_difference_gradient(scene64, g, task, spec, 1e-6, opts,
                                                         objective="tracking_error_m"))(gains)
    assert float(value) > 0.005  # the command moves away from the tool: there is something to track
    assert np.all(np.isfinite(np.asarray(grad)))
    # Stated tolerance: 1e-6 of the gradient's norm, per component (the probe saw 1e-8 in float64).
    np.testing.assert_allclose(np.asarray(grad), np.asarray(fd), atol=1e-6 * float(jnp.linalg.norm(fd)))
    # Translational stiffness along the motion matters; the gradient is not trivially zero.
    assert abs(float(grad[1])) > 1e-4 * float(jnp.linalg.norm(grad))


def test_contact_gradient_is_finite_in_float64_and_smoothed_estimate_has_error_bars(scene):
    """In sliding contact the exact gradient exists and is finite in float64 (float32 overflows at
    contact onset, docs/simulation.md); whether it is right is measured by
    benchmarks/gradient_reliability.py. The smoothed estimate reports its own standard error, and a
    larger perturbation sample shrinks it."""
    task = jax.tree_util.tree_map(jnp.asarray, mh.make_task("circle", "silver", preset="fast"))
    spec = mh.EpisodeSpec(trace_s=0.3, settle_s=0.2, ramp_s=0.2, hold_s=0.1)
    scene64 = mh.make_scene(dtype=jnp.float64)
    value, grad = jax.jit(lambda g: mh.reward_and_grad(scene64, g, task, spec))(
        jnp.asarray(mh.DEFAULT_GAINS))
    assert np.isfinite(float(value)) and np.all(np.isfinite(np.asarray(grad)))
    gains = jnp.asarray(mh.DEFAULT_GAINS, jnp.float32)
    smooth = jax.jit(lambda k, n: mh.smoothed_gradient(k, scene, gains, task, spec, 0.05, n),
                     static_argnums=1)
    g8, se8 = smooth(jax.random.PRNGKey(0), 8)
    g64, se64 = smooth(jax.random.PRNGKey(1), 64)
    assert np.all(np.isfinite(np.asarray(g64))) and np.all(np.asarray(se64) >= 0)
    assert float(jnp.mean(se64)) < float(jnp.mean(se8))
