"""Time of gp_jax's vmapped LML fit (8 restarts x 100 Adam steps) at n = 200, d = 12 after compiling.

  python benchmarks/bench_gp_fit.py
"""

import time

import jax
import jax.numpy as jnp

import gp_jax  # noqa: F401  (x64)
from gp_jax import fit


def main():
    n, d = 200, 12
    X = jax.random.uniform(jax.random.PRNGKey(0), (n, d), jnp.float64)
    y = jnp.sin(X.sum(1) * 3.0)
    mask = jnp.ones(n, bool)
    f = jax.jit(lambda k: fit.fit_gp(k, X, y, mask, kernel_kind="matern52", num_restarts=8, num_steps=100))
    t0 = time.perf_counter()
    jax.block_until_ready(f(jax.random.PRNGKey(1)))
    print(f"compile + first fit: {time.perf_counter() - t0:.2f} s")
    times = []
    for i in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(f(jax.random.PRNGKey(2 + i)))
        times.append(time.perf_counter() - t0)
    print(f"fit n={n} d={d} 8 restarts x 100 steps on {jax.devices()[0]}: {sorted(times)} s")


if __name__ == "__main__":
    main()
