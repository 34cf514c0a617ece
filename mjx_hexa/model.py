"""The hexarotor-and-wall MJCF, built from physical parameters (SPEC §1-2), and its MJX form."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

# MJX prints "Failed to import warp" to stdout when its optional Warp backend is absent; we use the
# JAX backend only, so that line is noise in every command's output.
with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx

# Sliding friction coefficient tool-tip/wall of the four surfaces (SPEC §2, thesis Table 4.1).
FRICTION_PRESETS: dict[str, float] = {
    "glass": 0.40,
    "graphite": 0.80,
    "aluminum": 1.16,
    "silver": 1.40,
}

# Friction below this is simulated at this value (see with_friction).
MIN_FRICTION = 0.01

MOTOR_DYNTYPES = ("filterexact", "filter")
# The solver iteration count of the reverse-mode differentiable scene: MJX runs a single Newton
# iteration without its while loop only at 1 (see gradients.py for the modes and their cost).
DIFFERENTIABLE_ITERATIONS = 1

# Arm azimuth (deg, from body +x towards +y), and spin sign of rotors 1..6 (SPEC §1 table).
_ROTOR_AZIMUTH_DEG = (270.0, 90.0, 30.0, 210.0, 330.0, 150.0)
_ROTOR_SPIN = (+1.0, -1.0, +1.0, -1.0, -1.0, +1.0)


@dataclasses.dataclass(frozen=True)
class HexaParams:
    """Physical parameters of the robot and the scene. Changing any of them changes the MJCF.

    The defaults are the betaX-like platform of SPEC §1 and the wall of SPEC §2.
    """

    airframe_mass_kg: float = 1.73
    airframe_inertia_kgm2: tuple[float, float, float] = (0.05097, 0.05027, 0.09434)
    arm_length_m: float = 0.34
    rotor_height_m: float = 0.03
    rotor_tilt_rad: float = 0.820305  # 47 deg
    moment_constant_m: float = 0.0135
    thrust_max_n: float = 17.19
    motor_time_constant_s: float = 0.0182
    # "filterexact" integrates the first-order motor lag exactly (time constant 0.0182 s at any dt);
    # "filter" is MuJoCo's Euler step of it (effective constant 0.0172 s at dt = 2 ms).
    motor_dyntype: str = "filterexact"
    tool_length_m: float = 0.7
    # Choice: the tool rod carries the 0.11 kg that separates the airframe (1.73 kg) from the
    # controller's 1.84 kg, so the simulated total equals what the controller compensates.
    tool_mass_kg: float = 0.11
    tool_tip_radius_m: float = 0.01
    wall_x_m: float = 1.0
    timestep_s: float = 0.002
    gravity_mps2: float = 9.81
    # Constraint-solver settings used by every study, the benchmarks and the tests: 4 Newton
    # iterations is the smallest count at which E_t and the sliding force agree with 10 iterations to
    # 1 % on the 8 reference tasks (benchmarks/contact_convergence.py, docs/simulation.md). One
    # iteration (reverse-mode differentiable) makes the sliding tip bounce; see DIFFERENTIABLE_ITERATIONS.
    solver_iterations: int = 4
    solver_ls_iterations: int = 4
    default_friction: float = FRICTION_PRESETS["glass"]
    wall_contact: bool = True  # False drops the tip/wall pair: a scene of pure free flight
    contact_cone: str = "pyramidal"
    contact_solref: tuple[float, float] = (0.02, 1.0)  # MuJoCo default: time constant (s), damping ratio

    def __post_init__(self):
        if int(self.solver_iterations) < 1:
            raise ValueError(f"HexaParams.solver_iterations: must be >= 1, got {self.solver_iterations}")
        if self.motor_dyntype not in MOTOR_DYNTYPES:
            raise ValueError(f"HexaParams.motor_dyntype: allowed {list(MOTOR_DYNTYPES)}, "
                             f"got {self.motor_dyntype!r}")

    @property
    def total_mass_kg(self) -> float:
        return self.airframe_mass_kg + self.tool_mass_kg


def rotor_geometry(params: HexaParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ideal rotor positions (6, 3), thrust axes (6, 3) and spin signs (6,) in the body frame."""
    a = params.rotor_tilt_rad
    c30 = math.cos(math.radians(30.0))
    axes = np.array(
        [
            (-math.sin(a), 0.0, math.cos(a)),
            (-math.sin(a), 0.0, math.cos(a)),
            (math.sin(a) / 2, -c30 * math.sin(a), math.cos(a)),
            (math.sin(a) / 2, -c30 * math.sin(a), math.cos(a)),
            (math.sin(a) / 2, c30 * math.sin(a), math.cos(a)),
            (math.sin(a) / 2, c30 * math.sin(a), math.cos(a)),
        ]
    )
    az = np.radians(_ROTOR_AZIMUTH_DEG)
    pos = np.stack(
        [params.arm_length_m * np.cos(az), params.arm_length_m * np.sin(az),
         np.full(6, params.rotor_height_m)], axis=1
    )
    return pos, axes, np.array(_ROTOR_SPIN)


def _quat_z_to(axis: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of the shortest rotation taking +z onto `axis`."""
    z = np.array([0.0, 0.0, 1.0])
    axis = axis / np.linalg.norm(axis)
    cross = np.cross(z, axis)
    s = np.linalg.norm(cross)
    angle = math.atan2(s, float(axis @ z))
    if s < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    k = cross / s
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * k])


def build_mjcf(params: HexaParams = HexaParams()) -> str:
    """MJCF text of the scene: free-flying hexarotor with a tool rod, six filtered thrust actuators
    on tilted sites, and the wall x = wall_x_m as a half-space plane with one explicit contact pair
    (tool tip vs wall). All other collisions are disabled."""
    pos, axes, spin = rotor_geometry(params)
    ix, iy, iz = params.airframe_inertia_kgm2
    fmt = lambda v: " ".join(f"{x:.9g}" for x in v)  # noqa: E731
    sites = "\n".join(
        f'      <site name="rotor{i + 1}" pos="{fmt(pos[i])}" quat="{fmt(_quat_z_to(axes[i]))}" '
        f'size="0.06 0.005" type="cylinder" rgba="0.2 0.2 0.2 0.6"/>'
        for i in range(6)
    )
    actuators = "\n".join(
        f'    <general name="thrust{i + 1}" site="rotor{i + 1}" '
        f'gear="0 0 1 0 0 {spin[i] * params.moment_constant_m:.9g}" dyntype="{params.motor_dyntype}" '
        f'dynprm="{params.motor_time_constant_s:.9g}" gaintype="fixed" gainprm="1" biastype="none" '
        f'ctrllimited="true" ctrlrange="0 {params.thrust_max_n:.9g}" '
        f'actlimited="true" actrange="0 {params.thrust_max_n:.9g}"/>'
        for i in range(6)
    )
    # Thin rod about its centre, perpendicular axes.
    rod_inertia = params.tool_mass_kg * params.tool_length_m**2 / 12.0
    tool_inertial = (
        f'        <inertial pos="{params.tool_length_m / 2:.9g} 0 0" mass="{params.tool_mass_kg:.9g}" '
        f'diaginertia="{1e-3 * rod_inertia:.9g} {rod_inertia:.9g} {rod_inertia:.9g}"/>\n'
        if params.tool_mass_kg > 0 else "")
    contact = (
        f"""  <contact>
    <pair name="tip_wall" geom1="tip" geom2="wall" condim="3"
          solref="{params.contact_solref[0]:.9g} {params.contact_solref[1]:.9g}"
          friction="{params.default_friction:.9g} {params.default_friction:.9g} 0.005 0.0001 0.0001"/>
  </contact>
""" if params.wall_contact else "")
    return f"""<mujoco model="hexarotor_wall">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{params.timestep_s:.9g}" gravity="0 0 {-params.gravity_mps2:.9g}"
          iterations="{params.solver_iterations}" ls_iterations="{params.solver_ls_iterations}"
          integrator="Euler" cone="{params.contact_cone}">
    <flag eulerdamp="disable"/>
  </option>
  <visual><global offwidth="1280" offheight="720"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.85 0.85 0.82" rgb2="0.78 0.78 0.75"
             width="512" height="512"/>
    <material name="wallmat" texture="grid" texrepeat="8 8" reflectance="0.05"/>
  </asset>
  <worldbody>
    <light pos="-2 0 4" dir="1 0 -1" directional="true"/>
    <geom name="wall" type="plane" pos="{params.wall_x_m:.9g} 0 0" euler="0 {-math.pi / 2:.9g} 0"
          size="0 0 0.05" material="wallmat" contype="0" conaffinity="0"/>
    <body name="hexa" pos="0 0 1">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="{params.airframe_mass_kg:.9g}" diaginertia="{ix:.9g} {iy:.9g} {iz:.9g}"/>
      <geom name="frame" type="cylinder" size="0.12 0.02" mass="0" contype="0" conaffinity="0"
            rgba="0.15 0.35 0.75 1"/>
      <geom name="arms1" type="box" size="{params.arm_length_m:.9g} 0.01 0.008" euler="0 0 {math.pi / 2:.9g}"
            mass="0" contype="0" conaffinity="0" rgba="0.3 0.3 0.3 1"/>
      <geom name="arms2" type="box" size="{params.arm_length_m:.9g} 0.01 0.008" euler="0 0 {math.pi / 6:.9g}"
            mass="0" contype="0" conaffinity="0" rgba="0.3 0.3 0.3 1"/>
      <geom name="arms3" type="box" size="{params.arm_length_m:.9g} 0.01 0.008" euler="0 0 {-math.pi / 6:.9g}"
            mass="0" contype="0" conaffinity="0" rgba="0.3 0.3 0.3 1"/>
      <body name="tool" pos="0 0 0">
{tool_inertial}        <geom name="tool" type="capsule" fromto="0 0 0 {params.tool_length_m - 2 * params.tool_tip_radius_m:.9g} 0 0"
              size="0.006" mass="0" contype="0" conaffinity="0" rgba="0.8 0.5 0.1 1"/>
        <geom name="tip" type="sphere" pos="{params.tool_length_m - params.tool_tip_radius_m:.9g} 0 0" size="{params.tool_tip_radius_m:.9g}"
              mass="0" contype="0" conaffinity="0" rgba="0.9 0.1 0.1 1"/>
        <site name="tool_tip" pos="{params.tool_length_m:.9g} 0 0" size="0.005"/>
      </body>
{sites}
    </body>
  </worldbody>
{contact}  <actuator>
{actuators}
  </actuator>
</mujoco>
"""


def build_model(params: HexaParams = HexaParams()) -> mujoco.MjModel:
    """Compile the scene into a C MuJoCo model."""
    return mujoco.MjModel.from_xml_string(build_mjcf(params))


def friction_of(surface: str | float) -> float:
    """Sliding friction coefficient of a named preset (or a number, checked to be >= 0)."""
    if isinstance(surface, str):
        if surface not in FRICTION_PRESETS:
            raise ValueError(
                f"surface: unknown friction preset {surface!r}; allowed: {sorted(FRICTION_PRESETS)}"
            )
        return FRICTION_PRESETS[surface]
    mu = float(surface)
    if not math.isfinite(mu) or mu < 0.0:
        raise ValueError(f"friction: must be a finite number >= 0, got {surface!r}")
    return mu


def to_dtype(tree, dtype):
    """Cast floating leaves of a pytree to `dtype` and integer leaves to the matching width
    (int32 for float32), so that MJX runs in float32 even in a process with x64 enabled."""
    int_dtype = jnp.int64 if jnp.dtype(dtype) == jnp.float64 else jnp.int32

    def cast(x):
        if isinstance(x, (jax.Array, np.ndarray)):
            if jnp.issubdtype(x.dtype, jnp.floating):
                return jnp.asarray(x, dtype)
            if jnp.issubdtype(x.dtype, jnp.integer):
                return jnp.asarray(x, int_dtype)
        return x

    return jax.tree_util.tree_map(cast, tree)


def put_model(mj_model: mujoco.MjModel, dtype=jnp.float32) -> mjx.Model:
    """The MJX model on the default device, with floating fields in `dtype`."""
    return to_dtype(mjx.put_model(mj_model), dtype)


def with_friction(model: mjx.Model, mu: jax.Array) -> mjx.Model:
    """Replace the tip/wall sliding friction by `mu` (a traced scalar): data, never recompiles.

    Follows the Playground pattern of swapping `mjx.Model` fields, here under vmap over episodes.
    """
    # MuJoCo's pyramidal cone degenerates as mu -> 0 (edge forces blow up), so mu is floored.
    mu = jnp.maximum(mu, MIN_FRICTION)
    pf = model.pair_friction
    pf = pf.at[..., 0].set(mu).at[..., 1].set(mu)
    return model.replace(pair_friction=pf)
