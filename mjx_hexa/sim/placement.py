"""Where a batch of episodes runs: small batches on the CPU backend, whose step has less latency
than an accelerator's launch-bound step, larger ones on the default backend (issue 14)."""

from __future__ import annotations

import dataclasses

import jax

from .evaluation import evaluate, validate_gains
from .rollout import Metrics, RolloutOptions
from .scene import Scene
from .task import EpisodeSpec, Task

# Batches of at most this many episodes run on the CPU when the default backend is an accelerator.
# Why 16: at the studies' solver setting one MJX step on the 2-core CPU costs 32-46 us at B = 1,
# 104-123 us at B = 8 and 637-850 us at B = 64 (docs/bench/small_batch_cpu.json); interpolated, it
# passes the 250 us of a GPU step (docs/bench/bench_rollout_gpu.json, at any batch up to 8k) near
# B = 20. A host with more cores or a faster GPU step moves the crossover: measure it
# (benchmarks/bench_latency_gpu.py) and pass Placement(cpu_max_batch=...).
DEFAULT_CPU_MAX_BATCH = 16


@dataclasses.dataclass(frozen=True)
class Placement:
    """The rule that picks a backend by batch size.

    cpu_max_batch: batches of 1..cpu_max_batch episodes run on the CPU backend when the default
      backend is not the CPU; 0 never moves a batch.
    """

    cpu_max_batch: int = DEFAULT_CPU_MAX_BATCH

    def __post_init__(self):
        if isinstance(self.cpu_max_batch, bool) or int(self.cpu_max_batch) < 0:
            raise ValueError(f"Placement.cpu_max_batch: allowed an integer >= 0, "
                             f"got {self.cpu_max_batch!r}")

    def platform_for(self, batch: int, default_platform: str | None = None) -> str:
        """The platform ("cpu", or the default backend's name) a batch of `batch` episodes runs on."""
        default_platform = jax.default_backend() if default_platform is None else default_platform
        if batch < 1:
            raise ValueError(f"batch: must be >= 1, got {batch}")
        if default_platform != "cpu" and batch <= self.cpu_max_batch:
            return "cpu"
        return default_platform

    def device_for(self, batch: int):
        """The jax device for batches of `batch` episodes: the first CPU device where `platform_for`
        moves them to the CPU, else None (JAX's default device; also on a CPU-only host)."""
        moved = jax.default_backend() != "cpu" and self.platform_for(batch) == "cpu"
        return jax.devices("cpu")[0] if moved else None


def evaluate_placed(scene: Scene, gains, tasks: Task, spec: EpisodeSpec,
                    options: RolloutOptions = RolloutOptions(), learned_mask=None,
                    placement: Placement = Placement(), **evaluate_kwargs) -> Metrics:
    """`evaluation.evaluate` on the backend that `placement` picks for this batch size.

    On the CPU the scene is copied to the first CPU device and the batch runs there unsharded
    (num_devices=1), also on a CPU-only host; otherwise this is `evaluate(scene, gains, ...)`.
    Either way it is the same program, compiled for that backend (tests/sim/test_fast_paths.py).

    Returns:
      Metrics with (B, ...) leaves, on the device the batch ran on.
    """
    batch = validate_gains(gains).shape[0]
    if placement.platform_for(batch) != "cpu":
        return evaluate(scene, gains, tasks, spec, options, learned_mask, **evaluate_kwargs)
    # A scene committed to the CPU device commits the program there: evaluate's own (uncommitted)
    # gains and task arrays follow it.
    evaluate_kwargs["num_devices"] = 1
    return evaluate(jax.device_put(scene, jax.devices("cpu")[0]), gains, tasks, spec, options,
                    learned_mask, **evaluate_kwargs)


__all__ = ["DEFAULT_CPU_MAX_BATCH", "Placement", "evaluate_placed"]
