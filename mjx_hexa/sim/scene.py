"""The scene an episode runs in: the MJX model of robot and wall, and the control law that drives it."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from .allocation import allocate, allocation_matrix
from .controller import impedance_wrench
from .model import HexaParams, build_model, put_model, to_dtype
from .small import mtv, quat_to_mat


@dataclasses.dataclass(frozen=True)
class ControllerModel:
    """What the controller assumes about the robot, when that differs from the simulated airframe
    (model mismatch): the mass it compensates gravity with and divides translational gains by, and
    the inertia diagonal it divides rotational gains by. None: the simulated airframe's value
    (`HexaParams.total_mass_kg`, `HexaParams.airframe_inertia_kgm2`)."""

    mass_kg: float | None = None
    inertia_kgm2: tuple[float, float, float] | None = None

    def __post_init__(self):
        if self.mass_kg is not None and not (math.isfinite(self.mass_kg) and self.mass_kg > 0):
            raise ValueError(f"ControllerModel.mass_kg: allowed a finite number > 0 or None, "
                             f"got {self.mass_kg!r}")
        if self.inertia_kgm2 is not None:
            j = tuple(float(v) for v in self.inertia_kgm2)
            if len(j) != 3 or not all(math.isfinite(v) and v > 0 for v in j):
                raise ValueError(f"ControllerModel.inertia_kgm2: allowed 3 finite numbers > 0 or "
                                 f"None, got {self.inertia_kgm2!r}")
            object.__setattr__(self, "inertia_kgm2", j)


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
    # The controller's assumed mass and inertia; None (or None fields): the airframe's (`params`).
    controller: ControllerModel | None = dataclasses.field(default=None, metadata=dict(static=True))

    @property
    def dtype(self):
        return self.alloc_inv.dtype

    @property
    def controller_mass_kg(self) -> float:
        """Mass (kg) the controller compensates and scales translational gains by."""
        c = self.controller
        return self.params.total_mass_kg if c is None or c.mass_kg is None else c.mass_kg

    @property
    def controller_inertia_kgm2(self) -> tuple[float, float, float]:
        """Inertia diagonal (kg m^2) the controller scales rotational gains by."""
        c = self.controller
        return (self.params.airframe_inertia_kgm2 if c is None or c.inertia_kgm2 is None
                else c.inertia_kgm2)


def make_scene(params: HexaParams = HexaParams(), dtype=jnp.float32,
               controller: ControllerModel | None = None) -> Scene:
    """Compile the MJCF and build the scene in `dtype` (float32 is MJX's fast path; a float64
    scene needs JAX's 64-bit mode, `jax.enable_x64(True)`, where it is made and used).

    `controller` sets the mass and inertia the controller assumes (model mismatch); by default it
    assumes the simulated airframe's. The episode starts at the airframe's true hover thrusts."""
    mj_model = build_model(params)
    alloc = allocation_matrix(mj_model)
    alloc_inv = np.linalg.inv(alloc)
    hover = alloc_inv @ np.array([0, 0, params.total_mass_kg * params.gravity_mps2, 0, 0, 0])
    model = put_model(mj_model, dtype)
    data0 = to_dtype(mjx.make_data(model), dtype)
    return Scene(model=model, data0=data0, alloc_inv=jnp.asarray(alloc_inv, dtype),
                 hover_thrust=jnp.asarray(hover, dtype), params=params, controller=controller)


def rebuilt_in(scene: Scene, dtype) -> Scene:
    """`scene`'s airframe and controller model rebuilt in `dtype` (e.g. the float64 twin that exact
    gradients through contact need; `make_scene`'s note on 64-bit mode applies)."""
    return make_scene(scene.params, dtype, scene.controller)


def control_law(scene: Scene, physical_gains, qpos, qvel, cmd_pos, cmd_vel):
    """Rotor thrusts (6,) and saturation flag from the free-joint state (qpos (7,), qvel (6,)) and the
    command (identity orientation). Shared by the MJX rollout and the C MuJoCo benchmark baseline."""
    p = scene.params
    dtype = qpos.dtype
    kt, kr, kw, kv = physical_gains
    body_rot = quat_to_mat(qpos[3:7])
    linvel_b = mtv(body_rot, qvel[:3])  # free joint: world linear, body angular velocity
    force, torque = impedance_wrench(body_rot, qpos[:3], qvel[3:6], linvel_b, jnp.eye(3, dtype=dtype),
                                     cmd_pos, jnp.zeros(3, dtype), cmd_vel, kt, kr, kw, kv,
                                     jnp.array([p.tool_length_m, 0.0, 0.0], dtype), scene.controller_mass_kg,
                                     p.gravity_mps2)
    return allocate(scene.alloc_inv.astype(dtype), jnp.concatenate([force, torque]), p.thrust_max_n)
