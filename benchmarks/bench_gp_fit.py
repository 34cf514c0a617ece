"""Where a gp_jax BO round's time goes at n = 200, d = 12 (after compiling), on jax.devices()[0]:

  python benchmarks/bench_gp_fit.py

- one LML value, and one value-and-gradient (the unit of every fit step);
- the cold vmapped fit, 8 restarts x 100 Adam steps (BOConfig's default), and 8 restarts x at most
  100 iterations of the bounded L-BFGS fit (`optimizer="lbfgs"`);
- one warm-started restart x 30 Adam steps with the log-normal prior (bench_bo.py's setting), and
  the same with L-BFGS (at most 30 iterations; the number it ran is printed), each from its own
  cold fit;
- the acquisition optimisation alone (bench_bo.py's settings with 0 fit steps: `propose` then
  does no fit work beyond evaluating its start).
Each figure is the best of 5 calls (3 for the cold fit), in seconds.
"""

import dataclasses
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).parent))
import bench_bo as bb  # noqa: E402

from gp_jax import bo, fit  # noqa: E402
from gp_jax import gp as gpm  # noqa: E402


def best_of(f, *args, repeats=5):
    jax.block_until_ready(f(*args))  # compile + first call
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        times.append(time.perf_counter() - t0)
    return min(times)


def main():
    n, d = 200, 12
    X = jax.random.uniform(jax.random.PRNGKey(0), (n, d), jnp.float64)
    y = jnp.sin(X.sum(1) * 3.0)
    y = (y - y.mean()) / y.std()
    mask = jnp.ones(n, bool)
    p0 = fit.default_init(d, "matern52")
    lml = jax.jit(lambda p: gpm.log_marginal_likelihood(p, X, y, mask))
    print(f"device {jax.devices()[0]}, n={n}, d={d}")
    print(f"LML value:            {best_of(lml, p0) * 1e3:.2f} ms")
    print(f"LML value + gradient: {best_of(jax.jit(jax.value_and_grad(lml)), p0) * 1e3:.2f} ms")
    s = bb.GPJAX_SETTINGS
    for opt in ("adam", "lbfgs"):
        cold = jax.jit(lambda k, opt=opt: fit.fit_gp(k, X, y, mask, kernel_kind="matern52", num_restarts=8,
                                                     num_steps=100, optimizer=opt))
        print(f"cold fit, 8 restarts x 100 {opt} steps: {best_of(cold, jax.random.PRNGKey(1), repeats=3):.3f} s")
        warm = jax.jit(lambda k, p, opt=opt: fit.fit_gp(
            k, X, y, mask, kernel_kind="matern52", num_restarts=s["fit_restarts"], num_steps=s["fit_steps"],
            prior=s["lengthscale_prior"], prior_params=s["prior_params"], init_params=p, optimizer=opt,
            return_info=True))
        p_fit = cold(jax.random.PRNGKey(1))
        iters = int(warm(jax.random.PRNGKey(2), p_fit)[1].num_iterations)
        print(f"warm fit, {s['fit_restarts']} x {s['fit_steps']} {opt} steps from the cold fit ({iters} run): "
              f"{best_of(warm, jax.random.PRNGKey(2), p_fit):.3f} s")
    Xd, yd = bb.timing_data(d, n)
    cfg = dataclasses.replace(bb.gpjax_config(d, n, 1), fit_steps=0)
    state = bb.gpjax_state(cfg, Xd, yd, jax.random.PRNGKey(0))
    acq = jax.jit(lambda st, k: bo.propose(cfg, st, k)[0])
    print(f"acquisition optimisation alone (propose with 0 fit steps): "
          f"{best_of(acq, state, jax.random.PRNGKey(3)):.3f} s")


if __name__ == "__main__":
    main()
