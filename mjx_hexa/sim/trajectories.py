"""Shapes on the wall as pure functions of time, and the episode's command (settle, ramp, trace).

A path maps (t, task) to the point on the wall surface and its velocity, both (3,), in the world
frame. The command frame is that point pushed `depth_m` into the wall, with identity orientation.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .small import select
from .task import PHASES, EpisodeSpec, Task

# A path: (t_s, task, wall_x_m) -> (surface position (3,), velocity (3,)); and its duration (task) -> s.
PathFn = Callable[[jnp.ndarray, Task, float], tuple[jnp.ndarray, jnp.ndarray]]
DurationFn = Callable[[Task], jnp.ndarray]


@dataclasses.dataclass(frozen=True)
class Path:
    name: str
    position_velocity: PathFn
    duration: DurationFn


def circle_path(t, task: Task, wall_x_m: float):
    """Circle of radius r centred at (y0, z0), started at (y0 + r, z0), counter-clockwise (SPEC §2)."""
    r, v = task.radius_m, task.speed_mps
    phase = v * t / r
    pos = jnp.stack([jnp.full_like(t, wall_x_m), task.center_y_m + r * jnp.cos(phase),
                     task.center_z_m + r * jnp.sin(phase)])
    vel = jnp.stack([jnp.zeros_like(t), -v * jnp.sin(phase), v * jnp.cos(phase)])
    return pos, vel


def circle_duration(task: Task):
    return 2.0 * jnp.pi * task.radius_m / task.speed_mps


def square_path(t, task: Task, wall_x_m: float):
    """Square of half side r centred at (y0, z0), five pieces over T = 8 r / v (SPEC §2)."""
    r, v = task.radius_m, task.speed_mps
    s = jnp.clip(v * t, 0.0, 8.0 * r)  # arc length travelled
    y0, z0 = task.center_y_m, task.center_z_m
    # The piece: the number of corners at arc lengths r, 3r, 5r, 7r passed (searchsorted, side
    # "right"), and the piece's values picked by selects (`small`: no while loop, reduction or
    # gather in the step's program)
    seg = sum((s >= c).astype(jnp.int32) for c in (r, 3 * r, 5 * r, 7 * r))
    pieces = [(y0 + r, z0 + s, 0.0 * v, v), (y0 + 2 * r - s, z0 + r, -v, 0.0 * v),
              (y0 - r, z0 + 4 * r - s, 0.0 * v, -v), (y0 - 6 * r + s, z0 - r, v, 0.0 * v),
              (y0 + r, z0 - 8 * r + s, 0.0 * v, v)]  # (y, z, v_y, v_z) of each piece
    y, z, vy, vz = select(seg, pieces)
    pos = jnp.stack([jnp.full_like(t, wall_x_m), y, z])
    vel = jnp.stack([jnp.zeros_like(t), vy, vz])
    return pos, vel


def square_duration(task: Task):
    return 8.0 * task.radius_m / task.speed_mps


CIRCLE = Path("circle", circle_path, circle_duration)
SQUARE = Path("square", square_path, square_duration)
# Order defines Task.shape_id; users append their own Path to EpisodeSpec.paths.
DEFAULT_PATHS: tuple[Path, ...] = (CIRCLE, SQUARE)


def _smoothstep(x):
    x = jnp.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def command(t, task: Task, paths: tuple[Path, ...], wall_x_m: float, settle_s: float, ramp_s: float,
            hold_s: float):
    """The command at time t of an episode.

    Phases: settle at the start point on the surface (depth 0); ramp the depth to `depth_m` (smooth);
    hold; trace the path once; then hold its end point.

    Returns:
      cmd_pos (3,): command position (surface point + depth along +x);
      cmd_vel (3,): command velocity (path velocity while tracing, else 0), the damper's feedforward;
      surface_pos (3,): the target point on the surface;
      tracing: bool, True during the trace phase (the scored window).
    """
    t_trace = settle_s + ramp_s + hold_s
    tau = t - t_trace
    duration = _switch_paths(task.shape_id, paths, lambda p: p.duration(task))
    tau_c = jnp.clip(tau, 0.0, duration)
    surface_pos, vel = _switch_paths(task.shape_id, paths,
                                     lambda p: p.position_velocity(tau_c, task, wall_x_m))
    tracing = (tau >= 0.0) & (tau <= duration)
    vel = jnp.where(tracing, vel, jnp.zeros_like(vel))
    depth = task.depth_m * _smoothstep((t - settle_s) / max(ramp_s, 1e-9))
    cmd_pos = surface_pos + jnp.stack([depth, 0.0 * depth, 0.0 * depth])
    return cmd_pos, vel, surface_pos, tracing


def _switch_paths(shape_id, paths, fn):
    """Evaluate fn on every path and select by shape_id (paths are few and cheap; stays vmappable)."""
    outs = [fn(p) for p in paths]
    if len(outs) == 1:
        return outs[0]
    return select(shape_id, outs)


def longest_path_s(tasks: Task, paths=None) -> float:
    """Duration (s) of the longest path among `tasks` (host-side; paths default to DEFAULT_PATHS)."""
    paths = DEFAULT_PATHS if paths is None else paths
    flat = jax.tree_util.tree_map(lambda x: np.atleast_1d(np.asarray(x)), tasks)
    sid = flat.shape_id.astype(np.int64)
    with jax.enable_x64(True):  # the path durations are host arithmetic: keep it in float64
        durations = np.stack([np.broadcast_to(np.asarray(p.duration(flat), np.float64), sid.shape)
                              for p in paths])  # (num_paths, B)
    return float(np.max(np.take_along_axis(durations, sid[None], axis=0)))


# Relative slack of the trace-window check: task values stored in float32 round the path's length.
TRACE_TOLERANCE = 1e-6


def check_trace_window(tasks: Task, spec: EpisodeSpec, paths=None) -> None:
    """Raise ValueError naming EpisodeSpec.trace_s if its window is shorter than the longest path of
    `tasks` (the reward would then score only the start of the path), unless spec.partial_trace."""
    if spec.partial_trace:
        return
    need = longest_path_s(tasks, paths)
    if spec.trace_s < need * (1 - TRACE_TOLERANCE):
        raise ValueError(
            f"EpisodeSpec.trace_s: the trace window ({spec.trace_s:.6g} s) is shorter than the "
            f"longest path of the tasks ({need:.6g} s); it must be >= {need:.6g} s to score the "
            "whole path (spec_for computes it; set partial_trace=True to score only its start)")


def spec_for(tasks: Task, paths=None, phases: str = "reference", **overrides) -> EpisodeSpec:
    """An EpisodeSpec whose trace window covers the longest path of `tasks` (host-side).

    `phases` picks the settle/ramp/hold durations of PHASES; keyword overrides win."""
    if phases not in PHASES:
        raise ValueError(f"phases: must be one of {sorted(PHASES)}, got {phases!r}")
    overrides = {**PHASES[phases], **overrides}
    return EpisodeSpec(trace_s=longest_path_s(tasks, paths), **overrides)
