"""Validated, jitted evaluation of batches of episodes: one compiled program per static setting,
sharded over devices, and host-side chunks of one compiled size for arbitrarily large batches."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from .gains import GAIN_BOUNDS, NUM_GAINS
from .rollout import Metrics, RolloutOptions, batch_rollout
from .scene import Scene
from .task import EpisodeSpec, Task, broadcast_task, validate_task
from .trajectories import check_trace_window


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
      spec: static episode spec; its trace window must cover the longest path (see `task.spec_for`).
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
    check_trace_window(tasks, spec, options.paths)
    if chunk_size is not None and int(chunk_size) < 1:
        raise ValueError(f"chunk_size: must be >= 1 or None, got {chunk_size}")
    ndev = jax.device_count() if num_devices is None else int(num_devices)
    if not 1 <= ndev <= jax.device_count():
        raise ValueError(f"num_devices: allowed range [1, {jax.device_count()}], got {num_devices}")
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


MAX_BATCH = 1_000_000


def chunk_plan(batch: int, chunk_size: int) -> list[tuple[int, int]]:
    """[(start, stop), ...] covering range(batch) in order, each at most chunk_size long."""
    if batch < 1:
        raise ValueError(f"batch: must be >= 1, got {batch}")
    if chunk_size < 1:
        raise ValueError(f"chunk_size: must be >= 1, got {chunk_size}")
    return [(s, min(s + chunk_size, batch)) for s in range(0, batch, chunk_size)]


def evaluate_in_chunks(scene: Scene, gains, tasks: Task, spec: EpisodeSpec,
                       options: RolloutOptions = RolloutOptions(), learned_mask=None,
                       chunk_size: int = 1024, max_batch: int = MAX_BATCH, evaluate_fn=evaluate):
    """`rollout.evaluate` over gains (B, 12) in host-side chunks of `chunk_size` episodes.

    Every chunk is padded to `chunk_size` (one compiled program) when B > chunk_size, so device
    memory is bounded by one chunk whatever B is; only the (B,) results grow with B.
    Inputs are checked up front, before any simulation: gains finite and in range, the batch no
    larger than `max_batch`, task values in range.

    Returns:
      Metrics with numpy leaves of shape (B, ...).
    """
    shape = np.shape(gains)
    if len(shape) == 2 and shape[0] > max_batch:
        raise ValueError(f"gains: batch of {shape[0]} episodes exceeds max_batch = {max_batch}; "
                         "split the work or raise evaluate.max_batch")
    g = validate_gains(gains)
    batch = g.shape[0]
    tasks = broadcast_task(tasks, batch)
    validate_task(tasks, num_paths=len(options.paths))
    check_trace_window(tasks, spec, options.paths)
    plan = chunk_plan(batch, chunk_size)
    outs = []
    for start, stop in plan:
        gc = g[start:stop]
        tc = jax.tree_util.tree_map(lambda x, a=start, b=stop: x[a:b], tasks)
        n = stop - start
        if len(plan) > 1 and n < chunk_size:  # pad the last chunk to the compiled size
            pad = chunk_size - n
            gc = np.concatenate([gc, np.repeat(gc[-1:], pad, axis=0)])
            tc = jax.tree_util.tree_map(lambda x: np.concatenate([x, np.repeat(x[-1:], pad)]), tc)
        m = evaluate_fn(scene, gc, tc, spec, options, learned_mask, chunk_size=None)
        outs.append(jax.tree_util.tree_map(lambda x, n=n: np.asarray(x)[:n], m))
    if len(outs) == 1:
        return outs[0]
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *outs)
