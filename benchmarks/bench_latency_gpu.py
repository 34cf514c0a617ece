"""Issue 14 on an accelerator, in one call: per-step latency of the old and candidate step programs
at B = 1 and 512 (and the same step on the host CPU), the command-buffer XLA flag, one reference
episode on the GPU against the small-batch CPU path, the lone 50-episode 4-D reference-circle
`learn` with and without that path, and throughput at B = 65,536. Each section writes its JSON to
--out as soon as it is done; a section that would start after --time-limit-s is skipped (listed in
summary.json).

  PYTHONUNBUFFERED=1 JAX_PLATFORMS=cuda,cpu python benchmarks/bench_latency_gpu.py --out $OUT/latency

The CPU backend must be visible next to the GPU (JAX_PLATFORMS=cuda,cpu or unset) for the
small-batch path. The learn run without that path is cut to --old-learn-budget episodes (each is a
full GPU episode); its per-episode time is what a 50-episode run would pay per round.

Physics at HexaParams defaults (4 Newton iterations, filterexact motors) everywhere.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import itertools
import json
import os
import subprocess
import sys
import tempfile
import time

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import mjx_hexa as mh  # noqa: E402
from benchmarks import profile_step as ps  # noqa: E402
from mjx_hexa.sim.placement import Placement, evaluate_placed  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
# XLA's GPU command buffers (CUDA graphs) for every command kind, loops and conditionals included:
# a while loop then runs on the device without a host round trip per iteration.
COMMAND_BUFFER_FLAG = ("--xla_gpu_enable_command_buffer="
                       "FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CONDITIONAL,WHILE")


class Run:
    def __init__(self, out, limit_s):
        self.out, self.limit_s, self.t0 = out, limit_s, time.perf_counter()
        self.summary = dict(device=ps.device_info(), git=ps.git_state(), sections={}, skipped=[])
        os.makedirs(out, exist_ok=True)

    def elapsed(self):
        return time.perf_counter() - self.t0

    def section(self, name, fn, *args):
        if self.elapsed() > self.limit_s:
            print(f"[{self.elapsed():6.1f} s] skip {name} (time limit)", flush=True)
            self.summary["skipped"].append(name)
            return None
        print(f"[{self.elapsed():6.1f} s] {name} ...", flush=True)
        t = time.perf_counter()
        try:
            result = fn(*args)
        except Exception as err:  # noqa: BLE001  (one section's failure must not lose the others)
            result = dict(error=f"{type(err).__name__}: {err}")
            print(f"  {name} failed: {result['error']}", flush=True)
        result = dict(section=name, section_wall_s=time.perf_counter() - t,
                      device=self.summary["device"], **result)
        self.write(name + ".json", result)
        self.summary["sections"][name] = dict(wall_s=result["section_wall_s"],
                                              error=result.get("error"))
        self.write("summary.json", self.summary)
        return result

    def write(self, name, obj):
        with open(os.path.join(self.out, name), "w") as f:
            json.dump(obj, f, indent=1, default=str)


def step_latency(variants, batches, steps, repeats):
    """Per-step time of the scanned closed-loop step, every variant on the default device, and the
    default one on the host CPU at the smallest batch (the small-batch path)."""
    task, spec = ps.step_task_spec()
    rows = []
    for b, n in zip(batches, steps):
        group = [ps.compile_variant(ps.VARIANTS[v], b, n, task, spec) for v in variants]
        if b == min(batches) and jax.default_backend() != "cpu":
            group.append(ps.compile_variant(ps.VARIANTS["default"], b, n, task, spec,
                                            device=jax.devices("cpu")[0]))
        ps.time_rows(group, repeats)
        for r in group:
            print(f"  {r['variant']:14s} {r['platform']:4s} B={b:5d} {r['per_step_us']:9.2f} us/step "
                  f"compile {r['compile_s']:6.2f} s", flush=True)
        rows += group
    base = {(r["batch"], r["platform"]): r for r in rows if r["variant"] == variants[0]}
    for r in rows:
        r["speedup_vs_first_variant"] = base[(r["batch"], jax.default_backend())]["per_step_us"] / r["per_step_us"]
    return dict(what="scanned closed-loop step (benchmarks/profile_step.py), per-step wall time",
                variants={v: dataclasses.asdict(ps.VARIANTS[v]) for v in variants}, rows=rows)


def command_buffers(variants, batches, steps, timeout_s):
    """profile_step.py in a subprocess with XLA's command buffers on for loops and conditionals."""
    out = os.path.join(tempfile.mkdtemp(), "cmdbuf.json")
    env = dict(os.environ, XLA_FLAGS=(os.environ.get("XLA_FLAGS", "") + " " + COMMAND_BUFFER_FLAG).strip())
    cmd = [sys.executable, os.path.join(HERE, "profile_step.py"), "--variants", ",".join(variants),
           "--batches", ",".join(map(str, batches)), "--steps", ",".join(map(str, steps)),
           "--repeats", "3", "--out", out]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout_s)
    res = dict(xla_flags=env["XLA_FLAGS"], returncode=p.returncode, stdout_tail=p.stdout[-3000:],
               stderr_tail=p.stderr[-3000:])
    if p.returncode == 0:
        with open(out) as f:
            res["profile"] = json.load(f)
    return res


def reference_episode(repeats, placement, physics=("mjx",)):
    """One reference-circle episode (B = 1, 16,958 control steps) as `evaluate` runs it on the
    default device, and through `evaluate_placed` (the CPU at this batch size), for each physics
    step (RolloutOptions.physics)."""
    scene = mh.make_scene()
    task = mh.make_task("circle", "glass")
    spec = mh.spec_for(task)
    rows = []
    paths = (("evaluate", mh.evaluate), ("evaluate_placed", functools.partial(evaluate_placed, placement=placement)))
    for phys, (path, fn) in itertools.product(physics, paths):
        opts = mh.RolloutOptions(physics=phys)
        t0 = time.perf_counter()
        m = fn(scene, mh.DEFAULT_GAINS, task, spec, opts)
        jax.block_until_ready(m.reward)
        first = time.perf_counter() - t0
        runs = []
        for r in range(repeats):
            t0 = time.perf_counter()
            m = fn(scene, mh.DEFAULT_GAINS * (1 + 0.001 * (r + 1)), task, spec, opts)
            jax.block_until_ready(m.reward)
            runs.append(time.perf_counter() - t0)
        steps = spec.num_control_steps(scene.params.timestep_s)
        rows.append(dict(path=path, physics=phys, platform=list(m.reward.devices())[0].platform, batch=1,
                         steps=steps, first_call_s=first, call_s=min(runs), runs_s=runs,
                         per_step_us=1e6 * min(runs) / steps,
                         tracking_error_m=float(np.asarray(m.tracking_error_m)[0]),
                         failure_reason=int(np.asarray(m.failure_reason)[0])))
        print(f"  {path:16s} {phys:5s} {rows[-1]['platform']:4s} {min(runs):7.3f} s per episode "
              f"({rows[-1]['per_step_us']:.1f} us/step), first call {first:.1f} s", flush=True)
    return dict(task="reference circle r=1 m v=0.2 m/s glass, reference phases", rows=rows,
                placement=dataclasses.asdict(placement))


def lone_learn(budget, placement, use_placement, physics="mjx"):
    """One `mjx-hexa learn` run's rounds through the learning driver: reference circle, glass, 4-D
    space, `budget` episodes, one per round after the initial design; on the device that
    `placement` picks (use_placement) or JAX's default. The driver compiles its two round programs
    first, so run_s is the wall time after compilation."""
    from mjx_hexa.app import config as cfgm
    from mjx_hexa.app import learn as lm
    from mjx_hexa.learning import driver

    cfg = cfgm.load(None, {"task.preset": "reference", "task.shape": "circle", "learn.space": "4d",
                           "learn.budget": budget, "learn.n_init": min(8, budget),
                           "evaluate.physics": physics, "run.out": tempfile.mkdtemp()})
    task = lm.build_task(cfg)
    spec, space = lm.build_spec(cfg, task), lm.build_space(cfg)
    config = lm.build_bo_config(cfg, space.dim)
    first = tuple(map(tuple, space.project(np.asarray(space.base))[None]))
    method = driver.Method("learn", config, lm.build_objective(cfg, space, spec), initial_points=first)
    device = placement.device_for(max(config.n_init, config.q)) if use_placement else None
    t0 = time.perf_counter()
    res = driver.run([method], mh.make_scene(), mh.broadcast_task(task, 1),
                     jax.random.PRNGKey(0)[None], device=device)
    wall = time.perf_counter() - t0
    y = np.asarray(res.states[0].y)[0]
    print(f"  learn budget={budget} on {device or jax.devices()[0]}: {res.run_s:.1f} s after "
          f"{res.compile_s:.1f} s of compilation", flush=True)
    return dict(budget=budget, use_placement=use_placement, physics=physics,
                placement=dataclasses.asdict(placement),
                learn_device=str(device or jax.devices()[0]), compile_s=res.compile_s, run_s=res.run_s,
                wall_s=wall, per_episode_s=res.run_s / budget, best_reward=float(np.max(y)),
                steps_per_episode=spec.num_control_steps(mh.make_scene().params.timestep_s))


def throughput(variants, batch, chunk_size, repeats):
    """`evaluate`'s program (jit of batch_rollout, chunked) at B = batch on a 2,250-step
    reference-circle window (as bench_rollout.py), the old step and the candidates (scenes from
    profile_step.scene_for, solver patched while tracing if asked)."""
    task = mh.make_task("circle", "glass")
    spec = mh.EpisodeSpec(trace_s=1.0, partial_trace=True)
    rng = np.random.default_rng(0)
    gains = np.clip(mh.DEFAULT_GAINS * rng.uniform(0.8, 1.2, (batch, 12)), 0.01, 50)
    rows = []
    tasks = jax.tree_util.tree_map(np.asarray, mh.broadcast_task(task, batch))
    for v in variants:
        var = ps.VARIANTS[v]
        scene = ps.scene_for(var)
        # evaluate's program, jitted afresh per variant so that each one is traced (under ctx)
        fn = jax.jit(functools.partial(mh.batch_rollout, spec=spec, chunk_size=chunk_size,
                                       options=mh.RolloutOptions(physics=var.physics)))
        g = jax.numpy.asarray(gains, scene.dtype)
        t0 = time.perf_counter()
        with ps.trace_context(var, scene):
            m = fn(scene, g, tasks)
            jax.block_until_ready(m.reward)
        first = time.perf_counter() - t0
        runs = []
        for r in range(repeats):
            t0 = time.perf_counter()
            m = fn(scene, g * (1 + 0.001 * (r + 1)), tasks)
            jax.block_until_ready(m.reward)
            runs.append(time.perf_counter() - t0)
        steps = spec.num_control_steps(scene.params.timestep_s)
        rows.append(dict(variant=v, batch=batch, chunk_size=chunk_size, steps=steps,
                         first_call_s=first, run_s=min(runs), runs_s=runs,
                         steps_per_s=batch * steps / min(runs),
                         failed_fraction=float(np.mean(np.asarray(m.failed)))))
        print(f"  {v:14s} B={batch} {rows[-1]['steps_per_s'] / 1e6:7.2f} M steps/s", flush=True)
    return dict(rows=rows)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="folder for the JSON files")
    ap.add_argument("--time-limit-s", type=float, default=420.0,
                    help="no section starts after this many seconds")
    ap.add_argument("--variants", default="old,default,ls1,select_solver,unroll2")
    ap.add_argument("--step-batches", default="1,512")
    ap.add_argument("--step-steps", default="2250,2250", help="scanned steps per --step-batches entry")
    ap.add_argument("--cmdbuf-variants", default="old,default,select_solver")
    ap.add_argument("--throughput-variants", default="old,default")
    ap.add_argument("--throughput-batch", type=int, default=65536)
    ap.add_argument("--throughput-chunk", type=int, default=65536)
    ap.add_argument("--learn-budget", type=int, default=50)
    ap.add_argument("--old-learn-budget", type=int, default=5,
                    help="episodes of the learn run without the small-batch path (each costs a "
                         "full GPU episode; 50 would not fit one call)")
    ap.add_argument("--cpu-max-batch", type=int, default=Placement().cpu_max_batch)
    ap.add_argument("--sections", default="step,episode,learn_placed,learn_old,throughput,cmdbuf")
    ap.add_argument("--physics", default="mjx",
                    help="RolloutOptions.physics values of the episode and learn sections (e.g. "
                         "mjx,fused); a learn section of physics P != mjx writes <section>_P.json")
    a = ap.parse_args(argv)
    run = Run(a.out, a.time_limit_s)
    run.summary["command"] = "python " + " ".join([os.path.relpath(__file__)] + (argv or sys.argv[1:]))
    placement = Placement(cpu_max_batch=a.cpu_max_batch)
    variants = [v for v in a.variants.split(",") if v]
    sections = a.sections.split(",")
    physics = [p for p in a.physics.split(",") if p]
    for p in physics:
        if p not in mh.PHYSICS:
            ap.error(f"--physics: unknown {p!r}; allowed: {list(mh.PHYSICS)}")
    sb = [int(x) for x in a.step_batches.split(",")]
    ss = [int(x) for x in a.step_steps.split(",")]
    for name in sections:
        if name == "step":
            run.section("step", step_latency, variants, sb, ss, 3)
        elif name == "throughput":
            run.section("throughput", throughput, a.throughput_variants.split(","),
                        a.throughput_batch, a.throughput_chunk, 2)
        elif name == "episode":
            run.section("episode", reference_episode, 3, placement, physics)
        elif name in ("learn_placed", "learn_old"):
            budget = a.learn_budget if name == "learn_placed" else a.old_learn_budget
            for ph in physics:
                run.section(name if ph == "mjx" else f"{name}_{ph}", lone_learn, budget, placement,
                            name == "learn_placed", ph)
        elif name == "cmdbuf":
            left = max(30, int(a.time_limit_s + 60 - run.elapsed()))
            run.section("cmdbuf", command_buffers, a.cmdbuf_variants.split(","), sb, ss, left)
        else:
            ap.error(f"--sections: unknown {name!r}")
    run.summary["total_wall_s"] = run.elapsed()
    run.write("summary.json", run.summary)
    print(f"done in {run.elapsed():.1f} s; JSON in {a.out}", flush=True)


if __name__ == "__main__":
    main()
