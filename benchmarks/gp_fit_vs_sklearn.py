"""gp_jax's hyperparameter fits against scikit-learn's L-BFGS-B with restarts, on the fixed problems of
`gp_jax.test_functions.REGRESSION_PROBLEMS` (n = 50, d = 5), the same model on both sides:

  python benchmarks/gp_fit_vs_sklearn.py --out docs/bench/gp_fit_vs_sklearn.json

Model: zero mean, y standardised, ARD RBF or Matern-5/2 times a variance, plus white noise; all
bounds 1e-5..1e5 (scikit-learn's defaults), gp_jax's noise floor as scikit-learn's alpha. Per problem
it records the optimum log marginal likelihood of scikit-learn (1 + 8 restarts), of gp_jax's L-BFGS
fit (8 restarts x <= 200 iterations, `fit_gp` defaults) and of gp_jax's Adam fit (8 x 200 steps, the
fit of earlier versions), scikit-learn's LML at gp_jax's hyperparameters (the model identity), the
hyperparameters and the wall times (jitted gp_jax after its compile). Needs scikit-learn.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import warnings
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)  # a gp_jax-only program: float64 throughout

import gp_jax as gj  # noqa: E402
from gp_jax import fit  # noqa: E402
from gp_jax import test_functions as tf  # noqa: E402

BOUNDS = (1e-5, 1e5)
RESTARTS = 8


def sklearn_fit(kernel, X, y):
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Matern, WhiteKernel

    d = X.shape[1]
    base = RBF(np.ones(d), BOUNDS) if kernel == "rbf" else Matern(np.ones(d), BOUNDS, nu=2.5)
    k = ConstantKernel(1.0, BOUNDS) * base + WhiteKernel(1e-2, BOUNDS)
    g = GaussianProcessRegressor(k, alpha=gj.NOISE_FLOOR, normalize_y=False, n_restarts_optimizer=RESTARTS,
                                 random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g.fit(X, y)
    return g


def hyper(p):
    return dict(lengthscale=np.asarray(p.kernel.lengthscale).tolist(), variance=float(p.kernel.variance),
                noise=float(p.noise))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/gp_fit_vs_sklearn.json"))
    args = ap.parse_args(argv)
    import sklearn

    fits = {}
    for kernel in ("rbf", "matern52"):
        for opt in ("lbfgs", "adam"):
            fits[kernel, opt] = jax.jit(lambda key, X, y, m, kernel=kernel, opt=opt: fit.fit_gp(
                key, X, y, m, kernel_kind=kernel, mean_kind="zero", optimizer=opt, num_restarts=RESTARTS,
                num_steps=200, noise_bounds=BOUNDS, return_info=True))
    rows = {}
    for name, spec in tf.REGRESSION_PROBLEMS.items():
        spec = dict(spec)
        kernel = spec.pop("kernel")
        X, y = tf.regression_problem(**spec)
        m = np.ones(len(y), bool)
        key = jax.random.PRNGKey(0)
        t0 = time.perf_counter()
        sk = sklearn_fit(kernel, X, y)
        row = dict(problem=dict(spec, kernel=kernel), sklearn=dict(
            lml=float(sk.log_marginal_likelihood_value_), kernel=str(sk.kernel_), wall_s=time.perf_counter() - t0))
        for opt in ("lbfgs", "adam"):
            f = fits[kernel, opt]
            jax.block_until_ready(f(key, X, y, m))  # compile (once per kernel) and first call
            t0 = time.perf_counter()
            p, info = jax.block_until_ready(f(key, X, y, m))
            wall = time.perf_counter() - t0
            theta = np.log(np.r_[float(p.kernel.variance), np.asarray(p.kernel.lengthscale),
                                 float(p.noise) - gj.NOISE_FLOOR])
            row[f"gp_jax_{opt}"] = dict(
                lml=float(gj.log_marginal_likelihood(p, X, y, m)), sklearn_lml_at_these=float(sk.log_marginal_likelihood(theta)),
                num_iterations=int(info.num_iterations), converged=bool(info.converged), ok=bool(info.ok),
                wall_s=wall, **hyper(p))
        row["lbfgs_minus_sklearn"] = row["gp_jax_lbfgs"]["lml"] - row["sklearn"]["lml"]
        row["adam_minus_sklearn"] = row["gp_jax_adam"]["lml"] - row["sklearn"]["lml"]
        rows[name] = row
        print(f"{name:34s} sklearn {row['sklearn']['lml']:9.4f}  gp_jax L-BFGS {row['gp_jax_lbfgs']['lml']:9.4f} "
              f"({row['lbfgs_minus_sklearn']:+.1e})  Adam {row['gp_jax_adam']['lml']:9.4f} "
              f"({row['adam_minus_sklearn']:+.2f})", flush=True)
    import importlib.metadata as md

    out = dict(
        script="benchmarks/gp_fit_vs_sklearn.py", restarts=RESTARTS, bounds=BOUNDS,
        versions=dict(python=platform.python_version(), jax=jax.__version__, scikit_learn=sklearn.__version__,
                      optax=md.version("optax")),
        machine=dict(device=str(jax.devices()[0]), hostname=platform.node()),
        problems=rows,
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
