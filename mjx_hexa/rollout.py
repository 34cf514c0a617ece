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
    """Compile the MJCF and build the scene in `dtype` (float32 is MJX's fast path).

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


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Metrics:
    """Per-episode results; each leaf has the batch shape in front.

    reward: total reward (fixed failure reward if failed); terms: the named reward terms (of a
    failed episode: over the steps before its failure, not scored);
    tracking_error_m: E_t, sum over axes of the RMS position error during the trace; NaN (not
    defined) for a failed episode, whose trace is incomplete;
    rotation_error_rad: sum over axes of the RMS rotation error (NaN if failed); failed /
    failure_reason / failure_time_s: the earliest failure (reason codes in `rewards.FAILURE_NAMES`);
    peak_contact_force_n, mean_contact_force_n: the solver's normal force on the wall while tracing
    (unfiltered, unless `EpisodeSpec.force_filter_s` > 0);
    contact_fraction, saturation_fraction: share of trace (resp. all) control steps in contact
    (resp. with a clipped rotor); max_gap_m: the largest distance of the tip from the wall while
    tracing (0 when it never left; shows bouncing that the contact margin would hide);
    trace: None, or a dict of downsampled time series.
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
    max_gap_m: Any = None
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
                                     jnp.array([p.tool_length_m, 0.0, 0.0], dtype), scene.controller_mass_kg,
                                     p.gravity_mps2)
    return allocate(scene.alloc_inv.astype(dtype), jnp.concatenate([force, torque]), p.thrust_max_n)


def start_qpos(scene: Scene, cmd, spec: EpisodeSpec):
    """Initial free-joint pose (7,): the tool tip `standoff_m` in front of the path's start point on
    the wall, level. `cmd` is the episode's command, t -> (cmd_pos, cmd_vel, surface_pos, tracing)."""
    dtype = scene.dtype
    _, _, start, _ = cmd(jnp.asarray(0.0, dtype))
    body0 = start - jnp.array([spec.standoff_m + scene.params.tool_length_m, 0.0, 0.0], dtype)
    return jnp.concatenate([body0, jnp.array([1.0, 0.0, 0.0, 0.0], dtype)])


def failure_now(params: HexaParams, spec: EpisodeSpec, qpos, qvel, cmd_pos, tracing, in_contact,
                saturated, runs):
    """The failure rule of one control step, on the state after it (qpos (7,), qvel (6,)).

    runs: (steps without contact while tracing, steps with a clipped rotor) so far, int32 scalars.
    Returns (reason code of `rewards`, OK = 0 when none, updated runs). The earliest reason wins in
    the order nonfinite, diverged, crash_or_flip, lost_contact, saturation.
    """
    dt_ctrl = params.timestep_s * spec.control_decimation
    n_no_contact = max(1, int(round(spec.max_no_contact_s / dt_ctrl)))
    n_saturation = max(1, int(round(spec.max_saturation_s / dt_ctrl)))
    rot = quat_to_mat(qpos[3:7])
    tip = qpos[:3] + rot @ jnp.array([params.tool_length_m, 0.0, 0.0], qpos.dtype)
    nonfinite = ~(jnp.all(jnp.isfinite(qpos)) & jnp.all(jnp.isfinite(qvel)))
    diverged = ((jnp.linalg.norm(tip - cmd_pos) > spec.max_position_error_m)
                | (jnp.linalg.norm(qvel[:3]) > spec.max_speed_mps)
                | (jnp.linalg.norm(qvel[3:]) > spec.max_angular_speed_radps))
    crash = ((rot[2, 2] < math.cos(spec.max_tilt_rad))
             | (tip[0] - params.wall_x_m > spec.max_penetration_m)
             | (qpos[0] > params.wall_x_m - params.arm_length_m))
    no_contact_run = jnp.where(tracing & ~in_contact, runs[0] + 1, 0).astype(jnp.int32)
    sat_run = jnp.where(saturated, runs[1] + 1, 0).astype(jnp.int32)
    reason = jnp.select([nonfinite, diverged, crash, no_contact_run >= n_no_contact,
                         sat_run >= n_saturation],
                        [rewards.NONFINITE, rewards.DIVERGED, rewards.CRASH_OR_FLIP,
                         rewards.LOST_CONTACT, rewards.SATURATION], rewards.OK).astype(jnp.int32)
    return reason, (no_contact_run, sat_run)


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
    kt, kr, kw, kv = to_physical(gains, scene.controller_mass_kg, scene.controller_inertia_kgm2,
                                 options.parameterisation)
    model = with_friction(scene.model, task.friction)
    tool_offset = jnp.array([p.tool_length_m, 0.0, 0.0], dtype)
    dt_ctrl = p.timestep_s * spec.control_decimation
    cmd = functools.partial(command, task=task, paths=options.paths, wall_x_m=p.wall_x_m,
                            settle_s=spec.settle_s, ramp_s=spec.ramp_s, hold_s=spec.hold_s)

    d0 = scene.data0.replace(qpos=start_qpos(scene, cmd, spec), qvel=jnp.zeros(6, dtype),
                             act=scene.hover_thrust, ctrl=scene.hover_thrust)
    force_alpha = 1.0 if spec.force_filter_s <= 0 else 1.0 - math.exp(-dt_ctrl / spec.force_filter_s)
    i32 = jnp.int32

    acc0 = dict(
        sq_pos=jnp.zeros(3, dtype), sq_rot=jnp.zeros(3, dtype), n_trace=jnp.zeros((), dtype),
        peak_force=jnp.zeros((), dtype), sum_force=jnp.zeros((), dtype),
        n_contact=jnp.zeros((), dtype), n_sat=jnp.zeros((), dtype), n_steps=jnp.zeros((), dtype),
        max_gap=jnp.zeros((), dtype),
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
        # The solver's normal force, optionally low-passed (spec.force_filter_s; 0 = raw). At the
        # converged solver setting the sliding contact is closed and the raw force is steady; at one
        # Newton iteration the tip bounces (docs/simulation.md), which the raw metrics show.
        f_raw = _contact_normal_force(d_new)
        f_n = acc["force_lp"] + force_alpha * (f_raw - acc["force_lp"])

        # Failure checks on the new state.
        tip_new = d_new.qpos[:3] + quat_to_mat(d_new.qpos[3:7]) @ tool_offset
        in_contact = (tip_new[0] >= p.wall_x_m - spec.contact_margin_m) | (f_raw > 0.0)
        reason_now, (no_contact_run, sat_run) = failure_now(
            p, spec, d_new.qpos, d_new.qvel, cmd_pos, tracing, in_contact, saturated,
            (acc["no_contact_run"], acc["sat_run"]))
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
            max_gap=jnp.maximum(acc["max_gap"], score * jnp.maximum(p.wall_x_m - tip_new[0], 0.0)),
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
    undefined = jnp.asarray(jnp.nan, dtype)  # a failed episode has no complete trace to score
    return Metrics(
        reward=rewards.total_reward(terms, failed, w),
        terms=terms,
        tracking_error_m=jnp.where(failed, undefined, jnp.sum(rms_pos)),
        rotation_error_rad=jnp.where(failed, undefined, jnp.sum(rms_rot)),
        failed=failed,
        failure_reason=reason.astype(jnp.int32),
        failure_time_s=acc["fail_time"],
        peak_contact_force_n=acc["peak_force"],
        mean_contact_force_n=acc["sum_force"] / n,
        contact_fraction=acc["n_contact"] / n,
        saturation_fraction=acc["n_sat"] / jnp.maximum(acc["n_steps"], 1.0),
        max_gap_m=acc["max_gap"],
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
