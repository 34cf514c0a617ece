"""Tracing an episode batch: the trace cache of `mh.rollout` (`rollout._episode`) against the path
before it, where a child process replaces `_episode` by its unjitted body, so that the episode is
traced under vmap at every batch size. Every measure runs in a fresh process with the persistent
cache off:
- `jax.make_jaxpr` of a vmapped batch at several batch sizes (tracing only);
- driver runs (`learning.run`, one 4-D BO method, learn_fast's initial design of 8 then 2 rounds
  of 1: the two batch shapes of a `learn`), --repeats per path, alternating. A run's `compile_s`
  is its two round programs traced, lowered and compiled.
Writes JSON.

  JAX_PLATFORMS=cpu python benchmarks/bench_trace.py --out docs/bench/trace_cpu.json

Task: the fast circle of `tiny.toml` (glass, fast phases), HexaParams defaults; batch sizes as a
learn run and the tests meet them (the initial design, later rounds, an evaluate call).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import subprocess
import sys
import time

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import mjx_hexa as mh  # noqa: E402
from benchmarks.profile_step import device_info, git_state, write_doc  # noqa: E402

ro = importlib.import_module("mjx_hexa.sim.rollout")  # the module (mjx_hexa.sim.rollout is also a function)


def batch(scene, gains, tasks, spec):
    return ro.batch_rollout(scene, gains, tasks, spec)


def trace_s(fn, scene, batch, task, spec) -> float:
    gains = np.stack([mh.DEFAULT_GAINS] * batch)
    tasks = mh.broadcast_task(task, batch)
    t0 = time.perf_counter()
    jax.make_jaxpr(lambda sc, g, t: fn(sc, g, t, spec))(scene, gains, tasks)
    return time.perf_counter() - t0


def driver_run(scene, task, spec) -> dict:
    import gp_jax as gj
    from mjx_hexa import learning

    space = mh.search_space("4d")
    config = gj.BOConfig(dims=4, budget=10, n_init=8, optimizer="local", conditioning="logistic",
                         fit_optimizer="adam", fit_restarts=4, fit_steps=60, num_raw_samples=1024,
                         num_restarts=8, num_samples_per_box=256, num_restarts_per_box=2, num_steps=30)
    method = learning.Method("4d", config, learning.GainObjective(space, spec))
    t0 = time.perf_counter()
    run = learning.run([method], scene, mh.broadcast_task(task, 1), jax.random.PRNGKey(0)[None])
    return dict(compile_s=run.compile_s, run_s=run.run_s, wall_s=time.perf_counter() - t0,
                y=np.asarray(run.states[0].y[0][:10]).tolist())


def child(name, measure, batches):
    """One measure of one path, in this (fresh) process."""
    if name == "uncached":  # the episode body without its trace cache, as before it
        ro._episode = ro._episode.__wrapped__
    scene = mh.make_scene()
    task = mh.make_task("circle", "glass", preset="fast", radius_m=0.05, speed_mps=0.5)
    spec = mh.spec_for(task, phases="fast", settle_s=0.2, ramp_s=0.2, hold_s=0.1)
    if measure == "driver":
        return dict(path=name, **driver_run(scene, task, spec))
    return [dict(path=name, batch=b, trace_s=trace_s(batch, scene, b, task, spec)) for b in batches]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", default="3,2,16,1")
    ap.add_argument("--out", default="docs/bench/trace_cpu.json")
    ap.add_argument("--repeats", type=int, default=2, help="driver runs per path, alternating")
    ap.add_argument("--child", nargs=2, metavar=("PATH", "MEASURE"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    batches = [int(b) for b in args.batches.split(",")]
    if args.child:
        print(json.dumps(child(*args.child, batches)))
        return
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR="")

    def run_child(name, measure):
        p = subprocess.run([sys.executable, os.path.abspath(__file__), "--child", name, measure,
                            "--batches", args.batches], capture_output=True, text=True, check=True, env=env)
        return json.loads(p.stdout.strip().splitlines()[-1])

    rows, driver = [], []
    for name in PATHS:
        rows += run_child(name, "jaxpr")
        for r in rows[-len(batches):]:
            print(f"{name:9s} make_jaxpr B = {r['batch']:3d}: {r['trace_s']:.2f} s", flush=True)
    for _ in range(args.repeats):
        for name in PATHS:
            driver.append(run_child(name, "driver"))
            print(f"{name:9s} driver run: compile {driver[-1]['compile_s']:.1f} s, "
                  f"wall {driver[-1]['wall_s']:.1f} s", flush=True)
    total = {p: sum(r["trace_s"] for r in rows if r["path"] == p) for p in PATHS}
    compile_s = {p: [d["compile_s"] for d in driver if d["path"] == p] for p in PATHS}
    write_doc(args.out, dict(
        device=device_info(), git=git_state(), batches=batches, rows=rows, make_jaxpr_total_s=total,
        driver=driver, driver_compile_s=compile_s,
        same_rewards=len({json.dumps(d["y"]) for d in driver}) == 1,
        note="every measure in a fresh process, persistent cache off; make_jaxpr rows are tracing "
             "only; a driver run's compile_s is both round programs traced, lowered and compiled; "
             "driver runs alternate between the paths"))


PATHS = ("uncached", "cached")


if __name__ == "__main__":
    main()
