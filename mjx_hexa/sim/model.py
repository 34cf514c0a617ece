"""The hexarotor-and-wall MJCF, built from physical parameters (SPEC §1-2), and its MJX form."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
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
    # Your own rotor layout (docs/own_airframe.md): six body-frame rotor positions (m), thrust axes
    # (normalised here) and spin signs (+1 / -1: sign of the reaction torque about the axis). None
    # keeps the SPEC §1 layout built from arm_length_m, rotor_height_m and rotor_tilt_rad.
    rotor_positions_m: tuple[tuple[float, float, float], ...] | None = None
    rotor_axes: tuple[tuple[float, float, float], ...] | None = None
    rotor_spins: tuple[float, ...] | None = None

    def __post_init__(self):
        # Tuples, so that the params stay hashable (they are a static field of the Scene).
        for name in ("airframe_inertia_kgm2", "rotor_positions_m", "rotor_axes", "rotor_spins"):
            v = getattr(self, name)
            if isinstance(v, (list, tuple, np.ndarray)):
                v = tuple(tuple(float(x) for x in r) if np.ndim(r) else float(r) for r in v)
                object.__setattr__(self, name, v)
        validate_params(self)

    @property
    def total_mass_kg(self) -> float:
        return self.airframe_mass_kg + self.tool_mass_kg


NUM_ROTORS = 6
# An allocation matrix with a larger condition number cannot be inverted reliably in float32.
MAX_ALLOCATION_CONDITION = 1e4


def _bad(field, allowed, value):
    raise ValueError(f"HexaParams.{field}: allowed {allowed}, got {value!r}")


def validate_params(params: HexaParams) -> None:
    """Check a HexaParams; raises ValueError naming the field and its allowed range.

    Besides each value's range: a rotor layout whose allocation is rank-deficient (it cannot make
    every body wrench) and an airframe that its rotors cannot hover are refused."""
    def positive(name):
        v = getattr(params, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            _bad(name, "a finite number > 0", v)

    for name in ("airframe_mass_kg", "arm_length_m", "thrust_max_n", "motor_time_constant_s",
                 "tool_length_m", "tool_tip_radius_m", "timestep_s", "moment_constant_m"):
        positive(name)
    if isinstance(params.solver_iterations, bool) or int(params.solver_iterations) < 1:
        _bad("solver_iterations", "an integer >= 1", params.solver_iterations)
    if params.motor_dyntype not in MOTOR_DYNTYPES:
        _bad("motor_dyntype", list(MOTOR_DYNTYPES), params.motor_dyntype)
    for name in ("tool_mass_kg", "gravity_mps2"):
        v = getattr(params, name)
        if not (math.isfinite(v) and v >= 0):
            _bad(name, "a finite number >= 0", v)
    if not (math.isfinite(params.rotor_tilt_rad) and 0 <= params.rotor_tilt_rad < math.pi / 2):
        _bad("rotor_tilt_rad", "[0, pi/2)", params.rotor_tilt_rad)
    if params.tool_length_m <= 2 * params.tool_tip_radius_m:
        _bad("tool_length_m", f"> 2 * tool_tip_radius_m = {2 * params.tool_tip_radius_m}",
             params.tool_length_m)
    j = np.asarray(params.airframe_inertia_kgm2, dtype=np.float64)
    if j.shape != (3,) or not np.all(np.isfinite(j)) or np.any(j <= 0):
        _bad("airframe_inertia_kgm2", "3 finite principal moments > 0 (kg m^2)",
             params.airframe_inertia_kgm2)
    if np.any(j.sum() - 2 * j < -1e-12 * j.sum()):  # each moment <= the sum of the other two
        _bad("airframe_inertia_kgm2", "principal moments with Ixx + Iyy >= Izz (and permutations), "
             "as for any rigid body", params.airframe_inertia_kgm2)
    for name, width in (("rotor_positions_m", 3), ("rotor_axes", 3), ("rotor_spins", None)):
        v = getattr(params, name)
        if v is None:
            continue
        a = np.asarray(v, dtype=np.float64)
        shape = (NUM_ROTORS, width) if width else (NUM_ROTORS,)
        if a.shape != shape or not np.all(np.isfinite(a)):
            _bad(name, f"None or {NUM_ROTORS} finite {'(x, y, z) triples' if width else 'numbers'}", v)
        if name == "rotor_axes" and np.any(np.linalg.norm(a, axis=1) < 1e-9):
            _bad(name, "non-zero thrust directions", v)
        if name == "rotor_spins" and np.any(np.abs(a) != 1.0):
            _bad(name, "+1 or -1 for each rotor", v)
    a = geometric_allocation(params)
    rank = int(np.linalg.matrix_rank(a, tol=1e-9 * np.abs(a).max()))
    cond = float(np.linalg.cond(a)) if rank == NUM_ROTORS else math.inf
    if cond > MAX_ALLOCATION_CONDITION:
        fields = [n for n in ("rotor_positions_m", "rotor_axes", "rotor_spins")
                  if getattr(params, n) is not None] or ["rotor_tilt_rad", "arm_length_m"]
        raise ValueError(
            f"HexaParams.{' / '.join(fields)}: the rotor layout's allocation "
            f"matrix (6 x 6, thrusts -> body wrench) has rank {rank} and condition number "
            f"{cond:.3g}; allowed: rank 6 with condition number <= {MAX_ALLOCATION_CONDITION:g}, so "
            "that every force and torque can be produced (tilt or turn some rotors)")
    hover = np.linalg.solve(a, [0, 0, params.total_mass_kg * params.gravity_mps2, 0, 0, 0])
    if np.any(hover < -1e-9) or np.any(hover > params.thrust_max_n):
        raise ValueError(
            f"HexaParams.thrust_max_n: hovering {params.total_mass_kg:.4g} kg needs rotor thrusts "
            f"{np.array2string(hover, precision=3)} N; allowed: each in [0, thrust_max_n = "
            f"{params.thrust_max_n:g}] (raise thrust_max_n or lower the mass)")


def geometric_allocation(params: HexaParams) -> np.ndarray:
    """Allocation (6, 6) from the rotor geometry alone: column i = [a_i; p_i x a_i + s_i k a_i].

    Equals `allocation.allocation_matrix` of the compiled model (tested); used to check a layout
    before any MJCF is built."""
    pos, axes, spin = rotor_geometry(params)
    return np.stack([np.concatenate([axes[i], np.cross(pos[i], axes[i])
                                     + spin[i] * params.moment_constant_m * axes[i]])
                     for i in range(NUM_ROTORS)], axis=1)


def rotor_geometry(params: HexaParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotor positions (6, 3), unit thrust axes (6, 3) and spin signs (6,) in the body frame.

    The SPEC §1 layout, with any of `rotor_positions_m`, `rotor_axes`, `rotor_spins` that are set
    taking its place."""
    pos, axes, spin = _spec_rotor_geometry(params)
    if params.rotor_positions_m is not None:
        pos = np.asarray(params.rotor_positions_m, dtype=np.float64)
    if params.rotor_axes is not None:
        axes = np.asarray(params.rotor_axes, dtype=np.float64)
        axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    if params.rotor_spins is not None:
        spin = np.asarray(params.rotor_spins, dtype=np.float64)
    return pos, axes, spin


def _spec_rotor_geometry(params: HexaParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
    (int32 for float32): a scene made inside a 64-bit (x64) context is still a float32 scene."""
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


def simulated_friction(mu):
    """The sliding friction a step simulates for `mu`: MuJoCo's pyramidal cone degenerates as
    mu -> 0 (edge forces blow up), so mu is floored at MIN_FRICTION (`with_friction`, the fused step)."""
    return jnp.maximum(mu, MIN_FRICTION)


def with_friction(model: mjx.Model, mu: jax.Array) -> mjx.Model:
    """Replace the tip/wall sliding friction by `mu` (a traced scalar): data, never recompiles.

    Follows the Playground pattern of swapping `mjx.Model` fields, here under vmap over episodes.
    """
    mu = simulated_friction(mu)
    pf = model.pair_friction
    pf = pf.at[..., 0].set(mu).at[..., 1].set(mu)
    return model.replace(pair_friction=pf)
