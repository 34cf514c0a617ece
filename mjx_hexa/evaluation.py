"""Bounded-memory evaluation of arbitrarily large batches: host-side chunks of one compiled size."""

from __future__ import annotations

import jax
import numpy as np

from .rollout import Metrics, RolloutOptions, Scene, evaluate, validate_gains
from .task import EpisodeSpec, Task, broadcast_task, check_trace_window, validate_task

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
    larger than `max_batch`, task values in range, the trace window covering every task's path.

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


__all__ = ["MAX_BATCH", "Metrics", "chunk_plan", "evaluate_in_chunks"]
