"""Control allocation: the 6x6 map from rotor thrusts to body wrench, built from the compiled model."""

from __future__ import annotations

import jax.numpy as jnp
import mujoco
import numpy as np

from .small import any_, mv


def allocation_matrix(mj_model: mujoco.MjModel, body: str = "hexa") -> np.ndarray:
    """Allocation A (6, 6): column i is the body-frame wrench [force; torque] of unit thrust i.

    Read from the compiled model: the actuators' site frames relative to `body` and their gears
    (force along the site z axis, reaction torque gear[5] about it). Torques are about the body origin.
    """
    data = mujoco.MjData(mj_model)
    mujoco.mj_forward(mj_model, data)
    bid = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, body)
    r_body = data.xmat[bid].reshape(3, 3)
    p_body = data.xpos[bid]
    cols = []
    for i in range(mj_model.nu):
        if mj_model.actuator_trntype[i] != mujoco.mjtTrn.mjTRN_SITE:
            raise ValueError(f"actuator {i}: expected a site transmission")
        sid = mj_model.actuator_trnid[i, 0]
        r_site = r_body.T @ data.site_xmat[sid].reshape(3, 3)
        p_site = r_body.T @ (data.site_xpos[sid] - p_body)
        gear = mj_model.actuator_gear[i]
        force = r_site @ gear[:3]
        torque = np.cross(p_site, force) + r_site @ gear[3:]
        cols.append(np.concatenate([force, torque]))
    return np.stack(cols, axis=1)


def allocate(a_inv: jnp.ndarray, wrench: jnp.ndarray, thrust_max: float):
    """Rotor thrusts for a body wrench [force; torque] (6,), clipped to [0, thrust_max].

    Returns:
      thrust: (6,) clipped thrusts (N); saturated: bool, True when any rotor was clipped.
    """
    u = mv(a_inv, wrench)  # elementwise (`small`): one kernel fewer on the GPU than `@`
    clipped = jnp.clip(u, 0.0, thrust_max)
    return clipped, any_(u != clipped)
