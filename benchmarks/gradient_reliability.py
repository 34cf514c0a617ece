"""How far can the simulator's gradient be trusted? Exact gradients of the reward (forward mode through
the converged solver, reverse mode through the 1-iteration solver that reverse mode needs) against
central finite differences OF THE CONVERGED MODEL at several step sizes, and the smoothed antithetic
estimate, in free flight and in sliding contact. Writes JSON (and prints a table).

  python benchmarks/gradient_reliability.py --out results/gradients
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import mjx_hexa as mh  # noqa: E402


def cosine(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-300))


def rel_err(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.linalg.norm(a - b) / (np.linalg.norm(b) + 1e-300))


def free_path():
    def pos_vel(t, task, wall_x_m):
        v = task.speed_mps
        p = jnp.stack([wall_x_m - 0.5 + 0.0 * t, task.center_y_m + task.radius_m + v * t, task.center_z_m])
        return p, jnp.stack([0.0 * v, v, 0.0 * v])

    return mh.Path("free_line", pos_vel, lambda task: 0.5 + 0.0 * task.radius_m)


def study(name, scene, task, spec, options, gains, steps, sigmas, pairs, objective, reverse_scene=None):
    """FD and smoothed estimates on `scene` (the converged model); exact gradients in forward mode on
    it and, if given, in reverse mode on `reverse_scene` (the same model at one solver iteration)."""
    t0 = time.perf_counter()
    exact = {}
    value, exact["forward"] = jax.jit(lambda g: mh.reward_and_grad(
        scene, g, task, spec, options, objective=objective, mode="forward"))(gains)
    if reverse_scene is not None:
        value_rev, exact["reverse"] = jax.jit(lambda g: mh.reward_and_grad(
            reverse_scene, g, task, spec, options, objective=objective, mode="reverse"))(gains)
    exact = {k: np.asarray(v) for k, v in exact.items()}
    out = dict(case=name, objective=objective, value=float(value),
               exact={k: dict(grad=v.tolist(), finite=bool(np.all(np.isfinite(v)))) for k, v in exact.items()},
               fd=[], smoothed=[])
    if reverse_scene is not None:
        out["value_reverse_scene"] = float(value_rev)
    fd = jax.jit(lambda g, h: mh.finite_difference_gradient(scene, g, task, spec, h, options,
                                                            objective=objective))
    fds = {}
    for h in steps:
        d = np.asarray(fd(gains, h))
        fds[h] = d
        out["fd"].append(dict(step=h, grad=d.tolist(),
                              **{f"rel_err_{k}_vs_fd": rel_err(v, d) for k, v in exact.items()},
                              **{f"cosine_{k}_fd": cosine(v, d) for k, v in exact.items()}))
    # How much the finite differences themselves move between step sizes.
    out["fd_change_between_steps"] = [dict(h1=a, h2=b, rel_change=rel_err(fds[b], fds[a]))
                                      for a, b in zip(steps[:-1], steps[1:])]
    sm = jax.jit(lambda k, g, s: mh.smoothed_gradient(k, scene, g, task, spec, s, pairs, options,
                                                      objective=objective))
    for s in sigmas:
        g_s, se = sm(jax.random.PRNGKey(0), gains, s)
        g_s2, _ = sm(jax.random.PRNGKey(1), gains, s)
        out["smoothed"].append(dict(sigma=s, pairs=pairs, grad=np.asarray(g_s).tolist(),
                                    stderr=np.asarray(se).tolist(),
                                    rel_err_vs_forward=rel_err(g_s, exact["forward"]),
                                    cosine_vs_forward=cosine(g_s, exact["forward"]),
                                    rel_err_between_two_seeds=rel_err(g_s2, g_s),
                                    cosine_vs_fd_largest_step=cosine(g_s, fds[steps[0]])))
    out["wall_s"] = time.perf_counter() - t0
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="results/gradients")
    ap.add_argument("--pairs", type=int, default=32)
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    steps = [1e-1, 1e-2, 1e-3, 1e-4, 1e-6]
    sigmas = [0.1, 0.02]
    gains = jnp.asarray(mh.DEFAULT_GAINS)
    results = dict(device=str(jax.devices()[0]), dtype="float64", steps_relative=steps, cases=[])

    free_scene = mh.make_scene(mh.HexaParams(wall_contact=False), dtype=jnp.float64)
    task_free = jax.tree_util.tree_map(jnp.asarray, mh.make_task(0, "glass", depth_m=0.0, speed_mps=0.5,
                                                                 shapes=("free_line",)))
    spec_free = mh.EpisodeSpec(trace_s=0.5, settle_s=0.05, ramp_s=0.0, hold_s=0.0, standoff_m=0.0,
                               max_no_contact_s=100.0)
    results["cases"].append(study("free flight (no wall)", free_scene, task_free, spec_free,
                                  mh.RolloutOptions(paths=(free_path(),)), gains, steps, sigmas,
                                  args.pairs, "reward"))
    print(json.dumps({k: v for k, v in results["cases"][-1].items() if k in ("case", "fd_change_between_steps")}))

    scene = mh.make_scene(dtype=jnp.float64)
    task = jax.tree_util.tree_map(jnp.asarray, mh.make_task("circle", "silver", preset="fast"))
    spec = mh.EpisodeSpec(trace_s=1.0, settle_s=0.3, ramp_s=0.3, hold_s=0.2)
    results["cases"].append(study("sliding contact (fast circle, silver)", scene, task, spec,
                                  mh.RolloutOptions(), gains, steps, sigmas, args.pairs, "reward",
                                  reverse_scene=mh.reverse_mode_scene()))
    results["solver_iterations"] = scene.params.solver_iterations

    for c in results["cases"]:
        print(f"\n== {c['case']}: reward {c['value']:.4f}; exact gradients finite: "
              + ", ".join(f"{k} {v['finite']}" for k, v in c["exact"].items()))
        for f in c["fd"]:
            print(f"  FD step {f['step']:.0e}: " + "; ".join(
                f"{k}: rel. error {f[f'rel_err_{k}_vs_fd']:.3g}, cosine {f[f'cosine_{k}_fd']:.3f}"
                for k in c["exact"]))
        for f in c["fd_change_between_steps"]:
            print(f"  FD change {f['h1']:.0e} -> {f['h2']:.0e}: {f['rel_change']:.3g}")
        for s in c["smoothed"]:
            print(f"  smoothed sigma {s['sigma']}: cosine vs forward {s['cosine_vs_forward']:.3f}, "
                  f"seed-to-seed rel. change {s['rel_err_between_two_seeds']:.3g}, "
                  f"cosine vs FD(1e-1) {s['cosine_vs_fd_largest_step']:.3f}")
    with open(os.path.join(args.out, "gradient_reliability.json"), "w") as f:
        json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
