"""Failed episodes per run: the safe learner against plain 4-D BO (PI, local boxes, logistic: the
thesis's local+logistic) on one task, in lock-step, several seeds; CPU-sized by default.

    python benchmarks/safe_vs_plain.py --seeds 4 --budget 30 --out docs/bench/safe_vs_plain_fast_cpu.json

Methods (same BOConfig, same seeds and tasks; the safe ones propose only where the margin GP gives
P(safe) >= 1 - delta, seeded by the default gains): "4d:local+logistic" (plain), "safe:4d" (the
thesis's 4-D box in log coordinates), "safe:12d_stable" (all 12 gains, `sim.gains.STABLE_BOUNDS`, log
coordinates). Writes JSON: device, versions, settings, per method and seed the failures (initial
design / learning rounds), the best reward and its E_t, and the wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import mjx_hexa as mh
from gp_jax import bo, safe_search
from mjx_hexa.learning import GainObjective, Method, driver
from mjx_hexa.learning.runlog import device_info
from mjx_hexa.sim.gains import search_space

# learn_fast.toml's CPU-sized fit and acquisition search.
CPU_BO = dict(acquisition="pi", optimizer="local", conditioning="logistic", fit_restarts=4, fit_steps=60,
              fit_optimizer="adam", num_raw_samples=1024, num_restarts=8, num_steps=30,
              num_samples_per_box=256, num_restarts_per_box=2)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shape", default="circle")
    ap.add_argument("--surface", default="glass")
    ap.add_argument("--preset", default="fast", choices=("reference", "fast"))
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--budget", type=int, default=30)
    ap.add_argument("--n-init", type=int, default=6)
    ap.add_argument("--delta", type=float, default=0.05)
    ap.add_argument("--box-frac", type=float, default=0.2)
    ap.add_argument("--safety-lengthscale", type=float, default=safe_search.SafeSearchConfig.safety_lengthscale,
                    help="the margin GP's lengthscale (unit-cube units of the log gains)")
    ap.add_argument("--safety-hyperparameters", default="fixed", choices=safe_search.SAFETY_HYPERPARAMETERS)
    ap.add_argument("--safety-lengthscale-bounds", type=float, nargs=2, metavar=("LOW", "HIGH"),
                    default=safe_search.SafeSearchConfig.safety_lengthscale_bounds,
                    help="the box of the margin GP's ML-II fit (per-dimension lengthscales; with "
                         "--safety-hyperparameters fit)")
    ap.add_argument("--early", type=int, default=10,
                    help="also report the best E_t and the failures within the first EARLY episodes")
    ap.add_argument("--methods", default="4d:local+logistic,safe:4d,safe:12d_stable",
                    help="which of the lock-step methods to run (comma-separated)")
    ap.add_argument("--q12d", type=int, default=1,
                    help="also run safe:12d_stable with this many episodes per round at the same round "
                         "count (equal rounds, q free; a run of its own, since lock-step shares q)")
    ap.add_argument("--out", default="results/bench/safe_vs_plain.json")
    args = ap.parse_args(argv)
    task = mh.make_task(args.shape, args.surface, preset=args.preset)
    spec = mh.spec_for(task, phases=args.preset)
    safe = safe_search.SafeSearchConfig(delta=args.delta, box_frac=args.box_frac, coordinates="log",
                                        num_samples_per_box=128, num_steps=20,
                                        safety_lengthscale=args.safety_lengthscale,
                                        safety_hyperparameters=args.safety_hyperparameters,
                                        safety_lengthscale_bounds=tuple(args.safety_lengthscale_bounds))
    def make(name, kind, space, q=1):
        s = search_space(space)
        budget = args.n_init + q * (args.budget - args.n_init)  # the same rounds at any q
        config = bo.BOConfig(dims=s.dim, budget=budget, n_init=args.n_init, q=q, **CPU_BO)
        lo, hi = s.lower_upper()
        first = (tuple(np.clip(s.project(mh.DEFAULT_GAINS), lo, hi)),)
        return Method(name, config, GainObjective(s, spec), kind=kind, initial_points=first,
                      safe=safe if kind == "safe" else None)

    known = {"4d:local+logistic": ("bo", "4d"), "safe:4d": ("safe", "4d"), "safe:12d_stable": ("safe", "12d_stable")}
    names = [n for n in args.methods.split(",") if n]
    if not names or any(n not in known for n in names):
        ap.error(f"--methods: {args.methods!r}; allowed: a comma-separated subset of {list(known)}")
    methods = [make(n, *known[n]) for n in names]
    tasks = mh.broadcast_task(task, args.seeds)
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(args.seeds))
    t0 = time.perf_counter()
    result = driver.run(methods, mh.make_scene(), tasks, keys)
    runs = [(m, st, h, result) for m, st, h in zip(methods, result.states, result.history)]
    if args.q12d > 1:
        m = make(f"safe:12d_stable:q{args.q12d}", "safe", "12d_stable", args.q12d)
        batched = driver.run((m,), mh.make_scene(), tasks, keys)
        runs.append((m, batched.states[0], batched.history[0], batched))
    wall_s = time.perf_counter() - t0
    out = {}
    for m, state, hist, res in runs:
        failed = np.asarray(state.failed & state.mask)
        y = np.where(state.mask, state.y, -np.inf)
        best = np.argmax(y, axis=1)
        e_t = np.asarray(hist.aux["tracking_error_m"])
        reasons = np.asarray(hist.aux["failure_reason"])[failed]
        row = dict(kind=m.kind, space=m.objective.space.name, dims=m.config.dims, q=m.config.q,
                   episodes=m.config.budget, rounds=m.config.num_rounds + 1,
                   compile_s=res.compile_s, run_s=res.run_s,
                   failures_per_run=failed.sum(1).tolist(),
                   failures_initial_design=failed[:, : args.n_init].sum(1).tolist(),
                   failures_learning_rounds=failed[:, args.n_init:].sum(1).tolist(),
                   mean_failures_per_run=float(failed.sum(1).mean()),
                   failure_reasons={mh.FAILURE_NAMES[int(c)]: int(np.sum(reasons == c)) for c in np.unique(reasons)},
                   best_reward=[float(y[r, best[r]]) for r in range(args.seeds)],
                   best_tracking_error_m=[float(e_t[r, best[r]]) for r in range(args.seeds)],
                   default_tracking_error_m=float(e_t[0, 0]))
        b_early = np.argmax(y[:, : args.early], axis=1)
        row[f"best_tracking_error_m_within_{args.early}"] = [float(e_t[r, b_early[r]]) for r in range(args.seeds)]
        row[f"failures_within_{args.early}"] = failed[:, : args.early].sum(1).tolist()
        if m.config.q > 1:  # also at the others' episode budget: its first args.budget episodes
            b_eq = np.argmax(y[:, : args.budget], axis=1)
            row["best_tracking_error_m_at_equal_episodes"] = [float(e_t[r, b_eq[r]]) for r in range(args.seeds)]
            row["failures_per_run_at_equal_episodes"] = failed[:, : args.budget].sum(1).tolist()
        if m.kind == "safe":
            p = np.asarray(state.p_safe)[:, args.n_init:m.config.budget]
            row["proposals_below_1_minus_delta"] = int(np.sum(p < 1 - args.delta))
        out[m.name] = row
        print(f"{m.name:20s} failures/run {row['mean_failures_per_run']:.2f} {row['failures_per_run']} "
              f"(initial design {row['failures_initial_design']}), best reward "
              f"{np.mean(row['best_reward']):.3f}, best E_t {100 * np.mean(row['best_tracking_error_m']):.2f} cm, "
              f"within {args.early} episodes {100 * np.mean(row[f'best_tracking_error_m_within_{args.early}']):.2f} cm "
              f"(default {100 * row['default_tracking_error_m']:.2f} cm)")
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        cmd = " ".join(sys.argv[1:] if argv is None else argv)
        json.dump(dict(command=f"python benchmarks/safe_vs_plain.py {cmd}",
                       device=device_info(), mujoco=__import__("mujoco").__version__, python=platform.python_version(),
                       task=dict(shape=args.shape, surface=args.surface, preset=args.preset),
                       seeds=args.seeds, budget=args.budget, n_init=args.n_init, early=args.early, bo=CPU_BO,
                       safe={k: getattr(safe, k) for k in safe_search.settings()},
                       compile_s=result.compile_s, run_s=result.run_s, wall_s=wall_s, methods=out), f, indent=1)
    print(f"wrote {args.out} ({wall_s:.0f} s, compile {result.compile_s:.0f} s)")


if __name__ == "__main__":
    main()
