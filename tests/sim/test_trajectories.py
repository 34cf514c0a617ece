"""Circle and square paths exactly as SPEC §2, and the episode phases."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_hexa as mh

WALL = 1.0


def _task(**kw):
    t = mh.make_task("circle", "glass", **kw)
    return jax.tree_util.tree_map(jnp.asarray, t)


def test_circle_matches_formula_and_closes():
    task = _task(radius_m=0.8, speed_mps=0.4, center_y_m=0.3, center_z_m=2.0)
    r, v = 0.8, 0.4
    ts = jnp.linspace(0, float(mh.trajectories.circle_duration(task)), 101)
    pos, vel = jax.vmap(lambda t: mh.circle_path(t, task, WALL))(ts)
    np.testing.assert_allclose(pos[:, 1], 0.3 + r * np.cos(v * ts / r), atol=1e-6)
    np.testing.assert_allclose(pos[:, 2], 2.0 + r * np.sin(v * ts / r), atol=1e-6)
    np.testing.assert_allclose(pos[:, 0], WALL)
    np.testing.assert_allclose(np.linalg.norm(vel, axis=1), v, rtol=1e-6)
    np.testing.assert_allclose(pos[0], pos[-1], atol=1e-6)
    # velocity is the time derivative of position
    dpos = jax.vmap(jax.jacfwd(lambda t: mh.circle_path(t, task, WALL)[0]))(ts)
    np.testing.assert_allclose(dpos, vel, atol=1e-6)


@pytest.mark.parametrize("s, expected", [
    (0.0, (1.0, 0.0)), (0.5, (1.0, 0.5)), (1.0, (1.0, 1.0)), (2.0, (0.0, 1.0)), (3.0, (-1.0, 1.0)),
    (4.0, (-1.0, 0.0)), (5.0, (-1.0, -1.0)), (6.0, (0.0, -1.0)), (7.0, (1.0, -1.0)), (8.0, (1.0, 0.0)),
])
def test_square_pieces(s, expected):
    """Half side r = 1 at v = 1: arc length s = v t walks the five pieces of SPEC §2."""
    task = _task(radius_m=1.0, speed_mps=1.0, center_y_m=0.0, center_z_m=0.0)
    pos, vel = mh.square_path(jnp.asarray(s), task, WALL)
    np.testing.assert_allclose(pos[1:], expected, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(vel), 1.0, rtol=1e-6)
    assert float(mh.trajectories.square_duration(task)) == pytest.approx(8.0)


def test_command_phases():
    task = _task(radius_m=0.2, speed_mps=0.5, depth_m=0.05)
    kw = dict(task=task, paths=mh.DEFAULT_PATHS, wall_x_m=WALL, settle_s=1.0, ramp_s=1.0, hold_s=0.5)
    p0, v0, s0, tr0 = mh.command(jnp.asarray(0.5), **kw)
    np.testing.assert_allclose(p0[0], WALL)  # settling on the surface, depth 0
    assert not bool(tr0) and np.allclose(v0, 0)
    p1, _, _, tr1 = mh.command(jnp.asarray(2.2), **kw)
    np.testing.assert_allclose(p1[0], WALL + 0.05, atol=1e-7)  # ramped to full depth
    assert not bool(tr1)
    p2, v2, s2, tr2 = mh.command(jnp.asarray(2.6), **kw)
    assert bool(tr2) and np.linalg.norm(v2) == pytest.approx(0.5, rel=1e-5)
    np.testing.assert_allclose(p2 - s2, [0.05, 0, 0], atol=1e-7)  # command = surface + depth


def test_spec_covers_longest_path():
    tasks = mh.stack_tasks([mh.make_task("circle", "glass"), mh.make_task("square", "silver")])
    spec = mh.spec_for(tasks)
    assert spec.trace_s == pytest.approx(8 * 1.0 / 0.2)
    assert spec.num_control_steps(0.002) == pytest.approx((2.5 + 40.0) / 0.002, abs=1)
    with pytest.raises(ValueError, match="phases"):
        mh.spec_for(tasks, phases="slowest")
