"""How gp_jax's GP-fit settings change final regret (Branin, Hartmann-6; 20 seeds x 50 evaluations).

  python benchmarks/bench_bo_settings.py [setting ...]     # default: every setting below

The run that chose bench_bo.py's GPJAX_SETTINGS (seeds 0-19; bench_bo.py's efficiency part then
uses seeds 20-39). Everything else is bench_bo.GPJAX_SETTINGS; each line prints the final simple
regret (mean, standard error, median over seeds) and the wall time of the one vmapped call
(compile included). Writes results/bench_bo/settings.json.
"""

import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import bench_bo as bb  # noqa: E402

from gp_jax import bo  # noqa: E402

SETTINGS = {
    "cold8x100": dict(fit_restarts=8, fit_steps=100, fit_warm_start=False, lengthscale_prior="none"),
    "warm1x50": dict(fit_restarts=1, fit_steps=50, fit_warm_start=True, lengthscale_prior="none"),
    "warm2x30": dict(fit_restarts=2, fit_steps=30, fit_warm_start=True, lengthscale_prior="none"),
    "warm1x50_ln": dict(fit_restarts=1, fit_steps=50, fit_warm_start=True, lengthscale_prior="lognormal",
                        prior_params=(-1.0, 1.0)),
    "warm1x30_ln": dict(fit_restarts=1, fit_steps=30, fit_warm_start=True, lengthscale_prior="lognormal",
                        prior_params=(-1.0, 1.0)),
}


def main():
    which = sys.argv[1:] or list(SETTINGS)
    out = {}
    for fname in ["branin", "hartmann6"]:
        f = bb.problems()[fname]
        keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(20))
        for name in which:
            cfg = bo.BOConfig(dims=f.dims, budget=50, n_init=10, q=1, **dict(bb.GPJAX_SETTINGS, **SETTINGS[name]))
            t = time.time()
            S = jax.jit(jax.vmap(lambda k, cfg=cfg, f=f: bo.run_bo(cfg, f, f.bounds, k)))(keys)
            r = f.optimum_value - np.asarray(jax.vmap(bo.best_so_far)(S))[:, -1]
            wall = time.time() - t
            out[f"{fname}/{name}"] = dict(mean=float(r.mean()), se=float(r.std(ddof=1) / np.sqrt(20)),
                                          median=float(np.median(r)), wall_s=wall, settings=SETTINGS[name])
            print(fname, name, f"mean {r.mean():.4f} se {r.std(ddof=1) / np.sqrt(20):.4f} "
                  f"median {np.median(r):.4f}  {wall:.0f}s", flush=True)
    Path("results/bench_bo").mkdir(parents=True, exist_ok=True)
    Path("results/bench_bo/settings.json").write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
