"""Per-episode task parameters (data) and the static episode specification."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .model import friction_of


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Task:
    """Per-episode task values; every leaf is an array, shape () for one episode or (B,) for a batch.

    shape_id indexes EpisodeSpec.paths (0 = circle, 1 = square by default).
    """

    friction: Any
    radius_m: Any
    speed_mps: Any
    depth_m: Any
    center_y_m: Any
    center_z_m: Any
    shape_id: Any

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return jnp.shape(self.friction)


SHAPES = ("circle", "square")

# The thesis's reference task (SPEC §2) and a small, fast variant for tests and CPU demos.
REFERENCE = dict(radius_m=1.0, speed_mps=0.2, depth_m=0.05, center_y_m=0.0, center_z_m=2.0)
FAST = dict(radius_m=0.15, speed_mps=0.3, depth_m=0.05, center_y_m=0.0, center_z_m=2.0)


def make_task(shape: str | int = "circle", surface: str | float = "glass", *, radius_m=None,
              speed_mps=None, depth_m=None, center_y_m=None, center_z_m=None,
              preset: str = "reference", shapes: tuple[str, ...] = SHAPES) -> Task:
    """One validated task. `preset` ("reference" or "fast") fills the values not given."""
    if preset not in ("reference", "fast"):
        raise ValueError(f"preset: must be 'reference' or 'fast', got {preset!r}")
    base = dict(REFERENCE if preset == "reference" else FAST)
    for k, v in dict(radius_m=radius_m, speed_mps=speed_mps, depth_m=depth_m,
                     center_y_m=center_y_m, center_z_m=center_z_m).items():
        if v is not None:
            base[k] = v
    if isinstance(shape, str):
        if shape not in shapes:
            raise ValueError(f"shape: unknown shape {shape!r}; allowed: {list(shapes)}")
        shape_id = shapes.index(shape)
    else:
        shape_id = int(shape)
    task = Task(friction=friction_of(surface), shape_id=shape_id, **base)
    validate_task(task, num_paths=len(shapes))
    return jax.tree_util.tree_map(lambda x: np.asarray(x), task)


def stack_tasks(tasks: list[Task]) -> Task:
    """Stack single-episode tasks into a batch Task with leaves of shape (B,)."""
    return jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *tasks)


def broadcast_task(task: Task, batch: int) -> Task:
    """Repeat (or check) a task to batch size B."""
    def bc(x):
        x = np.asarray(x)
        if x.ndim == 0:
            return np.broadcast_to(x, (batch,)).copy()
        if x.shape != (batch,):
            raise ValueError(f"task: leaves must have shape () or ({batch},), got {x.shape}")
        return x
    return jax.tree_util.tree_map(bc, task)


_RANGES = {
    "friction": (0.0, 10.0),
    "radius_m": (1e-3, 10.0),
    "speed_mps": (1e-3, 10.0),
    "depth_m": (0.0, 0.5),
    "center_y_m": (-100.0, 100.0),
    "center_z_m": (-100.0, 100.0),
}


def validate_task(task: Task, num_paths: int = len(SHAPES)) -> None:
    """Raise ValueError naming the field and its allowed range if any task value is bad."""
    for name, (lo, hi) in _RANGES.items():
        v = np.asarray(getattr(task, name), dtype=np.float64)
        if not np.all(np.isfinite(v)):
            raise ValueError(f"task.{name}: must be finite, got {v}")
        if np.any(v < lo) or np.any(v > hi):
            raise ValueError(f"task.{name}: allowed range [{lo}, {hi}], got {v}")
    sid = np.asarray(task.shape_id)
    if not np.issubdtype(sid.dtype, np.integer) or np.any(sid < 0) or np.any(sid >= num_paths):
        raise ValueError(f"task.shape_id: must be an integer in [0, {num_paths - 1}], got {sid}")


@dataclasses.dataclass(frozen=True)
class EpisodeSpec:
    """Static episode settings: phase durations, control rate, failure thresholds, trace recording.

    Only what changes array shapes or the traced program lives here; task values are data (Task).
    Durations: settle at the start point (tool 1 cm off the wall), ramp the command into the wall,
    hold, then trace for `trace_s` (the longest path in the batch; shorter paths hold at their end).
    `evaluate` refuses a `trace_s` shorter than the longest path of its tasks (the reward would score
    only the start of the path) unless `partial_trace` is True, which benchmarks and short tests set
    on purpose.
    """

    trace_s: float
    settle_s: float = 1.0
    ramp_s: float = 1.0
    hold_s: float = 0.5
    control_decimation: int = 1  # physics steps per control update (1 -> 500 Hz at dt = 2 ms)
    standoff_m: float = 0.01  # initial tip distance from the wall
    record_every: int = 0  # 0: no trace; else record tool/command every N control steps
    # Failure thresholds (each failure scores failure_reward and carries a reason code).
    max_no_contact_s: float = 0.5
    max_saturation_s: float = 0.5
    max_tilt_rad: float = math.radians(60.0)
    max_position_error_m: float = 1.0
    max_penetration_m: float = 0.03
    max_speed_mps: float = 10.0
    max_angular_speed_radps: float = 30.0
    # In contact: the solver reports a normal force or the tip is within this distance of the wall:
    # MuJoCo's soft-contact width (solimp 1 mm). At the converged solver setting the friction
    # constraint still lifts the sliding tip by 0.2-0.6 mm for tens of ms (docs/simulation.md;
    # Metrics.max_gap_m reports it); at one Newton iteration it bounced 2-3 mm off the wall.
    contact_margin_m: float = 0.001
    force_filter_s: float = 0.0  # low-pass time constant of the reported contact force (0: raw)
    partial_trace: bool = False  # True: a trace window shorter than the path is allowed (see above)

    def __post_init__(self):
        for name in ("trace_s", "settle_s", "ramp_s", "hold_s", "max_no_contact_s",
                     "max_saturation_s", "max_position_error_m", "max_penetration_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"EpisodeSpec.{name}: must be finite and >= 0, got {v}")
        if self.trace_s <= 0:
            raise ValueError(f"EpisodeSpec.trace_s: must be > 0, got {self.trace_s}")
        if int(self.control_decimation) < 1:
            raise ValueError(f"EpisodeSpec.control_decimation: must be >= 1, got {self.control_decimation}")
        if int(self.record_every) < 0:
            raise ValueError(f"EpisodeSpec.record_every: must be >= 0, got {self.record_every}")

    @property
    def trace_start_s(self) -> float:
        return self.settle_s + self.ramp_s + self.hold_s

    @property
    def duration_s(self) -> float:
        return self.trace_start_s + self.trace_s

    def num_control_steps(self, dt_s: float) -> int:
        steps = int(math.ceil(self.duration_s / (dt_s * self.control_decimation) - 1e-9))
        if self.record_every:
            steps = int(math.ceil(steps / self.record_every)) * self.record_every
        return steps


# Phase durations (s): the reference ones, and short ones for the fast test variant.
PHASES = {
    "reference": dict(settle_s=1.0, ramp_s=1.0, hold_s=0.5),
    "fast": dict(settle_s=0.5, ramp_s=0.5, hold_s=0.25),
}
