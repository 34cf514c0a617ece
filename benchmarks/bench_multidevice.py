"""Scaling of `evaluate` over several devices (shard_map over the batch axis).

On a multi-GPU host it measures steps/s for 1..N GPUs in the same process. On a CPU it can fake N
devices to check correctness and measure the sharding overhead (the devices share the same cores, so
no speed-up is expected there):

  XLA_FLAGS=--xla_force_host_platform_device_count=4 python benchmarks/bench_multidevice.py --batch 64
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import numpy as np

import mjx_hexa as mh


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=32768 if jax.default_backend() != "cpu" else 64)
    ap.add_argument("--trace-s", type=float, default=2.0)
    ap.add_argument("--chunk-size", type=int, default=65536)
    ap.add_argument("--out", default="results/bench")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    scene = mh.make_scene()
    task = mh.make_task("circle", "glass")
    spec = mh.EpisodeSpec(trace_s=args.trace_s, partial_trace=True)  # a fixed window: throughput
    steps = spec.num_control_steps(scene.params.timestep_s)
    rng = np.random.default_rng(0)
    gains = np.clip(mh.DEFAULT_GAINS * rng.uniform(0.8, 1.2, (args.batch, mh.NUM_GAINS)), *mh.GAIN_BOUNDS)
    tasks = mh.broadcast_task(task, args.batch)
    rows, reference = [], None
    n = jax.device_count()
    counts = sorted({1, 2, n} | {k for k in (4, 8) if k <= n})
    for k in counts:
        if k > n:
            continue
        t0 = time.perf_counter()
        m = mh.evaluate(scene, gains, tasks, spec, chunk_size=args.chunk_size, num_devices=k)
        jax.block_until_ready(m.reward)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        m = mh.evaluate(scene, gains * 1.001, tasks, spec, chunk_size=args.chunk_size, num_devices=k)
        jax.block_until_ready(m.reward)
        run = time.perf_counter() - t0
        r = np.asarray(m.reward)
        if reference is None:
            reference = r
        rows.append(dict(devices=k, batch=args.batch, steps_per_episode=steps, run_s=run,
                         compile_plus_first_s=first, steps_per_s=args.batch * steps / run,
                         max_abs_reward_diff_vs_1_device=float(np.max(np.abs(r - reference)))))
        print(json.dumps(rows[-1]), flush=True)
    base = rows[0]["steps_per_s"]
    for r in rows:
        r["speedup"] = r["steps_per_s"] / base
        r["efficiency"] = r["speedup"] / r["devices"]
    out = dict(backend=jax.default_backend(), device_kind=getattr(jax.devices()[0], "device_kind", ""),
               device_count=n, xla_flags=os.environ.get("XLA_FLAGS", ""), jax=jax.__version__, rows=rows)
    path = os.path.join(args.out, f"bench_multidevice_{jax.default_backend()}_{n}.json")
    with open(path, "w") as f:
        json.dump(out, f, indent=1)
    print("wrote", path)


if __name__ == "__main__":
    main()
