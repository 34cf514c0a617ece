"""References to check the MJX episode against: the same episode stepped in C MuJoCo, and a reduced
first-principles model of circle tracking (what E_t should be).

Neither is used to score anything; tests and benchmarks/contact_convergence.py compare against them.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco.mjx._src.math import quat_to_mat

from . import failure
from .controller import vee
from .gains import to_physical
from .model import MIN_FRICTION, HexaParams, build_model
from .rollout import RolloutOptions, start_qpos
from .scene import Scene, control_law
from .task import EpisodeSpec, Task
from .trajectories import command


def c_mujoco_episode(scene: Scene, gains, task: Task, spec: EpisodeSpec,
                     options: RolloutOptions = RolloutOptions()) -> dict:
    """One episode stepped by C MuJoCo (`mujoco.mj_step`) with the MJX episode's controller, start
    state, command and failure rule (`scene.control_law`, `rollout.start_qpos`,
    `failure.run_lengths` and `failure.failure_reason`).

    Returns a dict: tracking_error_m (NaN if failed), failed, failure_reason (code), failure_time_s
    (-1 if none), mean_contact_force_n (the solver's normal force averaged over the traced steps).
    """
    p = scene.params
    model = build_model(p)
    model.pair_friction[:, 0:2] = max(float(np.asarray(task.friction)), MIN_FRICTION)
    data = mujoco.MjData(model)
    dtype = scene.dtype
    dt_ctrl = p.timestep_s * spec.control_decimation
    with jax.enable_x64(jnp.dtype(dtype) == jnp.float64):
        task_j = dataclasses.replace(
            jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x), dtype), task),
            shape_id=jnp.asarray(np.asarray(task.shape_id), jnp.int32))
        kphys = to_physical(jnp.asarray(gains, dtype), scene.controller_mass_kg,
                            scene.controller_inertia_kgm2, options.parameterisation)
        cmd = functools.partial(command, task=task_j, paths=options.paths, wall_x_m=p.wall_x_m,
                                settle_s=spec.settle_s, ramp_s=spec.ramp_s, hold_s=spec.hold_s)
        tool = jnp.array([p.tool_length_m, 0.0, 0.0], dtype)

        @jax.jit
        def before(qpos, qvel, t):
            cmd_pos, cmd_vel, surface, tracing = cmd(t)
            thrust, saturated = control_law(scene, kphys, qpos, qvel, cmd_pos, cmd_vel)
            rot = quat_to_mat(qpos[3:7])
            e_pos = surface - (qpos[:3] + rot @ tool)
            return thrust, saturated, cmd_pos, tracing, e_pos, vee(0.5 * (rot - rot.T))

        @jax.jit
        def after(qpos, qvel, cmd_pos, tracing, in_contact, saturated, runs):
            runs, lost, sat_long = failure.run_lengths(spec, p, runs, tracing, in_contact, saturated)
            rot = quat_to_mat(qpos[3:7])
            code = failure.failure_reason(spec, p, qpos, qvel, rot, qpos[:3] + rot @ tool, cmd_pos,
                                          lost_contact=lost, saturated_long=sat_long)
            return code, runs

        data.qpos[:] = np.asarray(start_qpos(scene, cmd, spec), np.float64)
        data.act[:] = np.asarray(scene.hover_thrust, np.float64)
        data.ctrl[:] = data.act
        mujoco.mj_forward(model, data)
        runs = (jnp.int32(0), jnp.int32(0))
        sq, n, force = np.zeros(3), 0, 0.0
        reason, fail_time = failure.OK, -1.0
        for k in range(spec.num_control_steps(p.timestep_s)):
            t = k * dt_ctrl
            qpos, qvel = jnp.asarray(data.qpos, dtype), jnp.asarray(data.qvel, dtype)
            thrust, saturated, cmd_pos, tracing, e_pos, _ = before(qpos, qvel, jnp.asarray(t, dtype))
            data.ctrl[:] = np.asarray(thrust, np.float64)
            for _ in range(spec.control_decimation):
                mujoco.mj_step(model, data)
            f_n = float(np.sum(data.efc_force[:data.nefc]))
            tip_x = float(data.qpos[0] + _rotate(data.qpos[3:7], [p.tool_length_m, 0, 0])[0])
            in_contact = (tip_x >= p.wall_x_m - spec.contact_margin_m) or f_n > 0.0
            code, runs = after(jnp.asarray(data.qpos, dtype), jnp.asarray(data.qvel, dtype), cmd_pos,
                               tracing, jnp.asarray(in_contact), saturated, runs)
            if bool(tracing):
                sq += np.asarray(e_pos, np.float64) ** 2
                n += 1
                force += f_n
            if int(code) != failure.OK:
                reason, fail_time = int(code), t + dt_ctrl
                break
    failed = reason != failure.OK or n == 0
    return dict(tracking_error_m=float("nan") if failed else float(np.sum(np.sqrt(sq / n))),
                failed=failed, failure_reason=reason if n else failure.DIVERGED,
                failure_time_s=fail_time, mean_contact_force_n=force / max(n, 1))


def _rotate(quat, v):
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, np.asarray(v, np.float64), np.asarray(quat, np.float64))
    return out


# MuJoCo's pyramidal cone bounds the friction force by an L1 diamond of radius mu F_n: its share of
# mu F_n is 1 along the tangent axes and 1/sqrt(2) on the diagonals, 0.79 averaged over directions.
PYRAMID_FRICTION_FACTOR = 0.8


def circle_tracking_error_estimate_m(gains, task: Task, params: HexaParams = HexaParams(),
                                     friction_factor: float = PYRAMID_FRICTION_FACTOR,
                                     dt_s: float = 1e-3) -> float:
    """First-principles E_t of the circle path: the tool tip as a point mass m on the wall plane under
    the impedance spring Kt_yy / m and damper Kv_y / m (with the path velocity as feed-forward) and
    sliding friction of magnitude friction_factor * mu * F_n against its velocity, F_n the press force
    Kt_xx / m * Delta, starting at rest on the path's start point (source parameterisation).

    In steady state the error has a constant length e with E_t = sqrt(2) e, e = |(f, m v^2 / r)| /
    |k + i c v / r|; the start transient adds to it (the reason the ODE is integrated, explicitly).
    """
    g = np.asarray(gains, np.float64)
    m = params.total_mass_kg
    k, c = g[1] / m, g[10] / m
    mu, v, r = float(np.asarray(task.friction)), float(np.asarray(task.speed_mps)), float(np.asarray(task.radius_m))
    friction = friction_factor * mu * g[0] / m * float(np.asarray(task.depth_m))
    w = v / r
    n = int(round(2.0 * math.pi / w / dt_s))
    pos, vel = np.array([r, 0.0]), np.zeros(2)
    sq = np.zeros(2)
    for i in range(n + 1):
        t = i * dt_s
        pc = r * np.array([math.cos(w * t), math.sin(w * t)])
        vc = v * np.array([-math.sin(w * t), math.cos(w * t)])
        sq += (pc - pos) ** 2
        speed = float(np.hypot(*vel))
        f_fric = -friction * vel / speed if speed > 1e-6 else np.zeros(2)
        acc = (-k * (pos - pc) - c * (vel - vc) + f_fric) / m
        vel = vel + dt_s * acc
        pos = pos + dt_s * vel
    return float(np.sum(np.sqrt(sq / (n + 1))))
