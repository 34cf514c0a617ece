"""Batched episodes: one pure rollout (lax.scan over time), vmapped over a batch, chunked and sharded.

`rollout` and `batch_rollout` are pure and never jit: callers (the BO loop, a user's own jit) put the
jit boundary on top. `evaluate` is the validated, jitted, chunked and sharded entry point.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx
from mujoco.mjx._src.math import quat_to_mat

from . import rewards
from .allocation import allocate, allocation_matrix
from .controller import impedance_wrench, vee
from .gains import GAIN_BOUNDS, NUM_GAINS, to_physical
from .model import HexaParams, build_model, put_model, to_dtype, with_friction
from .task import EpisodeSpec, Task, broadcast_task, check_trace_window, validate_task
from .trajectories import DEFAULT_PATHS, Path, command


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
    """Compile the MJCF and build the scene in `dtype` (float32 is MJX's fast path)."""
    mj_model = build_model(params)
    alloc = allocation_matrix(mj_model)
    alloc_inv = np.linalg.inv(alloc)
    hover = alloc_inv @ np.array([0, 0, params.total_mass_kg * params.gravity_mps2, 0, 0, 0])
    model = put_model(mj_model, dtype)
    data0 = to_dtype(mjx.make_data(model), dtype)
    return Scene(model=model, data0=data0, alloc_inv=jnp.asarray(alloc_inv, dtype),
                 hover_thrust=jnp.asarray(hover, dtype), params=params)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Metrics:
    """Per-episode results; each leaf has the batch shape in front.

    reward: total reward (fixed failure reward if failed); terms: the named reward terms;
    tracking_error_m: E_t, sum over axes of the RMS position error during the trace;
    rotation_error_rad: sum over axes of the RMS rotation error; failed / failure_reason /
    failure_time_s: the earliest failure (reason codes in `rewards.FAILURE_NAMES`);
    peak_contact_force_n, mean_contact_force_n: normal force on the wall while tracing;
    contact_fraction, saturation_fraction: share of trace (resp. all) control steps in contact
    (resp. with a clipped rotor); trace: None, or a dict of downsampled time series.
    """

    reward: Any
    terms: dict
    tracking_error_m: Any
    rotation_error_rad: Any
    failed: Any
    failure_reason: Any
    failure_time_s: Any
    peak_contact_force_n: Any
    mean_contact_force_n: Any
    contact_fraction: Any
    saturation_fraction: Any
    trace: Any = None


@dataclasses.dataclass(frozen=True)
class RolloutOptions:
    """Static options of a rollout besides the episode spec."""

    paths: tuple[Path, ...] = DEFAULT_PATHS
    weights: rewards.RewardWeights = rewards.RewardWeights()
    parameterisation: str = "source"


def _contact_normal_force(d: mjx.Data):
    # The scene's only constraint rows belong to the tip/wall pair; with the pyramidal cone the normal
    # force is the sum of the pyramid edge forces.
    return jnp.sum(d._impl.efc_force)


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


def rollout(scene: Scene, gains, task: Task, spec: EpisodeSpec,
            options: RolloutOptions = RolloutOptions(), learned_mask=None) -> Metrics:
    """Simulate one episode. Pure; trace with jit/vmap from outside.

    The episode is traced with x64 switched to match the scene's dtype, so a float32 scene stays
    float32 inside a float64 program (gp_jax enables x64 process-wide); outputs are in that dtype.

    Args:
      scene: from `make_scene`.
      gains: (12,) in the order of `gains.GAIN_NAMES` and the options' parameterisation.
      task: a Task with scalar leaves.
      spec: static episode settings (its trace window must cover this task's path).
      learned_mask: (12,) which gains count in the gains term (default: all).
    Returns:
      Metrics with scalar leaves (trace leaves (K, ...) if spec.record_every > 0).
    """
    with jax.enable_x64(jnp.dtype(scene.dtype) == jnp.float64):
        return _rollout(scene, gains, task, spec, options, learned_mask)


def _rollout(scene, gains, task, spec, options, learned_mask):
    p = scene.params
    dtype = scene.dtype
    gains = jnp.asarray(gains, dtype)
    task = jax.tree_util.tree_map(lambda x: jnp.asarray(x), task)
    task = dataclasses.replace(
        jax.tree_util.tree_map(lambda x: x.astype(dtype), task),
        shape_id=jnp.asarray(task.shape_id, jnp.int32))
    learned_mask = jnp.ones(NUM_GAINS, dtype) if learned_mask is None else jnp.asarray(learned_mask, dtype)
    kt, kr, kw, kv = to_physical(gains, p.total_mass_kg, p.airframe_inertia_kgm2, options.parameterisation)
    model = with_friction(scene.model, task.friction)
    tool_offset = jnp.array([p.tool_length_m, 0.0, 0.0], dtype)
    dt_ctrl = p.timestep_s * spec.control_decimation
    cmd = functools.partial(command, task=task, paths=options.paths, wall_x_m=p.wall_x_m,
                            settle_s=spec.settle_s, ramp_s=spec.ramp_s, hold_s=spec.hold_s)

    # Start: tool tip `standoff_m` in front of the path's start point, level, rotors at hover thrust.
    _, _, start, _ = cmd(jnp.asarray(0.0, dtype))
    body0 = start - jnp.array([spec.standoff_m, 0.0, 0.0], dtype) - tool_offset
    d0 = scene.data0.replace(
        qpos=jnp.concatenate([body0, jnp.array([1.0, 0.0, 0.0, 0.0], dtype)]),
        qvel=jnp.zeros(6, dtype), act=scene.hover_thrust, ctrl=scene.hover_thrust)

    n_no_contact = max(1, int(round(spec.max_no_contact_s / dt_ctrl)))
    n_saturation = max(1, int(round(spec.max_saturation_s / dt_ctrl)))
    cos_tilt = math.cos(spec.max_tilt_rad)
    force_alpha = 1.0 - math.exp(-dt_ctrl / max(spec.force_filter_s, 1e-9))
    i32 = jnp.int32

    acc0 = dict(
        sq_pos=jnp.zeros(3, dtype), sq_rot=jnp.zeros(3, dtype), n_trace=jnp.zeros((), dtype),
        peak_force=jnp.zeros((), dtype), sum_force=jnp.zeros((), dtype),
        n_contact=jnp.zeros((), dtype), n_sat=jnp.zeros((), dtype), n_steps=jnp.zeros((), dtype),
        sat_run=jnp.zeros((), i32), no_contact_run=jnp.zeros((), i32), force_lp=jnp.zeros((), dtype),
        failed=jnp.zeros((), bool), reason=jnp.zeros((), i32), fail_time=jnp.full((), -1.0, dtype),
    )

    def control_step(carry, k):
        d, acc = carry
        t = (k * dt_ctrl).astype(dtype)
        cmd_pos, cmd_vel, surface, tracing = cmd(t)
        thrust, saturated = control_law(scene, (kt, kr, kw, kv), d.qpos, d.qvel, cmd_pos, cmd_vel)
        body_rot = quat_to_mat(d.qpos[3:7])
        body_pos = d.qpos[:3]

        def physics(dd, _):
            return mjx.step(model, dd), None

        d_new, _ = jax.lax.scan(physics, d.replace(ctrl=thrust), None, length=spec.control_decimation)

        # Errors of the state at time t against the command at t (scored only while tracing).
        tip = body_pos + body_rot @ tool_offset
        e_pos = surface - tip
        e_rot = vee(0.5 * (body_rot - body_rot.T))  # R_C = I
        # Sliding contact in MuJoCo's convex model hops on the micrometre scale (single-step impulses
        # with free flight in between; see docs/simulation.md), so the raw normal force is low-passed
        # (time constant spec.force_filter_s) and contact means the tip within contact_margin_m.
        f_raw = _contact_normal_force(d_new)
        f_n = acc["force_lp"] + force_alpha * (f_raw - acc["force_lp"])

        # Failure checks on the new state.
        q, v = d_new.qpos, d_new.qvel
        rot_new = quat_to_mat(q[3:7])
        tip_new = q[:3] + rot_new @ tool_offset
        in_contact = (tip_new[0] >= p.wall_x_m - spec.contact_margin_m) | (f_raw > 0.0)
        nonfinite = ~(jnp.all(jnp.isfinite(q)) & jnp.all(jnp.isfinite(v)))
        diverged = ((jnp.linalg.norm(tip_new - cmd_pos) > spec.max_position_error_m)
                    | (jnp.linalg.norm(v[:3]) > spec.max_speed_mps)
                    | (jnp.linalg.norm(v[3:]) > spec.max_angular_speed_radps))
        crash = ((rot_new[2, 2] < cos_tilt)
                 | (tip_new[0] - p.wall_x_m > spec.max_penetration_m)
                 | (q[0] > p.wall_x_m - p.arm_length_m))
        no_contact_run = jnp.where(tracing & ~in_contact, acc["no_contact_run"] + 1, 0)
        sat_run = jnp.where(saturated, acc["sat_run"] + 1, 0)
        lost = no_contact_run >= n_no_contact
        sat_long = sat_run >= n_saturation
        reason_now = jnp.select([nonfinite, diverged, crash, lost, sat_long],
                                [rewards.NONFINITE, rewards.DIVERGED, rewards.CRASH_OR_FLIP,
                                 rewards.LOST_CONTACT, rewards.SATURATION], rewards.OK).astype(i32)
        fail_now = (reason_now != rewards.OK) & ~acc["failed"]
        alive = ~acc["failed"]
        score = (tracing & alive).astype(dtype)
        new_acc = dict(
            sq_pos=acc["sq_pos"] + score * e_pos**2,
            sq_rot=acc["sq_rot"] + score * e_rot**2,
            n_trace=acc["n_trace"] + score,
            peak_force=jnp.maximum(acc["peak_force"], score * f_n),
            sum_force=acc["sum_force"] + score * f_n,
            n_contact=acc["n_contact"] + score * in_contact,
            n_sat=acc["n_sat"] + alive * saturated,
            n_steps=acc["n_steps"] + alive,
            sat_run=sat_run, no_contact_run=no_contact_run, force_lp=f_n,
            failed=acc["failed"] | fail_now,
            reason=jnp.where(fail_now, reason_now, acc["reason"]),
            fail_time=jnp.where(fail_now, t + dt_ctrl, acc["fail_time"]),
        )
        # A failed episode is frozen at its last good state, so no NaN or blow-up propagates.
        keep_old = acc["failed"] | fail_now
        d_next = jax.tree_util.tree_map(lambda a, b: jnp.where(keep_old, a, b), d, d_new)
        record = dict(time_s=t, tool_pos=tip, surface_pos=surface, contact_force_n=f_n, tracing=tracing)
        return (d_next, new_acc), record

    n_ctrl = spec.num_control_steps(p.timestep_s)
    steps = jnp.arange(n_ctrl, dtype=jnp.int32)
    if spec.record_every:
        def chunk(carry, ks):
            carry, recs = jax.lax.scan(control_step, carry, ks)
            return carry, jax.tree_util.tree_map(lambda x: x[0], recs)

        (_, acc), trace = jax.lax.scan(chunk, (d0, acc0), steps.reshape(-1, spec.record_every))
    else:
        (_, acc), _ = jax.lax.scan(lambda c, k: (control_step(c, k)[0], None), (d0, acc0), steps)
        trace = None

    n = jnp.maximum(acc["n_trace"], 1.0)
    rms_pos = jnp.sqrt(acc["sq_pos"] / n)
    rms_rot = jnp.sqrt(acc["sq_rot"] / n)
    # An episode that never traced (it failed first) has no error to report: mark it failed.
    failed = acc["failed"] | (acc["n_trace"] == 0)
    reason = jnp.where(acc["failed"], acc["reason"], jnp.where(acc["n_trace"] == 0,
                                                                rewards.DIVERGED, rewards.OK))
    w = options.weights
    terms = dict(position=rewards.position_term(rms_pos, w), rotation=rewards.rotation_term(rms_rot, w),
                 gains=rewards.gains_term(gains, learned_mask, w))
    terms = jax.tree_util.tree_map(lambda x: jnp.nan_to_num(x, nan=w.failure_reward), terms)
    return Metrics(
        reward=rewards.total_reward(terms, failed, w),
        terms=terms,
        tracking_error_m=jnp.sum(rms_pos),
        rotation_error_rad=jnp.sum(rms_rot),
        failed=failed,
        failure_reason=reason.astype(jnp.int32),
        failure_time_s=acc["fail_time"],
        peak_contact_force_n=acc["peak_force"],
        mean_contact_force_n=acc["sum_force"] / n,
        contact_fraction=acc["n_contact"] / n,
        saturation_fraction=acc["n_sat"] / jnp.maximum(acc["n_steps"], 1.0),
        trace=trace,
    )


def batch_rollout(scene: Scene, gains, tasks: Task, spec: EpisodeSpec,
                  options: RolloutOptions = RolloutOptions(), learned_mask=None,
                  chunk_size: int | None = None) -> Metrics:
    """vmap of `rollout` over gains (B, 12) and tasks with (B,) leaves, in chunks of `chunk_size`
    episodes (lax.map) so that memory stays bounded. Pure; jit from outside."""
    fn = lambda args: rollout(scene, args[0], args[1], spec, options, learned_mask)  # noqa: E731
    batch = gains.shape[0]
    if chunk_size is None or chunk_size >= batch:
        return jax.vmap(lambda g, t: fn((g, t)))(gains, tasks)
    return jax.lax.map(fn, (gains, tasks), batch_size=chunk_size)


def validate_gains(gains, bounds=GAIN_BOUNDS) -> np.ndarray:
    """Check gains (B, 12) or (12,) on the host; returns a (B, 12) float array."""
    g = np.asarray(gains, dtype=np.float64)
    if g.ndim == 1:
        g = g[None]
    if g.ndim != 2 or g.shape[1] != NUM_GAINS:
        raise ValueError(f"gains: expected shape (B, {NUM_GAINS}) or ({NUM_GAINS},), got {np.shape(gains)}")
    if g.shape[0] == 0:
        raise ValueError("gains: batch is empty (B = 0); need at least one gain set")
    if not np.all(np.isfinite(g)):
        bad = np.argwhere(~np.isfinite(g))[0]
        raise ValueError(f"gains: must be finite; gains[{bad[0]}, {bad[1]}] = {g[tuple(bad)]}")
    lo, hi = bounds
    if np.any(g < lo) or np.any(g > hi):
        bad = np.argwhere((g < lo) | (g > hi))[0]
        raise ValueError(f"gains: allowed range [{lo}, {hi}]; gains[{bad[0]}, {bad[1]}] = {g[tuple(bad)]}")
    return g


@functools.lru_cache(maxsize=32)
def _compiled_evaluate(spec: EpisodeSpec, options: RolloutOptions, chunk_size: int | None,
                       num_devices: int):
    """One jitted program per static configuration; gains, tasks and scene arrays are arguments.

    With several devices the batch axis is split over a 1-D mesh ("batch") with shard_map; each
    device runs its share in chunks. Returns (jitted function, mesh or None)."""
    def local(scene, g, t, m):
        return batch_rollout(scene, g, t, spec, options, m, chunk_size)

    if num_devices <= 1:
        return jax.jit(local), None
    from jax.sharding import Mesh
    from jax.sharding import PartitionSpec as P

    mesh = Mesh(np.array(jax.devices()[:num_devices]), ("batch",))
    sharded = jax.shard_map(local, mesh=mesh, in_specs=(P(), P("batch"), P("batch"), P()),
                            out_specs=P("batch"), check_vma=False)
    return jax.jit(sharded), mesh


def evaluate(scene: Scene, gains, tasks: Task, spec: EpisodeSpec,
             options: RolloutOptions = RolloutOptions(), learned_mask=None,
             chunk_size: int | None = 8192, num_devices: int | None = None,
             gain_bounds=GAIN_BOUNDS) -> Metrics:
    """Validated, jitted evaluation of a batch of episodes.

    Args:
      gains: (B, 12) (or (12,)), checked against `gain_bounds`.
      tasks: a Task with () or (B,) leaves (broadcast), checked against its ranges.
      spec: static episode spec; its trace window must cover the longest path (see `task.spec_for`;
        a shorter one raises ValueError unless spec.partial_trace).
      chunk_size: episodes per vmapped chunk on each device (memory bound); None: all at once.
      num_devices: shard the batch over this many devices (default: all visible ones).
    Returns:
      Metrics with leaves of shape (B, ...), as jax arrays.

    New gains, frictions or task values reuse the compiled program (they are data).
    """
    g = validate_gains(gains, gain_bounds)
    batch = g.shape[0]
    tasks = broadcast_task(tasks, batch)
    validate_task(tasks, num_paths=len(options.paths))
    if chunk_size is not None and int(chunk_size) < 1:
        raise ValueError(f"chunk_size: must be >= 1 or None, got {chunk_size}")
    ndev = jax.device_count() if num_devices is None else int(num_devices)
    if not 1 <= ndev <= jax.device_count():
        raise ValueError(f"num_devices: allowed range [1, {jax.device_count()}], got {num_devices}")
    check_trace_window(tasks, spec, options.paths)
    pad = (-batch) % ndev
    if pad:
        g = np.concatenate([g, np.repeat(g[-1:], pad, axis=0)])
        tasks = jax.tree_util.tree_map(lambda x: np.concatenate([x, np.repeat(x[-1:], pad)]), tasks)
    mask = np.ones(NUM_GAINS) if learned_mask is None else np.asarray(learned_mask, np.float64)
    dtype = scene.dtype
    tasks = dataclasses.replace(jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), tasks),
                                shape_id=jnp.asarray(tasks.shape_id, jnp.int32))
    fn, mesh = _compiled_evaluate(spec, options, chunk_size, ndev)
    args = (scene, jnp.asarray(g, dtype), tasks, jnp.asarray(mask, dtype))
    if mesh is not None:
        from jax.sharding import NamedSharding
        from jax.sharding import PartitionSpec as P

        rep, split = NamedSharding(mesh, P()), NamedSharding(mesh, P("batch"))
        args = (jax.device_put(args[0], rep), jax.device_put(args[1], split),
                jax.device_put(args[2], split), jax.device_put(args[3], rep))
    out = fn(*args)
    if pad:
        out = jax.tree_util.tree_map(lambda x: x[:batch], out)
    return out
