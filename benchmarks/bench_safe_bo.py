"""Safe BO against plain BO on the synthetic safe problems: unsafe evaluations and final regret.

    python benchmarks/bench_safe_bo.py --seeds 5 --out docs/bench/safe_bo.json

Every run starts from the problem's known safe seed point (n_init = 1) with the same budget, seed
and reward-GP settings; plain BO is `bo.run_bo` with failures flagged (they score failure_value),
safe BO is `safe_search.run_safe_bo`. Regret = best safe value - best reward among the run's safe
evaluations. Writes JSON with the full settings, per-seed numbers, means, times and versions.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)  # a gp_jax-only program: float64 throughout

from gp_jax import bo, safe_search  # noqa: E402
from gp_jax import safe_test_functions as stf  # noqa: E402

PROBLEMS = {"disk2": (stf.safe_disk_bowl, 20), "ellipsoid6": (stf.safe_ellipsoid_linear, 40)}


def reward_config(dims: int, budget: int, optimizer: str, q: int = 1) -> bo.BOConfig:
    """The reward-GP settings every method shares (only the acquisition search differs)."""
    return bo.BOConfig(dims=dims, budget=budget, n_init=1, q=q, acquisition="logei", acq_param=0.0,
                       optimizer=optimizer, fit_optimizer="lbfgs", fit_restarts=2, fit_steps=30,
                       box_frac=0.2, num_samples_per_box=256, num_restarts_per_box=2, num_steps=30,
                       num_raw_samples=1024, num_restarts=8)


def run_method(method: str, problem, budget: int, keys, safe: safe_search.SafeSearchConfig):
    seed = jnp.asarray(problem.safe_seed)[None]
    if method.startswith("safe"):
        q = int(method[len("safe_q"):]) if method.startswith("safe_q") else 1
        cfg = reward_config(problem.dims, budget, "local", q)
        if method == "safe_fitted":  # ML-II safety hyperparameters instead of fixed ones
            safe = dataclasses.replace(safe, safety_hyperparameters="fit")

        def fn(k):
            state, _, steps = safe_search.run_safe_bo(cfg, safe, problem, problem.bounds, k, seed)
            return state, jnp.sum(~steps.feasible)
    else:
        cfg = reward_config(problem.dims, budget, method.split("_")[1])

        def fn(k):
            return bo.run_bo(cfg, problem.with_failures(), problem.bounds, k, seed), jnp.zeros((), jnp.int32)
    t0 = time.perf_counter()
    states, fallbacks = jax.block_until_ready(jax.jit(jax.vmap(fn))(keys))
    seconds = time.perf_counter() - t0
    unsafe = np.asarray(jax.vmap(bo.num_failures)(states))
    best = np.asarray(jax.vmap(safe_search.best_safe)(states)[1])
    regret = problem.optimum_value - best
    is_safe = method.startswith("safe")
    return dict(method=method, config=dataclasses.asdict(cfg), safe_config=dataclasses.asdict(safe) if is_safe else None,
                seconds_incl_compile=seconds, unsafe_evaluations=unsafe.tolist(), regret=regret.tolist(),
                fallback_steps=np.asarray(fallbacks).tolist() if is_safe else None,
                mean_unsafe=float(unsafe.mean()), max_unsafe=int(unsafe.max()),
                mean_regret=float(regret.mean()), max_regret=float(regret.max()))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--problems", default="disk2,ellipsoid6")
    ap.add_argument("--methods", default="safe,safe_fitted,safe_q4,plain_local,plain_global",
                    help="safe: fixed safety hyperparameters; safe_fitted: ML-II safety fit; safe_q<N>: "
                         "batches of N (Kriging believer), same budget; plain_*: bo.run_bo")
    ap.add_argument("--delta", type=float, default=0.05)
    ap.add_argument("--out", default="results/bench/safe_bo.json")
    args = ap.parse_args(argv)
    safe = safe_search.SafeSearchConfig(delta=args.delta)
    keys = jax.random.split(jax.random.PRNGKey(0), args.seeds)
    results = []
    for name in args.problems.split(","):
        make, budget = PROBLEMS[name]
        problem = make()
        for method in args.methods.split(","):
            r = dict(problem=problem.name, dims=problem.dims, budget=budget, optimum_value=problem.optimum_value,
                     safe_volume_fraction=problem.safe_volume_fraction, **run_method(method, problem, budget, keys, safe))
            results.append(r)
            print(f"{problem.name:24s} {method:13s} unsafe {r['mean_unsafe']:5.2f} (max {r['max_unsafe']:2d})  "
                  f"regret {r['mean_regret']:.4f} (max {r['max_regret']:.4f})  {r['seconds_incl_compile']:.0f} s",
                  flush=True)
    out = dict(
        description="safe BO (gp_jax.safe_search) vs plain BO (gp_jax.bo.run_bo), same budget, seeds, reward GP",
        command="python benchmarks/bench_safe_bo.py " + " ".join(argv if argv is not None else os.sys.argv[1:]),
        seeds=args.seeds, results=results,
        device=str(jax.devices()[0]), cpu_count=os.cpu_count(), jax_version=jax.__version__,
        python=platform.python_version(), load_average=os.getloadavg(),
    )
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
