"""Rollout throughput: MJX batch sweep against C MuJoCo closed loop (threads) and open loop
(`mujoco.rollout`), measured in the same run on the same host. Writes JSON and a PNG.

  python benchmarks/bench_rollout.py                      # CPU-sized defaults
  python benchmarks/bench_rollout.py --batches 1,1024,8192,32768,65536 --full-batch 32768  # GPU

Steps/s counts physics steps (500 Hz) of whole closed-loop episodes: controller, allocation, motor
lag and the tip/wall contact, at the solver settings the studies use (HexaParams defaults).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

import mjx_hexa as mh
from mjx_hexa.learning.runlog import device_info
from mjx_hexa.sim.evaluation import _compiled_evaluate
from mjx_hexa.sim.scene import control_law


def _now():
    return time.perf_counter()


def peak_memory_bytes():
    try:
        stats = jax.devices()[0].memory_stats() or {}
        return stats.get("peak_bytes_in_use")
    except Exception:  # noqa: BLE001
        return None


def bench_mjx(scene, batch, trace_s, chunk_size, repeats=2):
    """Compile time and run time of `batch` reference-circle episodes with a trace of trace_s."""
    task = mh.make_task("circle", "glass")
    spec = mh.EpisodeSpec(trace_s=trace_s, partial_trace=True)  # a fixed window: throughput
    n_steps = spec.num_control_steps(scene.params.timestep_s)
    rng = np.random.default_rng(batch)
    gains = np.clip(mh.DEFAULT_GAINS * rng.uniform(0.8, 1.2, (batch, mh.NUM_GAINS)), *mh.GAIN_BOUNDS)
    tasks = mh.broadcast_task(task, batch)
    tasks = jax.tree_util.tree_map(np.asarray, tasks)
    fn, _ = _compiled_evaluate(spec, mh.RolloutOptions(), chunk_size, jax.device_count())
    t0 = _now()
    m = mh.evaluate(scene, gains, tasks, spec, chunk_size=chunk_size)
    jax.block_until_ready(m.reward)
    first = _now() - t0
    programs = fn._cache_size()
    runs = []
    for r in range(repeats):
        g2 = np.clip(gains * (1.0 + 0.01 * (r + 1)), *mh.GAIN_BOUNDS)
        t0 = _now()
        m = mh.evaluate(scene, g2, tasks, spec, chunk_size=chunk_size)
        jax.block_until_ready(m.reward)
        runs.append(_now() - t0)
    run = min(runs)
    peak = peak_memory_bytes()
    return dict(batch=batch, steps_per_episode=n_steps, chunk_size=chunk_size,
                compile_plus_first_run_s=first, compile_s=max(first - run, 0.0), run_s=run,
                steps_per_s=batch * n_steps / run, episodes_per_s=batch / run,
                recompiles_on_new_gains=fn._cache_size() - programs, failed_fraction=float(np.mean(np.asarray(m.failed))),
                peak_device_bytes=peak, peak_bytes_per_episode=(peak / batch) if peak else None)


def _state_slices(model):
    """Offsets of qpos, qvel, act in mjSTATE_FULLPHYSICS (checked against mj_getState)."""
    data = mujoco.MjData(model)
    data.qpos[:] = np.arange(model.nq) + 100.0
    data.qvel[:] = np.arange(model.nv) + 200.0
    data.act[:] = np.arange(model.na) + 300.0
    size = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    state = np.empty(size)
    mujoco.mj_getState(model, data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    q0 = int(np.where(state == 100.0)[0][0])
    v0 = int(np.where(state == 200.0)[0][0])
    a0 = int(np.where(state == 300.0)[0][0])
    return slice(q0, q0 + model.nq), slice(v0, v0 + model.nv), slice(a0, a0 + model.na), size


def initial_states(model, scene, batch):
    """C MuJoCo start states equal to the MJX episode's start (tip 1 cm off the start point)."""
    qs, vs, as_, size = _state_slices(model)
    p = scene.params
    state = np.zeros((batch, size))
    start = np.array([p.wall_x_m, 0.0 + 1.0, 2.0])
    state[:, qs] = np.concatenate([start - [0.01 + p.tool_length_m, 0, 0], [1, 0, 0, 0]])
    state[:, as_] = np.asarray(scene.hover_thrust)
    return state, qs, vs


def bench_c_closed_loop(scene, batch, n_steps, nthread):
    """C MuJoCo, B episodes stepped by `mujoco.rollout` threads one step at a time, with the same
    controller vectorised over the batch (jitted JAX on the CPU) between steps."""
    model = mh.build_model(scene.params)
    cpu = jax.devices("cpu")[0]
    scene_cpu = jax.device_put(mh.make_scene(scene.params), cpu)
    gains = np.tile(mh.DEFAULT_GAINS, (batch, 1))
    kphys = mh.to_physical(jnp.asarray(gains, jnp.float32), scene.params.total_mass_kg,
                           scene.params.airframe_inertia_kgm2)
    task = jax.tree_util.tree_map(jnp.asarray, mh.make_task("circle", "glass"))
    spec = mh.EpisodeSpec(trace_s=1.0)

    @jax.jit
    def controller(qpos, qvel, t, kphys):
        def one(q, v, k):
            cmd_pos, cmd_vel, _, _ = mh.command(t, task, mh.DEFAULT_PATHS, scene.params.wall_x_m,
                                                spec.settle_s, spec.ramp_s, spec.hold_s)
            return control_law(scene_cpu, k, q, v, cmd_pos.astype(q.dtype), cmd_vel.astype(q.dtype))[0]
        return jax.vmap(one)(qpos, qvel, kphys)

    state, qs, vs = initial_states(model, scene, batch)
    datas = [mujoco.MjData(model) for _ in range(nthread)]
    with jax.default_device(cpu):
        kphys = jax.device_put(kphys, cpu)
        controller(jnp.asarray(state[:, qs], jnp.float32), jnp.asarray(state[:, vs], jnp.float32),
                   jnp.float32(0.0), kphys).block_until_ready()
        models = [model] * batch
        out = np.empty((batch, 1, state.shape[1]))
        sens = np.empty((batch, 1, 0))
        chunk = max(1, batch // (nthread * 10))
        with mj_rollout.Rollout(nthread=nthread) as pool:
            t0 = _now()
            for k in range(n_steps):
                u = np.asarray(controller(jnp.asarray(state[:, qs], jnp.float32),
                                          jnp.asarray(state[:, vs], jnp.float32),
                                          jnp.float32(k * scene.params.timestep_s), kphys), np.float64)
                pool.rollout(models, datas, np.ascontiguousarray(state), np.ascontiguousarray(u[:, None, :]),
                             nstep=1, skip_checks=True, control_spec=mujoco.mjtState.mjSTATE_CTRL.value,
                             state=out, sensordata=sens, chunk_size=chunk)
                state = out[:, -1, :]
            elapsed = _now() - t0
    return dict(batch=batch, steps=n_steps, nthread=nthread, run_s=elapsed,
                steps_per_s=batch * n_steps / elapsed)


def bench_c_open_loop(scene, batch, n_steps, nthread):
    """C MuJoCo stepping the same model with fixed (hover) controls through `mujoco.rollout`."""
    model = mh.build_model(scene.params)
    state, _, _ = initial_states(model, scene, batch)
    control = np.broadcast_to(np.asarray(scene.hover_thrust, np.float64), (batch, n_steps, model.nu)).copy()
    datas = [mujoco.MjData(model) for _ in range(nthread)]
    with mj_rollout.Rollout(nthread=nthread) as pool:
        pool.rollout(model, datas, state, control[:, :10])
        t0 = _now()
        pool.rollout(model, datas, state, control)
        elapsed = _now() - t0
    return dict(batch=batch, steps=n_steps, nthread=nthread, run_s=elapsed,
                steps_per_s=batch * n_steps / elapsed)


def plot(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    sweep = results["mjx_sweep"]
    ax.loglog([r["batch"] for r in sweep], [r["steps_per_s"] for r in sweep], "o-",
              label=f"MJX ({results['device']['device_kind']})")
    for key, style, label in (("c_closed_loop", "s--", "C MuJoCo closed loop"),
                              ("c_open_loop", "^:", "C MuJoCo open loop (mujoco.rollout)")):
        r = results.get(key)
        if r:
            ax.axhline(r["steps_per_s"], ls=style[1:], color="gray" if "closed" in key else "k",
                       label=f"{label}, {r['nthread']} threads")
    ax.set_xlabel("batch size B (episodes)")
    ax.set_ylabel("physics steps per second")
    ax.set_title("Closed-loop hexarotor sliding episodes, reference circle")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    on_gpu = jax.default_backend() != "cpu"
    ap.add_argument("--batches", default="1,1024,4096,8192,16384,32768,65536" if on_gpu else "1,16,64,256")
    ap.add_argument("--trace-s", type=float, default=2.0, help="trace length of the sweep episodes")
    ap.add_argument("--chunk-size", type=int, default=65536 if on_gpu else 8192)
    ap.add_argument("--full-batch", type=int, default=32768 if on_gpu else 16,
                    help="batch of full reference circles (31.4 s trace) to time; 0 skips")
    ap.add_argument("--c-batch", type=int, default=1024 if on_gpu else 64)
    ap.add_argument("--c-steps", type=int, default=500)
    ap.add_argument("--nthread", type=int, default=os.cpu_count())
    ap.add_argument("--solver-iterations", type=int, default=mh.HexaParams().solver_iterations,
                    help="Newton iterations (default: the studies' converged setting; 1 = the old one)")
    ap.add_argument("--motor-dyntype", default=mh.HexaParams().motor_dyntype,
                    choices=("filterexact", "filter"))
    ap.add_argument("--skip-c", action="store_true", help="skip the C MuJoCo baselines")
    ap.add_argument("--out", default="results/bench")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    scene = mh.make_scene(mh.HexaParams(solver_iterations=args.solver_iterations,
                                        motor_dyntype=args.motor_dyntype))
    results = dict(device=device_info(), solver=dict(iterations=scene.params.solver_iterations,
                                                     ls_iterations=scene.params.solver_ls_iterations),
                   task="reference circle r=1 m v=0.2 m/s glass, 500 Hz", mjx_sweep=[])
    for b in [int(x) for x in args.batches.split(",")]:
        r = bench_mjx(scene, b, args.trace_s, args.chunk_size)
        results["mjx_sweep"].append(r)
        print(json.dumps(r), flush=True)
    if args.full_batch:
        full = bench_mjx(scene, args.full_batch, 2 * np.pi * 1.0 / 0.2, args.chunk_size, repeats=1)
        results["mjx_full_reference"] = full
        print("full", json.dumps(full), flush=True)
    best = max(r["steps_per_s"] for r in results["mjx_sweep"])
    results["ratios"] = dict(best_mjx_steps_per_s=best)
    if not args.skip_c:
        results["c_closed_loop"] = bench_c_closed_loop(scene, args.c_batch, args.c_steps, args.nthread)
        print("c closed", json.dumps(results["c_closed_loop"]), flush=True)
        results["c_open_loop"] = bench_c_open_loop(scene, args.c_batch, 4 * args.c_steps, args.nthread)
        print("c open", json.dumps(results["c_open_loop"]), flush=True)
        results["ratios"].update(vs_c_closed_loop=best / results["c_closed_loop"]["steps_per_s"],
                                 vs_c_open_loop=best / results["c_open_loop"]["steps_per_s"])
    print("ratios", json.dumps(results["ratios"]), flush=True)
    results["solver"]["motor_dyntype"] = args.motor_dyntype
    tag = f"{results['device']['platform']}_it{args.solver_iterations}"
    with open(os.path.join(args.out, f"bench_rollout_{tag}.json"), "w") as f:
        json.dump(results, f, indent=1)
    plot(results, os.path.join(args.out, f"bench_rollout_{tag}.png"))


if __name__ == "__main__":
    main()
