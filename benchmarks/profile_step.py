"""Profile of one closed-loop MJX step (controller, allocation, motor lag, mjx.step) and a sweep of
candidate settings that may make it cheaper: HLO op / fusion / loop counts of the compiled program,
compile time, and per-step time of a scanned rollout at small and large batch. Writes JSON.

  JAX_PLATFORMS=cpu python benchmarks/profile_step.py --out docs/bench/profile_step_cpu.json
  python benchmarks/profile_step.py --variants default,neutral_flags --batches 1,512 --out X.json

Physics at HexaParams defaults (4 Newton iterations, filterexact motors). Variants (--variants):
  old                the step of main at 7470714: the square path's searchsorted is a while loop
  default            this branch's step: the studies' model as built by make_scene
  neutral_flags      StepOptions(disable=PHYSICS_NEUTRAL_FLAGS): stages this scene does not use
  no_warmstart       Newton solver not warm-started (changes the solution in principle)
  ls1, ls2           line-search iterations 1 or 2 (default 4)
  jac_sparse         sparse Jacobian (default: auto = dense at nv = 6)
  unroll2/4/8        lax.scan over time unrolled by 2, 4, 8
  select_solver      the Newton loop and the line search as a fixed number of masked iterations
                     (jnp.where instead of while_loop / lax.cond; same iterates), see below
  no_contact         the tip/wall pair removed: a lower bound of what the contact costs (not physics)
  flags_select       neutral_flags + select_solver
  fused              RolloutOptions(physics="fused"): mjx_hexa/sim/fused.py, the step written out
                     for this scene (no solver loop; float64 check against MJX in the tests)
  fused_unroll4/16   fused with the time scan unrolled by 4, 16
  fused_elementwise  fused, with mjx_hexa/sim/small.py's elementwise forms on every backend (the
                     GPU's; by default a CPU program gets the jnp forms)
  fused_jnp          fused, with small.py's jnp forms on every backend (the CPU's)
The time a step takes is the wall time of the scanned program divided by the steps; the baseline
(default) is measured in the same run.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import json
import os
import re
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import mjx_hexa as mh  # noqa: E402
from mjx_hexa.learning.runlog import device_info  # noqa: E402  (also bench_small_batch's)
from mjx_hexa.sim import fused, small  # noqa: E402
from mjx_hexa.sim.rollout import RolloutOptions  # noqa: E402
from mjx_hexa.sim.step_options import PHYSICS_NEUTRAL_FLAGS, StepOptions, with_step_options  # noqa: E402

control_law = mh.control_law


@dataclasses.dataclass(frozen=True)
class Variant:
    name: str
    step: StepOptions = StepOptions()
    unroll: int = 1
    select_solver: bool = False
    wall_contact: bool = True
    loop_in_command: bool = False  # the square path's searchsorted as a loop (main at 7470714)
    physics_preserving: str = "yes"  # "yes" (by construction), "check" (test it), "no"
    physics: str = "mjx"  # RolloutOptions.physics: "mjx" (mjx.step) or "fused" (sim/fused.py)
    forms: str | None = None  # small.forced_forms: None (per backend), "elementwise" or "jnp"


VARIANTS = {v.name: v for v in [
    Variant("old", loop_in_command=True),
    Variant("default"),
    Variant("neutral_flags", StepOptions(disable=PHYSICS_NEUTRAL_FLAGS)),
    Variant("no_warmstart", StepOptions(disable=("warmstart",)), physics_preserving="check"),
    Variant("ls1", StepOptions(ls_iterations=1), physics_preserving="check"),
    Variant("ls2", StepOptions(ls_iterations=2), physics_preserving="check"),
    Variant("jac_sparse", StepOptions(jacobian="sparse"), physics_preserving="check"),
    Variant("unroll2", unroll=2),
    Variant("unroll4", unroll=4),
    Variant("unroll8", unroll=8),
    Variant("select_solver", select_solver=True, physics_preserving="check"),
    Variant("no_contact", wall_contact=False, physics_preserving="no"),
    Variant("fused", physics="fused", physics_preserving="check"),
    Variant("fused_unroll4", physics="fused", unroll=4, physics_preserving="check"),
    Variant("fused_unroll16", physics="fused", unroll=16, physics_preserving="check"),
    Variant("fused_elementwise", physics="fused", forms="elementwise", physics_preserving="check"),
    Variant("fused_jnp", physics="fused", forms="jnp", physics_preserving="check"),
    Variant("flags_select", StepOptions(disable=PHYSICS_NEUTRAL_FLAGS), select_solver=True,
            physics_preserving="check"),
]}


# ---------------------------------------------------------------------------------------------
# The masked solver: MJX's Newton loop is a lax.while_loop (a data-dependent trip count) and each
# line-search iteration a lax.cond inside a scan. On a GPU both need the predicate on the host per
# iteration. Here both run their maximum count with every iteration's result kept only while the
# loop's own condition holds, which gives the same iterates as the loop; it costs the work of the
# iterations a converged loop would skip.

def _masked_while(max_iter):
    def while_loop(cond_fun, body_fun, init_val):
        def step(val, _):
            go = cond_fun(val)
            new = body_fun(val)
            return jax.tree_util.tree_map(lambda a, b: jnp.where(go, a, b), new, val), None
        return jax.lax.scan(step, init_val, None, length=max_iter, unroll=True)[0]
    return while_loop


def _masked_while_scan(cond_fun, body_fun, init_val, max_iter):
    # (MJX's own _while_loop_scan: scan of lax.cond; this one: unrolled scan of jnp.where)
    def step(carry, _):
        val, go = carry
        new = body_fun(val)
        new_go = cond_fun(new)
        val = jax.tree_util.tree_map(lambda a, b: jnp.where(go, a, b), new, val)
        return (val, go & new_go), None
    init_val = jax.tree_util.tree_map(jnp.asarray, init_val)
    return jax.lax.scan(step, (init_val, cond_fun(init_val)), None, length=max_iter,
                        unroll=True)[0][0]


class _LaxShim:
    def __init__(self, while_loop):
        self.while_loop = while_loop

    def __getattr__(self, name):
        return getattr(jax.lax, name)


class _JaxShim:
    def __init__(self, lax):
        self.lax = lax

    def __getattr__(self, name):
        return getattr(jax, name)


@contextlib.contextmanager
def masked_solver(iterations: int):
    """While tracing inside, MJX's solver uses the masked loops above (module attributes swapped
    back on exit). Benchmark-only: it patches mujoco.mjx._src.solver."""
    from mujoco.mjx._src import solver

    old_jax, old_scan = solver.jax, solver._while_loop_scan
    solver.jax = _JaxShim(_LaxShim(_masked_while(iterations)))
    solver._while_loop_scan = _masked_while_scan
    try:
        yield
    finally:
        solver.jax, solver._while_loop_scan = old_jax, old_scan


class _JnpShim:
    """jax.numpy with searchsorted's default method (a loop), as trajectories.py had it."""

    def searchsorted(self, a, v, side="left", sorter=None, *, method="scan"):
        return jnp.searchsorted(a, v, side=side, sorter=sorter, method="scan")

    def __getattr__(self, name):
        return getattr(jnp, name)


@contextlib.contextmanager
def loop_in_command():
    """While tracing inside, the square path searches its piece with a loop (the old program)."""
    module = sys.modules[mh.square_path.__module__]
    old = module.jnp
    module.jnp = _JnpShim()
    try:
        yield
    finally:
        module.jnp = old


def trace_context(variant: Variant, scene):
    """The context to trace `variant`'s program in (its solver and command patches)."""
    stack = contextlib.ExitStack()
    if variant.select_solver:
        stack.enter_context(masked_solver(scene.params.solver_iterations))
    if variant.loop_in_command:
        stack.enter_context(loop_in_command())
    if variant.forms is not None:
        stack.enter_context(small.forced_forms(variant.forms))
    return stack


# ---------------------------------------------------------------------------------------------

def scene_for(variant: Variant, params: mh.HexaParams = mh.HexaParams()):
    if not variant.wall_contact:
        params = dataclasses.replace(params, wall_contact=False)
    return with_step_options(mh.make_scene(params), variant.step)


def closed_loop_step(scene, kphys, d, k, task, spec, physics="mjx"):
    """One control step of the episode (decimation 1): command, impedance controller, allocation,
    then the physics step (motor lag, contact, constraint solver, Euler): mjx.step, or
    `fused.step` for physics="fused"."""
    p = scene.params
    t = (k * p.timestep_s).astype(scene.dtype)
    cmd_pos, cmd_vel, _, _ = mh.command(t, task, mh.DEFAULT_PATHS, p.wall_x_m, spec.settle_s,
                                        spec.ramp_s, spec.hold_s)
    thrust, _ = control_law(scene, kphys, d.qpos, d.qvel, cmd_pos, cmd_vel)
    if physics == "fused":
        return fused.step(fused.scene_model(scene), d.replace(ctrl=thrust), task.friction)
    return mjx.step(scene.model, d.replace(ctrl=thrust))


def scanned_rollout(scene, kphys, qpos0, task, spec, num_steps, unroll, physics="mjx"):
    """Final (qpos, qvel) of a batch: kphys leaves (B, 3), qpos0 (B, 7)."""
    def one(kp, q0):
        if physics == "fused":
            d0 = fused.initial_state(q0, scene.hover_thrust, scene.dtype)
        else:
            d0 = scene.data0.replace(qpos=q0, act=scene.hover_thrust, ctrl=scene.hover_thrust)

        def body(d, k):
            return closed_loop_step(scene, kp, d, k, task, spec, physics), None

        d, _ = jax.lax.scan(body, d0, jnp.arange(num_steps, dtype=jnp.int32), unroll=unroll)
        return d.qpos, d.qvel
    return jax.vmap(one)(kphys, qpos0)


_OPCODE = re.compile(r"(?<![\w.\-%])([a-z][a-z0-9\-]*)\(")
_TRIVIAL = {"parameter", "constant", "get-tuple-element", "tuple", "bitcast", "while", "conditional",
            "call", "after-all", "opt-barrier", "partition-id", "replica-id"}


def hlo_counts(text: str) -> dict:
    """Op counts of a compiled (post-optimisation) HLO module's text.

    Instructions inside fused computations are not kernels; those of every other computation (the
    entry, while bodies and conditions, branches) are. gpu_kernels_estimate = fusions + custom calls
    + the other non-trivial instructions outside fusions (on the CPU backend XLA fuses differently
    from the GPU one, so this is an estimate there)."""
    comps, cur = {}, None
    for line in text.splitlines():
        s = line.strip()
        if s.endswith("{") and "=" not in s.split("(")[0] and not s.startswith("ROOT"):
            name = s.split()[1] if s.startswith("ENTRY") else s.split()[0]
            cur = name.lstrip("%")
            comps[cur] = []
            continue
        if s == "}":
            cur = None
            continue
        if cur is not None and "=" in s:
            rhs = s.split("=", 1)[1]
            m = _OPCODE.search(rhs)
            if m:
                comps[cur].append((m.group(1), s))
    fused = set()
    for ops in comps.values():
        for op, s in ops:
            if op in ("fusion",) or "calls=" in s:
                for callee in re.findall(r"calls=%?([\w.\-]+)", s):
                    if op == "fusion":
                        fused.add(callee)
    counts: dict[str, int] = {}
    for name, ops in comps.items():
        if name in fused:
            continue
        for op, _ in ops:
            counts[op] = counts.get(op, 0) + 1
    total = sum(counts.values())
    nontrivial = sum(v for k, v in counts.items() if k not in _TRIVIAL)
    return dict(instructions_outside_fusions=total,
                fusions=counts.get("fusion", 0),
                custom_calls=counts.get("custom-call", 0),
                while_loops=counts.get("while", 0),
                conditionals=counts.get("conditional", 0),
                gpu_kernels_estimate=nontrivial,
                computations=len(comps), fused_computations=len(fused),
                top_ops=dict(sorted(counts.items(), key=lambda kv: -kv[1])[:12]))


def git_state() -> dict:
    """The commit measured, and whether tracked files differed from it."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        import subprocess

        head = subprocess.run(["git", "-C", root, "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", root, "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip() != ""
        return dict(commit=head or None, dirty=dirty)
    except Exception:  # noqa: BLE001
        return dict(commit=None, dirty=None)


def write_doc(path: str, doc: dict) -> None:
    """A benchmark's JSON record at `path` (its folder made if missing)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump(doc, f, indent=1)
    print("wrote", path)


def inputs(scene, batch, task, spec):
    rng = np.random.default_rng(batch)
    gains = np.clip(mh.DEFAULT_GAINS * rng.uniform(0.9, 1.1, (batch, 12)), 0.01, 50)
    kphys = mh.to_physical(jnp.asarray(gains, scene.dtype), scene.controller_mass_kg,
                           scene.controller_inertia_kgm2)
    p = scene.params
    start = np.array([p.wall_x_m, float(task.center_y_m + task.radius_m), float(task.center_z_m)])
    body0 = np.concatenate([start - [spec.standoff_m + p.tool_length_m, 0, 0], [1, 0, 0, 0]])
    qpos0 = jnp.asarray(np.tile(body0, (batch, 1)), scene.dtype)
    return kphys, qpos0


def compile_variant(variant: Variant, batch: int, num_steps: int, task, spec, device=None) -> dict:
    """Trace and compile the scanned rollout of `variant` at `batch` (on `device`, default: the
    default device); run it once (warm-up)."""
    scene = scene_for(variant)
    kphys, qpos0 = inputs(scene, batch, task, spec)
    if device is not None:
        scene, kphys, qpos0, task = jax.device_put((scene, kphys, qpos0, task), device)
    fn = jax.jit(functools.partial(scanned_rollout, num_steps=num_steps, unroll=variant.unroll,
                                   spec=spec, physics=variant.physics))
    t0 = time.perf_counter()
    with trace_context(variant, scene):
        lowered = fn.lower(scene, kphys, qpos0, task)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    args = (scene, jax.tree_util.tree_map(lambda k: k * 1.001, kphys), qpos0, task)
    out = compiled(*args)
    jax.block_until_ready(out)
    qpos = np.asarray(out[0])
    platform = (device or jax.devices()[0]).platform
    return dict(variant=variant.name, batch=batch, steps=num_steps, unroll=variant.unroll,
                platform=platform, trace_s=t1 - t0, compile_s=t2 - t1, hlo=hlo_counts(compiled.as_text()),
                finite=bool(np.all(np.isfinite(qpos))), final_tip_x_m=float(np.mean(qpos[:, 0])),
                _run=lambda: jax.block_until_ready(compiled(*args)))


def time_rows(rows: list[dict], repeats: int) -> None:
    """Run every compiled program once per round, `repeats` rounds, interleaved so that a burst of
    load on the shared host falls on all variants alike; keep each one's fastest run."""
    for r in rows:
        r["runs_s"] = []
    for _ in range(repeats):
        for r in rows:
            t0 = time.perf_counter()
            r["_run"]()
            r["runs_s"].append(time.perf_counter() - t0)
    for r in rows:
        del r["_run"]
        r["run_s"] = min(r["runs_s"])
        r["median_run_s"] = float(np.median(r["runs_s"]))
        r["per_step_us"] = 1e6 * r["run_s"] / r["steps"]
        r["median_per_step_us"] = 1e6 * r["median_run_s"] / r["steps"]
        r["steps_per_s"] = r["batch"] * r["steps"] / r["run_s"]


def check_gains() -> np.ndarray:
    """8 gain vectors (8, 12): 5 that finish the fast silver circle and 3 that fail there for
    different reasons (lost_contact, saturation, crash_or_flip at HexaParams defaults)."""
    d = mh.DEFAULT_GAINS
    rows = [d, mh.EXPERT_GAINS]
    for idx, val in (([0], 0.01), ([3, 4, 5], 0.05), ([6, 7, 8], 0.01), ([0, 9], (50, 0.5)),
                     ([1, 2, 10, 11], 50.0), ([3, 4, 5, 6, 7, 8], (50, 50, 50, .01, .01, .01))):
        g = d.copy()
        g[idx] = val
        rows.append(g)
    return np.stack(rows)


def check_task_spec():
    """The check's episode: fast circle on silver, reference phases, 2,250 control steps (4.5 s)."""
    return (mh.make_task("circle", "silver", preset="fast"),
            mh.EpisodeSpec(trace_s=1.0, partial_trace=True, record_every=1))


def episode_traces(variant: Variant, gains=None):
    """Metrics (with a tip trace at every control step) of the check episodes under `variant`
    (its step options and solver; unroll does not apply: the episode's own scan is used)."""
    task, spec = check_task_spec()
    gains = check_gains() if gains is None else gains
    scene = scene_for(variant)
    tasks = mh.broadcast_task(task, len(gains))
    fn = jax.jit(functools.partial(mh.batch_rollout, spec=spec,
                                   options=RolloutOptions(physics=variant.physics)))
    with trace_context(variant, scene):
        lowered = fn.lower(scene, jnp.asarray(gains, scene.dtype),
                           jax.tree_util.tree_map(jnp.asarray, tasks))
    m = lowered.compile()(scene, jnp.asarray(gains, scene.dtype),
                          jax.tree_util.tree_map(jnp.asarray, tasks))
    return jax.tree_util.tree_map(np.asarray, m)


def trajectory_difference(a, b, dt_ctrl: float) -> dict:
    """Largest tip distance (m) between two check runs, over each episode's steps before its first
    failure (both runs), and whether the failure reasons agree."""
    tip_a, tip_b = a.trace["tool_pos"], b.trace["tool_pos"]
    worst = 0.0
    for i in range(tip_a.shape[0]):
        ends = [f for f in (a.failure_time_s[i], b.failure_time_s[i]) if f > 0]
        n = tip_a.shape[1] if not ends else int(round(min(ends) / dt_ctrl))
        worst = max(worst, float(np.max(np.linalg.norm(tip_a[i, :n] - tip_b[i, :n], axis=-1))))
    return dict(max_tip_difference_m=worst,
                same_failure_reasons=bool(np.array_equal(a.failure_reason, b.failure_reason)),
                failure_reasons=a.failure_reason.tolist(),
                variant_failure_reasons=b.failure_reason.tolist())


def step_task_spec():
    """The profiled episode: the fast circle (r = 0.15 m, v = 0.3 m/s, glass) with the reference
    phases: the tip is pressed into the wall from step 500 (1 s) on and slides from step 1250."""
    task = jax.tree_util.tree_map(jnp.asarray, mh.make_task("circle", "glass", preset="fast"))
    task = dataclasses.replace(task, **{f: jnp.asarray(getattr(task, f), jnp.float32)
                                        for f in ("friction", "radius_m", "speed_mps", "depth_m",
                                                  "center_y_m", "center_z_m")})
    return task, mh.EpisodeSpec(trace_s=1.0, partial_trace=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--batches", default="1,512")
    ap.add_argument("--steps", default="2250,250",
                    help="scanned steps per batch size (one per --batches entry)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--check", action="store_true",
                    help="also compare each variant's check episodes with the default's")
    ap.add_argument("--out", default="docs/bench/profile_step_cpu.json")
    a = ap.parse_args(argv)
    names = [v for v in a.variants.split(",") if v]
    for n in names:
        if n not in VARIANTS:
            ap.error(f"--variants: unknown {n!r}; allowed: {sorted(VARIANTS)}")
    if "default" not in names:
        names = ["default"] + names  # the baseline is always measured in the same run
    batches = [int(b) for b in a.batches.split(",")]
    steps = [int(s) for s in a.steps.split(",")]
    if len(steps) != len(batches):
        ap.error("--steps: give one step count per --batches entry")
    task, spec = step_task_spec()
    git = git_state()  # at the start: the code that is measured
    params = mh.HexaParams()
    rows = []
    for b, n in zip(batches, steps):
        group = []
        for name in names:
            r = compile_variant(VARIANTS[name], b, n, task, spec)
            r["physics_preserving"] = VARIANTS[name].physics_preserving
            group.append(r)
            print(f"compiled {name:14s} B={b:5d} in {r['compile_s']:6.2f} s  fusions "
                  f"{r['hlo']['fusions']:4d} kernels~{r['hlo']['gpu_kernels_estimate']:4d} "
                  f"while {r['hlo']['while_loops']} cond {r['hlo']['conditionals']}", flush=True)
        time_rows(group, a.repeats)  # one batch size's programs at a time (memory)
        for r in group:
            print(f"{r['variant']:14s} B={b:5d} {r['per_step_us']:9.2f} us/step (median "
                  f"{r['median_per_step_us']:9.2f})", flush=True)
        rows += group
    checks = {}
    if a.check:
        ref = episode_traces(VARIANTS["default"])
        dt = params.timestep_s
        for name in names:
            v = VARIANTS[name]
            if name == "default" or v.unroll != 1 or not v.wall_contact or v.loop_in_command:
                continue  # unroll: the same ops in the same order; no_contact: not the physics
            checks[name] = trajectory_difference(ref, episode_traces(v), dt)
            print(f"check {name:14s} {checks[name]}", flush=True)
    base = {r["batch"]: r for r in rows if r["variant"] == "default"}
    for r in rows:
        r["speedup_vs_default"] = base[r["batch"]]["per_step_us"] / r["per_step_us"]
    doc = dict(
        what="one closed-loop MJX control step (command, impedance controller, allocation, "
             "mjx.step) scanned over time and vmapped over a batch; per-step time = run / steps",
        command="python " + " ".join([os.path.relpath(__file__)] + (argv if argv is not None else sys.argv[1:])),
        device=device_info(), git=git, xla_flags=os.environ.get("XLA_FLAGS", ""),
        persistent_cache=os.environ.get("JAX_COMPILATION_CACHE_DIR", ""),
        physics=dict(solver_iterations=params.solver_iterations,
                     solver_ls_iterations=params.solver_ls_iterations,
                     motor_dyntype=params.motor_dyntype, timestep_s=params.timestep_s),
        task="fast circle r=0.15 m v=0.3 m/s glass, reference phases (settle 1 s, ramp 1 s, hold 0.5 s)",
        variants={n: dict(step_options=dataclasses.asdict(VARIANTS[n].step), unroll=VARIANTS[n].unroll,
                          select_solver=VARIANTS[n].select_solver,
                          wall_contact=VARIANTS[n].wall_contact,
                          loop_in_command=VARIANTS[n].loop_in_command,
                          physics_preserving=VARIANTS[n].physics_preserving,
                          physics=VARIANTS[n].physics, forms=VARIANTS[n].forms) for n in names},
        rows=rows,
        check=dict(what="tip position over 2,250 control steps of the fast silver circle for 8 gain "
                        "vectors (check_gains), each variant against default, up to the first "
                        "failure of either; and the failure reasons", results=checks))
    write_doc(a.out, doc)


if __name__ == "__main__":
    main()
