"""Shared, compiled-once fixtures for the simulation tests (each MJX jit costs seconds on CPU)."""


import numpy as np
import pytest

import mjx_hexa as mh


@pytest.fixture(scope="session")
def free_point_path():
    """A user path: a fixed point 0.5 m in front of the wall (free flight, no contact)."""
    import jax.numpy as jnp

    def pos_vel(t, task, wall_x_m):
        p = jnp.stack([wall_x_m - 0.5 + 0.0 * t, task.center_y_m + task.radius_m, task.center_z_m])
        return p, jnp.zeros(3, p.dtype)

    return mh.Path("free_point", pos_vel, lambda task: 1.0 + 0.0 * task.radius_m)


@pytest.fixture(scope="session")
def reference_results(scene):
    """Default gains on the 8 reference tasks (circle, square x 4 surfaces), with traces."""
    tasks = mh.stack_tasks([mh.make_task(sh, s) for sh in ("circle", "square")
                            for s in mh.FRICTION_PRESETS])
    spec = mh.spec_for(tasks, record_every=50)
    m = mh.evaluate(scene, np.stack([mh.DEFAULT_GAINS] * 8), tasks, spec)
    return tasks, spec, m
