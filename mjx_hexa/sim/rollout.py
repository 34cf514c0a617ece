"""One episode as a pure function (lax.scan over time) and its vmap over a batch of episodes.

`rollout` and `batch_rollout` are pure: callers (the BO round, `evaluation.evaluate`, a user's own
jit) put the jit boundary on top. The one `jax.jit` here (`_episode`) is a trace cache, not a
boundary: inside the caller's jit it is inlined into the caller's program, and it lets every batch
size and vmap of an episode reuse one trace of MJX's step instead of tracing it again.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
from mujoco import mjx

from . import failure, fused, rewards
from .controller import vee
from .gains import NUM_GAINS, to_physical
from .model import with_friction
from .scene import Scene, control_law
from .small import mv, quat_to_mat
from .task import EpisodeSpec, Task
from .trajectories import DEFAULT_PATHS, Path, command


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Metrics:
    """Per-episode results; each leaf has the batch shape in front.

    reward: total reward (fixed failure reward if failed); terms: the named reward terms (of a
    failed episode: over the steps before its failure, not scored);
    tracking_error_m: E_t, sum over axes of the RMS position error during the trace; NaN (not
    defined) for a failed episode, whose trace is incomplete;
    rotation_error_rad: sum over axes of the RMS rotation error (NaN if failed); failed /
    failure_reason / failure_time_s: the earliest failure (reason codes in `failure.FAILURE_NAMES`);
    peak_contact_force_n, mean_contact_force_n: the solver's normal force on the wall while tracing
    (unfiltered, unless `EpisodeSpec.force_filter_s` > 0);
    contact_fraction, saturation_fraction: share of trace (resp. all) control steps in contact
    (resp. with a clipped rotor); max_gap_m: the largest distance of the tip from the wall while
    tracing (0 when it never left; shows lift that the contact margin would hide);
    trace: None, or a dict of time series sampled every
    `spec.record_every` control steps (time_s, tool_pos, surface_pos, contact_force_n, tracing, and
    qpos, the free-joint pose that `app.render` draws);
    safety_margin: `failure.episode_margin`, in [-1, 1], > 0 safe and <= 0 failed; margins: dict
    `failure.MARGIN_NAMES` -> the smallest `failure.step_margins` of each check over the steps the
    episode lived (its failing step included); longest_no_contact_s (while tracing),
    longest_saturation_s, peak_tilt_rad: the physical figures behind the three margins the
    thesis's failures hit most (peak force: peak_contact_force_n); onset_force_n: the mean normal
    force over the first ONSET_WINDOW_S of the trace (0 for the steps after a failure), where most
    episodes that fail lose the wall: it falls towards 0 as the gains near that edge, which no
    failure check's margin does (docs/study_hexarotor.md, "What the margin GP is told").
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
    safety_margin: Any = None
    margins: Any = None
    longest_no_contact_s: Any = None
    longest_saturation_s: Any = None
    peak_tilt_rad: Any = None
    onset_force_n: Any = None


# The start of the slide whose mean normal force `Metrics.onset_force_n` reports (s).
ONSET_WINDOW_S = 1.0


@dataclasses.dataclass(frozen=True)
class RolloutOptions:
    """Static options of a rollout besides the episode spec."""

    paths: tuple[Path, ...] = DEFAULT_PATHS
    weights: rewards.RewardWeights = rewards.RewardWeights()
    parameterisation: str = "source"
    # "mjx": `mjx.step`, the reference. "fused": `fused.step`, the same physics written out for this
    # scene's one body and one contact (no solver loop; docs/latency.md, tests/sim/test_fast_paths.py).
    physics: str = "mjx"

    def __post_init__(self):
        if self.physics not in PHYSICS:
            raise ValueError(f"RolloutOptions.physics: allowed {list(PHYSICS)}, got {self.physics!r}")


PHYSICS = ("mjx", "fused")


def _contact_normal_force(d):
    # The scene's only constraint rows belong to the tip/wall pair; with the pyramidal cone the normal
    # force is the sum of the pyramid edge forces.
    if isinstance(d, fused.FusedState):
        return d.contact_force
    return jnp.sum(d._impl.efc_force)


def start_qpos(scene: Scene, cmd, spec: EpisodeSpec):
    """Initial free-joint pose (7,): the tool tip `standoff_m` in front of the path's start point on
    the wall, level. `cmd` is the episode's command, t -> (cmd_pos, cmd_vel, surface_pos, tracing)."""
    dtype = scene.dtype
    _, _, start, _ = cmd(jnp.asarray(0.0, dtype))
    body0 = start - jnp.array([spec.standoff_m + scene.params.tool_length_m, 0.0, 0.0], dtype)
    return jnp.concatenate([body0, jnp.array([1.0, 0.0, 0.0, 0.0], dtype)])


def rollout(scene: Scene, gains, task: Task, spec: EpisodeSpec,
            options: RolloutOptions = RolloutOptions(), learned_mask=None) -> Metrics:
    """Simulate one episode. Pure; trace with jit/vmap from outside.

    The episode runs in the scene's dtype whatever the caller's x64 mode, so a float32 scene stays
    float32 inside the float64 program of a BO round.

    Args:
      scene: from `make_scene`.
      gains: (12,) in the order of `gains.GAIN_NAMES` and the options' parameterisation.
      task: a Task with scalar leaves.
      spec: static episode settings (its trace window must cover this task's path).
      learned_mask: (12,) which gains count in the gains term (default: all).
    Returns:
      Metrics with scalar leaves (trace leaves (K, ...) if spec.record_every > 0).
    """
    if learned_mask is None:
        learned_mask = jnp.ones(NUM_GAINS, scene.dtype)
    return _episode(scene, gains, task, learned_mask, spec, options)


@functools.partial(jax.jit, static_argnums=(4, 5))
def _episode(scene, gains, task, learned_mask, spec, options):
    """`_rollout` under a trace cache. Inside a caller's jit this jit is inlined into the caller's
    program (it is not a second jit boundary); what it buys is that JAX traces the episode once per
    scene structure, spec and options, and every vmap or batch size of it reuses that trace instead
    of tracing MJX's step again (seconds each on a CPU)."""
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
    learned_mask = jnp.asarray(learned_mask, dtype)
    kt, kr, kw, kv = to_physical(gains, scene.controller_mass_kg, scene.controller_inertia_kgm2,
                                 options.parameterisation)
    tool_offset = jnp.array([p.tool_length_m, 0.0, 0.0], dtype)
    dt_ctrl = p.timestep_s * spec.control_decimation
    cmd = functools.partial(command, task=task, paths=options.paths, wall_x_m=p.wall_x_m,
                            settle_s=spec.settle_s, ramp_s=spec.ramp_s, hold_s=spec.hold_s)

    if options.physics == "fused":
        fused_model = fused.scene_model(scene)
        d0 = fused.initial_state(start_qpos(scene, cmd, spec), scene.hover_thrust, dtype)

        def physics_step(dd):
            return fused.step(fused_model, dd, task.friction)
    else:
        model = with_friction(scene.model, task.friction)
        d0 = scene.data0.replace(qpos=start_qpos(scene, cmd, spec), qvel=jnp.zeros(6, dtype),
                                 act=scene.hover_thrust, ctrl=scene.hover_thrust)

        def physics_step(dd):
            return mjx.step(model, dd)
    force_alpha = 1.0 if spec.force_filter_s <= 0 else 1.0 - math.exp(-dt_ctrl / spec.force_filter_s)
    i32 = jnp.int32

    acc0 = dict(
        sq_pos=jnp.zeros(3, dtype), sq_rot=jnp.zeros(3, dtype), n_trace=jnp.zeros((), dtype),
        peak_force=jnp.zeros((), dtype), sum_force=jnp.zeros((), dtype),
        n_contact=jnp.zeros((), dtype), n_sat=jnp.zeros((), dtype), n_steps=jnp.zeros((), dtype),
        max_gap=jnp.zeros((), dtype), sat_run=jnp.zeros((), i32), no_contact_run=jnp.zeros((), i32), force_lp=jnp.zeros((), dtype),
        failed=jnp.zeros((), bool), reason=jnp.zeros((), i32), fail_time=jnp.full((), -1.0, dtype),
        margins={k: jnp.full((), jnp.inf, dtype) for k in failure.MARGIN_NAMES},
        longest_no_contact=jnp.zeros((), i32), longest_sat=jnp.zeros((), i32),
        min_cos_tilt=jnp.ones((), dtype), onset_force=jnp.zeros((), dtype), n_onset=jnp.zeros((), dtype),
    )

    def control_step(carry, k):
        d, acc = carry
        t = (k * dt_ctrl).astype(dtype)
        cmd_pos, cmd_vel, surface, tracing = cmd(t)
        thrust, saturated = control_law(scene, (kt, kr, kw, kv), d.qpos, d.qvel, cmd_pos, cmd_vel)
        body_rot = quat_to_mat(d.qpos[3:7])
        body_pos = d.qpos[:3]

        def physics(dd, _):
            return physics_step(dd), None

        d_new, _ = jax.lax.scan(physics, d.replace(ctrl=thrust), None, length=spec.control_decimation)

        # Errors of the state at time t against the command at t (scored only while tracing).
        tip = body_pos + mv(body_rot, tool_offset)
        e_pos = surface - tip
        e_rot = vee(0.5 * (body_rot - body_rot.T))  # R_C = I
        # The solver's normal force, optionally low-passed (spec.force_filter_s; 0 = raw). At the
        # converged solver setting the sliding contact stays closed to within the soft-contact width;
        # at one Newton iteration the tip bounces (docs/simulation.md), which the raw metrics show.
        f_raw = _contact_normal_force(d_new)
        f_n = acc["force_lp"] + force_alpha * (f_raw - acc["force_lp"])

        # Failure checks on the new state.
        q, v = d_new.qpos, d_new.qvel
        rot_new = quat_to_mat(q[3:7])
        tip_new = q[:3] + mv(rot_new, tool_offset)
        in_contact = (tip_new[0] >= p.wall_x_m - spec.contact_margin_m) | (f_raw > 0.0)
        (no_contact_run, sat_run), lost, sat_long = failure.run_lengths(
            spec, p, (acc["no_contact_run"], acc["sat_run"]), tracing, in_contact, saturated)
        reason_now = failure.failure_reason(spec, p, q, v, rot_new, tip_new, cmd_pos,
                                            lost_contact=lost, saturated_long=sat_long)
        fail_now = (reason_now != failure.OK) & ~acc["failed"]
        alive = ~acc["failed"]
        # Margins over the steps the episode lived, its failing step included.
        step_m = failure.step_margins(spec, p, q, v, rot_new, tip_new, cmd_pos, (no_contact_run, sat_run))
        margins = {k: jnp.where(alive, jnp.minimum(acc["margins"][k], step_m[k].astype(dtype)),
                                acc["margins"][k]) for k in failure.MARGIN_NAMES}
        score = (tracing & alive).astype(dtype)
        onset = (tracing & (t < spec.trace_start_s + ONSET_WINDOW_S)).astype(dtype)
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
            margins=margins,
            longest_no_contact=jnp.where(alive, jnp.maximum(acc["longest_no_contact"], no_contact_run),
                                         acc["longest_no_contact"]),
            longest_sat=jnp.where(alive, jnp.maximum(acc["longest_sat"], sat_run), acc["longest_sat"]),
            min_cos_tilt=jnp.where(alive, jnp.minimum(acc["min_cos_tilt"], rot_new[2, 2]), acc["min_cos_tilt"]),
            onset_force=acc["onset_force"] + jnp.where(alive & (onset > 0), f_n, 0.0),  # no 0 * NaN
            n_onset=acc["n_onset"] + onset,
        )
        # A failed episode is frozen at its last good state, so no NaN or blow-up propagates.
        keep_old = acc["failed"] | fail_now
        d_next = jax.tree_util.tree_map(lambda a, b: jnp.where(keep_old, a, b), d, d_new)
        record = dict(time_s=t, tool_pos=tip, surface_pos=surface, contact_force_n=f_n, tracing=tracing,
                      qpos=d.qpos)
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
                                                                failure.DIVERGED, failure.OK))
    reward, terms = rewards.episode_reward(rms_pos, rms_rot, gains, learned_mask, failed, options.weights)
    undefined = jnp.asarray(jnp.nan, dtype)  # a failed episode has no complete trace to score
    return Metrics(
        reward=reward,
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
        safety_margin=failure.episode_margin(acc["margins"], failed, acc["fail_time"], spec.duration_s),
        margins=acc["margins"],
        longest_no_contact_s=acc["longest_no_contact"].astype(dtype) * dt_ctrl,
        longest_saturation_s=acc["longest_sat"].astype(dtype) * dt_ctrl,
        peak_tilt_rad=jnp.arccos(jnp.clip(acc["min_cos_tilt"], -1.0, 1.0)),
        onset_force_n=acc["onset_force"] / jnp.maximum(acc["n_onset"], 1.0),
    )


def batch_rollout(scene: Scene, gains, tasks: Task, spec: EpisodeSpec,
                  options: RolloutOptions = RolloutOptions(), learned_mask=None,
                  chunk_size: int | None = None) -> Metrics:
    """vmap of `rollout` over gains (B, 12) and tasks with (B,) leaves, in chunks of `chunk_size`
    episodes (lax.map) so that memory stays bounded. learned_mask: (12,) for every episode, or
    (B, 12), one per episode (a batch of several search spaces). Pure; jit from outside."""
    batch = gains.shape[0]
    if learned_mask is not None and jnp.ndim(learned_mask) == 2:
        fn = lambda args: rollout(scene, args[0], args[1], spec, options, args[2])  # noqa: E731
        xs = (gains, tasks, learned_mask)
    else:
        fn = lambda args: rollout(scene, args[0], args[1], spec, options, learned_mask)  # noqa: E731
        xs = (gains, tasks)
    if chunk_size is None or chunk_size >= batch:
        return jax.vmap(lambda *a: fn(a))(*xs)
    return jax.lax.map(fn, xs, batch_size=chunk_size)
