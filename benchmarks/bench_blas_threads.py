"""What scipy's BLAS thread pool costs gp_jax on the CPU: the same compiled calls with the BLAS on
its default threads and on one (`gp_jax.linalg.limit_blas_threads`, which `gp_jax.float64()`
enters), in one process, so both columns see the same machine load:

  python benchmarks/bench_blas_threads.py [--out results/bench/blas_threads.json] [--bo]

- `linalg.lower_triangular_inverse` (one LAPACK triangular solve) at n = 16 ... 64;
- one LML value and gradient at n = 50, d = 2, 20 at once (5 BO runs x 4 fit restarts: the
  Branin test's fit, `tests/gp_jax/test_gpjax_bo.py`);
- with --bo, that test's whole `run_bo` (5 seeds vmapped, 50 evaluations), compiled once, run once
  per setting (minutes with the default threads on a busy 2-core CPU), its X and y compared.
Each figure: the median of `repeats` calls, in ms, wall and process CPU time; the load average
before and after is recorded. The results of both settings are compared bit for bit.
"""

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import gp_jax
from gp_jax import fit, linalg
from gp_jax import gp as gpm
from mjx_hexa.learning.runlog import device_info


def median_ms(f, *args, repeats):
    out = jax.block_until_ready(f(*args))
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(f(*args))
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return dict(wall_ms=1e3 * statistics.median(wall), cpu_ms=1e3 * statistics.median(cpu)), out


def both(f, *args, repeats):
    """{threads setting: timings} and whether the outputs agree to the bit."""
    rows, outs = {}, []
    for name, threads in (("default_threads", None), ("one_thread", 1)):
        with linalg.limit_blas_threads(threads):
            rows[name], out = median_ms(f, *args, repeats=repeats)
        outs.append(jax.tree_util.tree_map(np.asarray, out))
    same = all(np.array_equal(a, b) for a, b in zip(*(jax.tree_util.tree_leaves(o) for o in outs)))
    return dict(rows, bit_identical=same)


def branin_bo():
    """Seconds of the Branin test's 5 vmapped BO runs per BLAS setting, and whether X, y agree."""
    from gp_jax import bo

    f = gp_jax.branin()
    cfg = bo.BOConfig(dims=f.dims, budget=50, n_init=10, acquisition="logei", acq_param=0.0,
                      fit_restarts=4, fit_steps=50, num_raw_samples=1024, num_restarts=6, num_steps=25)
    keys = jax.random.split(jax.random.PRNGKey(42), 5)
    run = jax.jit(jax.vmap(lambda k: bo.run_bo(cfg, f, f.bounds, k))).lower(keys).compile()
    out, runs = {}, []
    for name, threads in (("one_thread", 1), ("default_threads", None)):
        with linalg.limit_blas_threads(threads):
            t0 = time.perf_counter()
            S = jax.block_until_ready(run(keys))
            out[name] = time.perf_counter() - t0
        runs.append((np.asarray(S.X), np.asarray(S.y)))
    out["bit_identical"] = all(np.array_equal(a, b) for a, b in zip(*runs))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="results/bench/blas_threads.json")
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--bo", action="store_true", help="also time the Branin BO test's run_bo")
    args = ap.parse_args()
    result = dict(device=device_info(), numpy=np.__version__, load_before=os.getloadavg(),
                  triangular_inverse={}, repeats=args.repeats)
    with gp_jax.float64(blas_threads=None):
        inv = jax.jit(linalg.lower_triangular_inverse)
        for n in (16, 30, 32, 40, 50, 64):
            L = jnp.linalg.cholesky(jnp.eye(n) * 2.0 + 0.1)
            result["triangular_inverse"][n] = both(inv, L, repeats=args.repeats)
        n, d, batch = 50, 2, 20
        X = jax.random.uniform(jax.random.PRNGKey(0), (n, d), jnp.float64)
        y = jnp.sin(5.0 * X[:, 0]) + X[:, 1]
        mask = jnp.arange(n) < 40
        p = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (batch,) + jnp.shape(a)),
                                   fit.default_init(d, "matern52"))
        vg = jax.jit(jax.vmap(jax.value_and_grad(lambda q: gpm.log_marginal_likelihood(q, X, y, mask))))
        result["lml_value_and_grad_n50_batch20"] = both(vg, p, repeats=args.repeats)
        if args.bo:
            result["branin_run_bo_5_seeds_s"] = branin_bo()
    result["load_after"] = os.getloadavg()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
