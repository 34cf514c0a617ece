"""The scene an episode runs in: the MJX model of robot and wall, and the control law that drives it."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx
from mujoco.mjx._src.math import quat_to_mat

from .allocation import allocate, allocation_matrix
from .controller import impedance_wrench
from .model import HexaParams, build_model, put_model, to_dtype


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Scene:
    """Everything an episode needs that is fixed for a robot: the MJX model and data template, the
    inverse allocation and the hover thrusts. Array leaves are data; `params` is static."""

    model: mjx.Model
    data0: mjx.Data
    alloc_inv: jax.Array  # (6, 6)
    hover_thrust: jax.Array  # (6,) N
    params: HexaParams = dataclasses.field(metadata=dict(static=True))

    @property
    def dtype(self):
        return self.alloc_inv.dtype


def make_scene(params: HexaParams = HexaParams(), dtype=jnp.float32) -> Scene:
    """Compile the MJCF and build the scene in `dtype` (float32 is MJX's fast path; a float64
    scene needs JAX's 64-bit mode, `jax.enable_x64(True)`, where it is made and used)."""
    mj_model = build_model(params)
    alloc = allocation_matrix(mj_model)
    alloc_inv = np.linalg.inv(alloc)
    hover = alloc_inv @ np.array([0, 0, params.total_mass_kg * params.gravity_mps2, 0, 0, 0])
    model = put_model(mj_model, dtype)
    data0 = to_dtype(mjx.make_data(model), dtype)
    return Scene(model=model, data0=data0, alloc_inv=jnp.asarray(alloc_inv, dtype),
                 hover_thrust=jnp.asarray(hover, dtype), params=params)


def control_law(scene: Scene, physical_gains, qpos, qvel, cmd_pos, cmd_vel):
    """Rotor thrusts (6,) and saturation flag from the free-joint state (qpos (7,), qvel (6,)) and the
    command (identity orientation). Shared by the MJX rollout and the C MuJoCo benchmark baseline."""
    p = scene.params
    dtype = qpos.dtype
    kt, kr, kw, kv = physical_gains
    body_rot = quat_to_mat(qpos[3:7])
    linvel_b = body_rot.T @ qvel[:3]  # free joint: world linear, body angular velocity
    force, torque = impedance_wrench(body_rot, qpos[:3], qvel[3:6], linvel_b, jnp.eye(3, dtype=dtype),
                                     cmd_pos, jnp.zeros(3, dtype), cmd_vel, kt, kr, kw, kv,
                                     jnp.array([p.tool_length_m, 0.0, 0.0], dtype), p.total_mass_kg,
                                     p.gravity_mps2)
    return allocate(scene.alloc_inv.astype(dtype), jnp.concatenate([force, torque]), p.thrust_max_n)
