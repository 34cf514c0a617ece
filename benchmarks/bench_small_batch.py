"""Small batches: wall time of one `evaluate` call (MJX on this backend) at B = 1, 8, 64 against one
episode stepped by C MuJoCo with the MJX episode's controller (`reference.c_mujoco_episode`), and
C MuJoCo's bare physics step rate (no controller: the bound for a C path). Writes JSON.

  JAX_PLATFORMS=cpu python benchmarks/bench_small_batch.py --out docs/bench/small_batch_cpu.json

Episodes: the fast circle (preset "fast", fast phases, whole path) and the reference circle
(r = 1 m, v = 0.2 m/s, reference phases, whole path), glass, default gains +- 10 %, HexaParams
defaults (4 Newton iterations, filterexact motors).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import mujoco
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import mjx_hexa as mh  # noqa: E402
from benchmarks.profile_step import device_info, git_state, write_doc  # noqa: E402
from mjx_hexa.sim import reference  # noqa: E402


def episodes():
    fast = mh.make_task("circle", "glass", preset="fast")
    ref = mh.make_task("circle", "glass")
    return {"fast": (fast, mh.spec_for(fast, phases="fast")),
            "reference": (ref, mh.spec_for(ref))}


def gains_for(batch):
    rng = np.random.default_rng(batch)
    return np.clip(mh.DEFAULT_GAINS * rng.uniform(0.9, 1.1, (batch, 12)), 0.01, 50)


def time_mjx(scene, task, spec, batch, repeats):
    g = gains_for(batch)
    t0 = time.perf_counter()
    m = mh.evaluate(scene, g, task, spec)
    jax.block_until_ready(m.reward)
    first = time.perf_counter() - t0
    runs = []
    for r in range(repeats):
        t0 = time.perf_counter()
        m = mh.evaluate(scene, np.clip(g * (1 + 0.001 * (r + 1)), 0.01, 50), task, spec)
        jax.block_until_ready(m.reward)
        runs.append(time.perf_counter() - t0)
    run = min(runs)
    steps = spec.num_control_steps(scene.params.timestep_s)
    return dict(path="mjx", batch=batch, steps_per_episode=steps, first_call_s=first,
                call_s=run, runs_s=runs, per_episode_s=run / batch, per_step_us=1e6 * run / steps,
                failed=int(np.sum(np.asarray(m.failed))))


def time_c(scene, task, spec):
    t0 = time.perf_counter()
    c = reference.c_mujoco_episode(scene, mh.DEFAULT_GAINS, task, spec)
    run = time.perf_counter() - t0
    steps = spec.num_control_steps(scene.params.timestep_s)
    return dict(path="c_mujoco_episode", batch=1, steps_per_episode=steps, call_s=run,
                per_episode_s=run, per_step_us=1e6 * run / steps, failed=int(c["failed"]))


def c_physics_rate(params, steps=20000):
    """mj_step alone at hover thrust (no controller, no Python per step beyond the loop)."""
    model = mh.build_model(params)
    data = mujoco.MjData(model)
    scene = mh.make_scene(params)
    data.act[:] = np.asarray(scene.hover_thrust)
    data.ctrl[:] = data.act
    t0 = time.perf_counter()
    mujoco.mj_step(model, data, nstep=steps)
    run = time.perf_counter() - t0
    return dict(path="c_mj_step_only", steps=steps, run_s=run, per_step_us=1e6 * run / steps,
                steps_per_s=steps / run)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batches", default="1,8,64")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="docs/bench/small_batch_cpu.json")
    a = ap.parse_args(argv)
    batches = [int(b) for b in a.batches.split(",")]
    scene = mh.make_scene()
    rows = []
    for name, (task, spec) in episodes().items():
        r = time_c(scene, task, spec)
        r["episode"] = name
        rows.append(r)
        print(f"{name:9s} C MuJoCo episode {r['call_s']:7.3f} s ({r['per_step_us']:.1f} us/step)", flush=True)
        for b in batches:
            r = time_mjx(scene, task, spec, b, a.repeats)
            r["episode"] = name
            rows.append(r)
            print(f"{name:9s} MJX B={b:3d} call {r['call_s']:7.3f} s  per episode {r['per_episode_s']:7.4f} s "
                  f"({r['per_step_us']:.1f} us per batched step)", flush=True)
    bare = c_physics_rate(scene.params)
    print(f"C mj_step alone: {bare['per_step_us']:.2f} us/step", flush=True)
    doc = dict(command="python " + " ".join([os.path.relpath(__file__)] + (argv if argv is not None else sys.argv[1:])),
               device=device_info(), git=git_state(), persistent_cache=os.environ.get("JAX_COMPILATION_CACHE_DIR", ""),
               physics=dict(solver_iterations=scene.params.solver_iterations,
                            motor_dyntype=scene.params.motor_dyntype),
               episodes={k: dict(steps=s.num_control_steps(scene.params.timestep_s), trace_s=s.trace_s)
                         for k, (_, s) in episodes().items()},
               rows=rows, c_physics_only=bare)
    write_doc(a.out, doc)


if __name__ == "__main__":
    main()
