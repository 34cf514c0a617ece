"""The scene's physics step written out for its one rigid body and its one contact (issue 14).

`mjx.step` is general: for this scene it runs kinematics over two bodies, a collision driver, a
constraint builder and a Newton solver with a while loop and a line search, as ~460 small XLA ops
and 3 loops per step (docs/latency.md). The scene has far less in it: one rigid body on a free
joint (the airframe and the welded tool), six first-order motors on fixed sites, gravity, and one
sphere/plane contact with a pyramidal friction cone of 4 edges. This module computes the same step
for exactly that, with no loop and no data-dependent control flow:

- smooth dynamics by Newton-Euler about the composite centre of mass, in MuJoCo's free-joint
  coordinates (world linear velocity of the body origin, body-frame angular velocity);
- the closed-form inverse of the free joint's mass matrix (its Schur complement is the inertia
  about the centre of mass);
- the contact rows, impedance, reference acceleration and regulariser as MJX builds them
  (`mjx._src.constraint`: `_kbi`, `_efc_contact_pyramidal`, `make_constraint`);
- the soft-constraint problem solved exactly: MuJoCo's primal problem for these 4 rows is the
  linear complementarity problem f >= 0, (A + R) f + (J a0 - aref) >= 0, complementary. Its 16
  active sets are all solved at once (4x4 Cholesky, unrolled) and the one of least dual cost is
  taken, which is the unique solution (any other candidate, clipped at 0, is feasible and costs
  more). MJX's Newton iterations converge to the same point; 4 iterations is the studies' setting;
- MJX's semi-implicit Euler step (velocity, then position with the new velocity; quaternion by
  the body rate), `filterexact`/`filter` motor lag with the activation clamp.

Every constant is read from the compiled MuJoCo model (mass matrix, actuator moments, geom
frames, `body_invweight0`, solref/solimp), so the step follows the MJCF. Scenes outside what this
covers (`_check_model`: no wall contact, an elliptic cone, another contact, armature, ...) are
refused with an error. MuJoCo stays the reference: tests/sim/test_fast_paths.py checks, in
float64, the accelerations and one step against MJX's on random states of five airframes and
settings, and the episodes against MJX's (tip within 1e-8 m over 2,250 control steps, the same
failure reasons)."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from . import small
from .allocation import allocation_matrix
from .model import HexaParams, build_model, simulated_friction

NUM_EDGES = 4  # condim 3, pyramidal: J_n +- mu J_t1, J_n +- mu J_t2


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FusedModel:
    """The constants of the step, read from the compiled model (see `fused_model`)."""

    mass: jax.Array  # () kg, airframe + tool
    com: jax.Array  # (3,) composite centre of mass in the body frame (m)
    inertia: jax.Array  # (3, 3) about the centre of mass, body frame (kg m^2)
    inertia_inv: jax.Array  # (3, 3)
    wrench: jax.Array  # (6, 6) unit actuator force -> [body force; body torque about the origin]
    tip: jax.Array  # (3,) tip sphere centre in the body frame (m)
    tip_radius: jax.Array  # () m
    wall_pos: jax.Array  # (3,) a point of the wall plane (world)
    frame: jax.Array  # (3, 3) contact frame rows: normal (wall -> robot), two tangents
    invweight: jax.Array  # () body_invweight0 of the tip's body (the wall's is 0)
    solref: jax.Array  # (2,) time constant (s), damping ratio
    solimp: jax.Array  # (5,) dmin, dmax, width, mid, power
    gravity: jax.Array  # (3,) m/s^2
    timestep: jax.Array  # () s
    act_blend: jax.Array  # (6,) act += (ctrl - act) * act_blend each step
    act_range: jax.Array  # (6, 2)
    ctrl_range: jax.Array  # (6, 2)
    impratio: jax.Array  # ()
    refsafe: bool = dataclasses.field(metadata=dict(static=True))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FusedState:
    """The state the step carries: the free joint, the motor states, the control, and the contact's
    total normal force of the last step (the sum of the pyramid edge forces, as MJX's efc_force)."""

    qpos: jax.Array  # (7,) position, quaternion (w, x, y, z)
    qvel: jax.Array  # (6,) world linear velocity of the body origin, body angular velocity
    act: jax.Array  # (6,) N
    ctrl: jax.Array  # (6,) N
    contact_force: jax.Array  # () N

    def replace(self, **changes) -> FusedState:
        return dataclasses.replace(self, **changes)


# Disable flags whose stage the fused step always runs (contact, constraint, gravity, actuation,
# ctrl clamping): a model with one of them set is refused. refsafe is honoured.
_REQUIRED_STAGES = ("contact", "constraint", "gravity", "actuation", "clampctrl")
# The solver iteration count from which the step is MJX's: MJX converges there (4 and 20
# iterations give the same episodes, benchmarks/fused_check.py); fewer, e.g.
# DIFFERENTIABLE_ITERATIONS, is another, unconverged contact.
MIN_SOLVER_ITERATIONS = 4


def _check_model(mj: mujoco.MjModel) -> None:
    problems = []
    if mj.njnt != 1 or mj.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE:
        problems.append("one free joint")
    if (np.any(mj.dof_armature != 0) or np.any(mj.dof_frictionloss != 0) or np.any(mj.jnt_stiffness != 0)
            or np.any(mj.body_gravcomp != 0)):
        problems.append("no armature, friction loss, joint stiffness or gravity compensation")
    if mj.neq or mj.ntendon:
        problems.append("no equality constraints or tendons")
    if np.any(mj.actuator_forcelimited) or np.any(mj.actuator_trnid[:, 1] != -1):
        problems.append("actuators without force limits or reference sites")
    if mj.opt.density != 0 or mj.opt.viscosity != 0 or np.any(mj.opt.wind != 0):
        problems.append("no fluid forces")
    if mj.opt.enableflags & mujoco.mjtEnableBit.mjENBL_OVERRIDE:
        problems.append("no contact override")
    off = [f for f in _REQUIRED_STAGES if mj.opt.disableflags & getattr(mujoco.mjtDisableBit, "mjDSBL_" + f.upper())]
    if off:
        problems.append(f"these stages enabled: {off}")
    if np.any(mj.geom_contype != 0) and np.any(mj.geom_conaffinity != 0):
        problems.append("no contacts but the explicit pair (all contype or all conaffinity 0)")
    if mj.npair != 1 or mj.pair_dim[0] != 3:
        problems.append("one explicit contact pair with condim 3")
    if mj.opt.cone != mujoco.mjtCone.mjCONE_PYRAMIDAL:
        problems.append("the pyramidal cone")
    if mj.opt.integrator != mujoco.mjtIntegrator.mjINT_EULER:
        problems.append("the Euler integrator")
    if np.any(mj.dof_damping != 0) or np.any(mj.actuator_biastype != mujoco.mjtBias.mjBIAS_NONE):
        problems.append("no joint damping and no actuator bias")
    dyn_ok = np.isin(mj.actuator_dyntype, (mujoco.mjtDyn.mjDYN_FILTER, mujoco.mjtDyn.mjDYN_FILTEREXACT))
    if mj.nu != 6 or not np.all(dyn_ok) or np.any(mj.actuator_trntype != mujoco.mjtTrn.mjTRN_SITE):
        problems.append("six filtered site actuators")
    if np.any(mj.actuator_gainprm[:, 1:] != 0) or np.any(mj.actuator_gaintype != mujoco.mjtGain.mjGAIN_FIXED):
        problems.append("fixed actuator gains")
    if mj.npair == 1:
        types = {int(mj.geom_type[mj.pair_geom1[0]]), int(mj.geom_type[mj.pair_geom2[0]])}
        if types != {int(mujoco.mjtGeom.mjGEOM_SPHERE), int(mujoco.mjtGeom.mjGEOM_PLANE)}:
            problems.append("a sphere/plane pair")
        elif any(mj.geom_bodyid[g] != 0 for g in (mj.pair_geom1[0], mj.pair_geom2[0])
                 if mj.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE):
            problems.append("the plane on the world body")
        if mj.pair_margin[0] != 0 or mj.pair_gap[0] != 0:
            problems.append("zero contact margin and gap")
    if problems:
        raise ValueError("physics='fused' covers this project's scene only: it needs "
                         + ", ".join(problems) + " (use physics='mjx' for this model)")


@functools.lru_cache(maxsize=16)
def _fused_constants(params: HexaParams) -> dict:
    if not params.wall_contact:
        raise ValueError("HexaParams.wall_contact: physics='fused' needs the tip/wall contact "
                         "(True); a scene of free flight runs with physics='mjx'")
    if params.solver_iterations < MIN_SOLVER_ITERATIONS:
        raise ValueError(
            f"HexaParams.solver_iterations: physics='fused' is the converged contact solution, which "
            f"MJX reaches from {MIN_SOLVER_ITERATIONS} iterations; allowed >= {MIN_SOLVER_ITERATIONS}, "
            f"got {params.solver_iterations} (fewer iterations are another physics: use physics='mjx')")
    mj = build_model(params)
    _check_model(mj)
    d = mujoco.MjData(mj)
    mujoco.mj_resetData(mj, d)
    d.qpos[:] = [0, 0, 0, 1, 0, 0, 0]  # origin, level: body frame = world frame
    mujoco.mj_forward(mj, d)
    qm = np.zeros((6, 6))
    mujoco.mj_fullM(mj, d, qm)
    mass = qm[0, 0]
    # M = [[m I, -m [c]x], [m [c]x, I_c - m [c]x^2]] at the identity orientation.
    cx = -qm[:3, 3:] / mass
    com = np.array([cx[2, 1], cx[0, 2], cx[1, 0]])
    inertia = qm[3:, 3:] + mass * cx @ cx
    g1, g2 = int(mj.pair_geom1[0]), int(mj.pair_geom2[0])
    sphere, plane = (g1, g2) if mj.geom_type[g1] == mujoco.mjtGeom.mjGEOM_SPHERE else (g2, g1)
    normal = d.geom_xmat[plane].reshape(3, 3)[:, 2]
    frame = _contact_frame(normal)
    tau = mj.actuator_dynprm[:, 0]
    exact = mj.actuator_dyntype == mujoco.mjtDyn.mjDYN_FILTEREXACT
    blend = np.where(exact, 1.0 - np.exp(-mj.opt.timestep / np.maximum(tau, mujoco.mjMINVAL)),
                     mj.opt.timestep / np.maximum(tau, mujoco.mjMINVAL))
    act_range = np.where(mj.actuator_actlimited[:, None].astype(bool), mj.actuator_actrange, [-np.inf, np.inf])
    ctrl_range = np.where(mj.actuator_ctrllimited[:, None].astype(bool), mj.actuator_ctrlrange, [-np.inf, np.inf])
    # The generalized force of unit actuator force i, at the identity pose: column i of the
    # allocation (body force; body torque about the origin), times the gain (force = gain * act).
    root = mj.jnt_bodyid[0]
    wrench = allocation_matrix(mj, mj.body(root).name) * mj.actuator_gainprm[:, 0][None, :]
    return dict(
        mass=mass, com=com, inertia=inertia, inertia_inv=np.linalg.inv(inertia), wrench=wrench,
        tip=d.geom_xpos[sphere] - d.xpos[root], tip_radius=mj.geom_size[sphere, 0],
        wall_pos=d.geom_xpos[plane].copy(), frame=frame,
        invweight=mj.body_invweight0[mj.geom_bodyid[sphere], 0] + mj.body_invweight0[mj.geom_bodyid[plane], 0],
        solref=mj.pair_solref[0].copy(), solimp=mj.pair_solimp[0].copy(),
        gravity=mj.opt.gravity.copy(), timestep=mj.opt.timestep, act_blend=blend,
        act_range=act_range, ctrl_range=ctrl_range, impratio=mj.opt.impratio,
        refsafe=not (mj.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_REFSAFE),
    )


def _contact_frame(normal: np.ndarray) -> np.ndarray:
    """MJX's frame of a plane/sphere contact (`math.make_frame` of the plane normal), rows n, t1, t2."""
    a = normal / np.linalg.norm(normal)
    b = np.array([0.0, 1.0, 0.0]) if -0.5 < a[1] < 0.5 else np.array([0.0, 0.0, 1.0])
    b = b - a * (a @ b)
    b = b / np.linalg.norm(b)
    return np.stack([a, b, np.cross(a, b)])


def fused_model(params: HexaParams, dtype=jnp.float32) -> FusedModel:
    """The step's constants for the airframe `params` in `dtype` (built once per params), read
    from `build_model(params)`; see `scene_model` for a scene."""
    c = dict(_fused_constants(params))
    refsafe = c.pop("refsafe")
    return FusedModel(**{k: jnp.asarray(v, dtype) for k, v in c.items()}, refsafe=refsafe)


def scene_model(scene) -> FusedModel:
    """`fused_model` of a scene (`make_scene`), refused when the scene's MJX model carries other
    options than its params' MJCF (e.g. `step_options.with_step_options` flags), which the fused
    step would not see."""
    mj = build_model(scene.params)
    opt = scene.model.opt
    if (int(opt.disableflags) != int(mj.opt.disableflags) or int(opt.enableflags) != int(mj.opt.enableflags)
            or int(opt.cone) != int(mj.opt.cone)):
        raise ValueError("scene.model: physics='fused' builds its constants from scene.params' MJCF; "
                         "this scene's model has other options (disable/enable flags or cone): use "
                         "physics='mjx' for it")
    return fused_model(scene.params, scene.dtype)


def initial_state(qpos, act, dtype) -> FusedState:
    """At rest at `qpos` with motor states (and controls) `act`."""
    act = jnp.asarray(act, dtype)
    return FusedState(qpos=jnp.asarray(qpos, dtype), qvel=jnp.zeros(6, dtype), act=act, ctrl=act,
                      contact_force=jnp.zeros((), dtype))


def _impedance(fm: FusedModel, pos):
    """MJX's `_kbi` for the contact rows: stiffness k, damping b, impedance imp at violation pos."""
    timeconst, dampratio = fm.solref[0], fm.solref[1]
    if fm.refsafe:
        timeconst = jnp.maximum(timeconst, 2 * fm.timestep)
    dmin = jnp.clip(fm.solimp[0], mujoco.mjMINIMP, mujoco.mjMAXIMP)
    dmax = jnp.clip(fm.solimp[1], mujoco.mjMINIMP, mujoco.mjMAXIMP)
    width = jnp.maximum(mujoco.mjMINVAL, fm.solimp[2])
    mid = jnp.clip(fm.solimp[3], mujoco.mjMINIMP, mujoco.mjMAXIMP)
    power = jnp.maximum(1, fm.solimp[4])
    k = 1 / (dmax * dmax * timeconst * timeconst * dampratio * dampratio)
    b = 2 / (dmax * timeconst)
    k = jnp.where(fm.solref[0] <= 0, -fm.solref[0] / (dmax * dmax), k)
    b = jnp.where(fm.solref[1] <= 0, -fm.solref[1] / dmax, b)
    x = jnp.abs(pos) / width
    y_a = (1.0 / jnp.power(mid, power - 1)) * jnp.power(x, power)
    y_b = 1 - (1.0 / jnp.power(1 - mid, power - 1)) * jnp.power(1 - x, power)
    imp = dmin + jnp.where(x < mid, y_a, y_b) * (dmax - dmin)
    imp = jnp.where(x > 1.0, dmax, jnp.clip(imp, dmin, dmax))
    return k, b, imp


# The 16 active sets of the 4 edges, as a (16, 4) 0/1 table.
_SUBSETS = np.array([[(s >> i) & 1 for i in range(NUM_EDGES)] for s in range(2**NUM_EDGES)], bool)


def _solve_spd4(g, rhs):
    """x with g x = rhs for SPD 4x4 g (unrolled Cholesky; leading dims broadcast)."""
    n = NUM_EDGES
    l = [[None] * n for _ in range(n)]
    for j in range(n):
        s = g[..., j, j] - sum(l[j][k] ** 2 for k in range(j))
        l[j][j] = jnp.sqrt(jnp.maximum(s, 1e-30))
        for i in range(j + 1, n):
            l[i][j] = (g[..., i, j] - sum(l[i][k] * l[j][k] for k in range(j))) / l[j][j]
    y = [None] * n
    for i in range(n):
        y[i] = (rhs[..., i] - sum(l[i][k] * y[k] for k in range(i))) / l[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(l[k][i] * x[k] for k in range(i + 1, n))) / l[i][i]
    return jnp.stack(x, axis=-1)


def _lcp4(g, b):
    """The f >= 0 with w = g f + b >= 0 and f . w = 0, for SPD g (4, 4): the minimiser of
    1/2 f'g f + b'f over f >= 0, found among the 16 active sets' solutions."""
    s = jnp.asarray(_SUBSETS)
    both = s[:, :, None] & s[:, None, :]
    eye = jnp.eye(NUM_EDGES, dtype=g.dtype)
    gs = jnp.where(both, g[None], eye[None])
    f = jnp.maximum(_solve_spd4(gs, jnp.where(s, -b[None], 0.0)), 0.0)  # (16, 4), feasible
    gf = small.dot(g[None], f[:, None, :])
    cost = 0.5 * small.dot(f, gf) + small.dot(f, b[None])
    return small.argmin_row(cost, f)


def accelerations(fm: FusedModel, state: FusedState, mu):
    """(qacc (6,), edge forces (4,)) of `state` under sliding friction `mu` (MJX's forward
    dynamics with the constraint solved to convergence)."""
    q, w = state.qpos, state.qvel[3:]
    rot = small.quat_to_mat(q[3:7] / small.norm(q[3:7]))  # MJX's kinematics normalise it too
    m, c, inertia = fm.mass, fm.com, fm.inertia
    # Actuation (current act, clamped ctrl is used only by the motor update) and gravity.
    wrench = small.mv(fm.wrench, state.act)
    f_body, tau_origin = wrench[:3], wrench[3:]
    f_world = small.mv(rot, f_body) + m * fm.gravity
    tau_com = tau_origin - small.cross(c, f_body)  # gravity has no moment about the centre of mass
    wdot = small.mv(fm.inertia_inv, tau_com - small.cross(w, small.mv(inertia, w)))
    vdot = f_world / m - small.mv(rot, small.cross(wdot, c) + small.cross(w, small.cross(w, c)))
    a0 = jnp.concatenate([vdot, wdot])

    # The contact (MJX: collision_primitive.plane_sphere, constraint._efc_contact_pyramidal).
    mu = simulated_friction(mu)
    centre = q[:3] + small.mv(rot, fm.tip)
    normal = fm.frame[0]
    dist = small.dot(centre - fm.wall_pos, normal) - fm.tip_radius
    point = centre - normal * (fm.tip_radius + 0.5 * dist)
    arm = point - q[:3]
    # Row of a world direction e at the contact point: [e, R^T (arm x e)].
    rows = jnp.stack([jnp.concatenate([e, small.mtv(rot, small.cross(arm, e))]) for e in fm.frame])  # (3, 6)
    sign = jnp.array([1.0, -1.0, 1.0, -1.0], q.dtype)
    tangent = jnp.stack([rows[1], rows[1], rows[2], rows[2]])
    active = (dist < 0).astype(q.dtype)
    jac = (rows[0][None] + (mu * sign)[:, None] * tangent) * active  # (4, 6)
    # M^-1 J^T: with K = R [c]x, M^-1 [jv; jw] = [jv / m + K u; u], u = I_c^-1 (K^T jv + jw).
    def minv(row):
        jv, jw = row[:3], row[3:]
        ktjv = small.cross(small.mtv(rot, jv), c)  # K^T jv = (R^T jv) x c
        u = small.mv(fm.inertia_inv, ktjv + jw)
        return jnp.concatenate([jv / m + small.mv(rot, small.cross(c, u)), u])  # K u = R (c x u)

    y = jnp.stack([minv(jac[i]) for i in range(NUM_EDGES)])  # (4, 6)
    a_mat = small.dot(jac[:, None, :], y[None, :, :])
    k, b, imp = _impedance(fm, dist)
    invweight = fm.invweight * (1 + mu * mu) * 2 * mu * mu / fm.impratio
    r = jnp.maximum(invweight * (1 - imp) / imp, mujoco.mjMINVAL)
    vel = small.dot(jac, state.qvel[None])
    aref = -b * vel - k * imp * dist * active
    jac_a0 = small.dot(jac, a0[None])
    g = a_mat + r * jnp.eye(NUM_EDGES, dtype=q.dtype)
    force = _lcp4(g, jac_a0 - aref)
    qacc = a0 + small.mtv(y, force)
    return qacc, force


def step(fm: FusedModel, state: FusedState, mu) -> FusedState:
    """One physics step (`mjx.step` of the scene): forward dynamics, then semi-implicit Euler."""
    qacc, force = accelerations(fm, state, mu)
    dt = fm.timestep
    ctrl = jnp.clip(state.ctrl, fm.ctrl_range[:, 0], fm.ctrl_range[:, 1])
    act = jnp.clip(state.act + (ctrl - state.act) * fm.act_blend, fm.act_range[:, 0], fm.act_range[:, 1])
    qvel = state.qvel + dt * qacc
    pos = state.qpos[:3] + dt * qvel[:3]
    quat = small.quat_integrate(state.qpos[3:7], qvel[3:], dt)
    return FusedState(qpos=jnp.concatenate([pos, quat]), qvel=qvel, act=act, ctrl=state.ctrl,
                      contact_force=small.total(force))


__all__ = ["MIN_SOLVER_ITERATIONS", "FusedModel", "FusedState", "accelerations", "fused_model", "initial_state",
           "scene_model", "step"]
