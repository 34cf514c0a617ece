"""Tracing an episode batch: the trace cache of `mh.rollout` (`rollout._episode`) against tracing the
episode body under vmap at every batch size (the path before it, `rollout._rollout` called
directly), each path in a fresh process of its own, with the persistent cache off. Two measures per
path: `jax.make_jaxpr` of a vmapped batch at several batch sizes (tracing only), and one driver run
(`learning.run`, one 4-D BO method, learn_fast's initial design of 8 then 2 rounds of 1: the two
batch shapes of a `learn`), whose `compile_s` is its two round programs traced, lowered and
compiled. Writes JSON.

  JAX_PLATFORMS=cpu python benchmarks/bench_trace.py --out docs/bench/trace_cpu.json

Task: the fast circle of `tiny.toml` (glass, fast phases), HexaParams defaults; batch sizes as a
learn run and the tests meet them (the initial design, later rounds, an evaluate call).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import os
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import mjx_hexa as mh  # noqa: E402
from benchmarks.profile_step import device_info, git_state, write_doc  # noqa: E402
ro = importlib.import_module("mjx_hexa.sim.rollout")  # the module (mjx_hexa.sim.rollout is also a function)


def uncached(scene, gains, tasks, spec):
    """The episode traced under vmap, as `rollout` did before its trace cache."""
    def one(g, t):
        with jax.enable_x64(False):
            return ro._rollout(scene, g, t, spec, ro.RolloutOptions(), jnp.ones(mh.NUM_GAINS, scene.dtype))
    return jax.vmap(one)(gains, tasks)


def cached(scene, gains, tasks, spec):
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


def one_path(name, batches):
    if name == "uncached":  # the episode body without its trace cache, as before it
        ro._episode = ro._episode.__wrapped__
    scene = mh.make_scene()
    task = mh.make_task("circle", "glass", preset="fast", radius_m=0.05, speed_mps=0.5)
    spec = mh.spec_for(task, phases="fast", settle_s=0.2, ramp_s=0.2, hold_s=0.1)
    fn = dict(uncached=uncached, cached=cached)[name]
    rows = [dict(path=name, batch=b, trace_s=trace_s(fn, scene, b, task, spec)) for b in batches]
    return dict(rows=rows, driver=driver_run(mh.make_scene(), task, dataclasses.replace(spec, hold_s=0.11)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", default="3,2,16,1")
    ap.add_argument("--out", default="docs/bench/trace_cpu.json")
    ap.add_argument("--path", choices=("uncached", "cached"), help=argparse.SUPPRESS)  # one child
    args = ap.parse_args(argv)
    batches = [int(b) for b in args.batches.split(",")]
    if args.path:
        print(json.dumps(one_path(args.path, batches)))
        return
    rows, driver = [], {}
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR="")
    for name in ("uncached", "cached"):
        p = subprocess.run([sys.executable, os.path.abspath(__file__), "--path", name, "--batches",
                            args.batches], capture_output=True, text=True, check=True, env=env)
        got = json.loads(p.stdout.strip().splitlines()[-1])
        rows += got["rows"]
        driver[name] = got["driver"]
        for r in got["rows"]:
            print(f"{name:9s} make_jaxpr B = {r['batch']:3d}: {r['trace_s']:.2f} s", flush=True)
        print(f"{name:9s} driver run: compile {got['driver']['compile_s']:.1f} s, "
              f"wall {got['driver']['wall_s']:.1f} s", flush=True)
    total = {p: sum(r["trace_s"] for r in rows if r["path"] == p) for p in ("uncached", "cached")}
    write_doc(args.out, dict(
        device=device_info(), git=git_state(), batches=batches, rows=rows, make_jaxpr_total_s=total,
        driver=driver, same_rewards=driver["uncached"]["y"] == driver["cached"]["y"],
        note="each path in a fresh process, persistent cache off; make_jaxpr rows are tracing "
             "only; the driver run's compile_s is both round programs traced, lowered and "
             "compiled (its episode spec differs from the make_jaxpr rows' so that no trace is "
             "shared between the two measures)"))


if __name__ == "__main__":
    main()
