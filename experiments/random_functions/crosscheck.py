"""Cross-check against fmfn bayes_opt (the source's library) on the same functions and initial points.

python -m experiments.random_functions.crosscheck [--config experiments/random_functions/crosscheck.toml]
gp_jax runs through run.run_study (one vmapped cell per dimension); bayes_opt runs one function at
a time on the CPU (PI, same xi, Matern 5/2 GP; its xi is in raw units, gp_jax's in standardised
units). Writes <out>/bayes_opt_d<d>.npz, crosscheck.csv and crosscheck.png.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import gp_jax

from . import config as cfgm
from . import functions as fns
from . import results as res
from . import run as runm

HERE = Path(__file__).parent


def bayes_opt_run(h: fns.Hills, X0: np.ndarray, budget: int, xi: float, seed: int) -> np.ndarray:
    """One bayes_opt PI run from the given initial points X0: (n_init, d). Returns y: (budget,)."""
    from bayes_opt import BayesianOptimization, acquisition

    d = X0.shape[1]
    names = [f"x{i:02d}" for i in range(d)]
    f = lambda x: float(fns.evaluate(h, np.asarray(x, np.float64)[None, :])[0])  # noqa: E731
    opt = BayesianOptimization(
        f=None, pbounds={n: (0.0, 1.0) for n in names},
        acquisition_function=acquisition.ProbabilityOfImprovement(xi=xi, random_state=seed),
        random_state=seed, verbose=0, allow_duplicate_points=True,
    )
    ys = []
    for x in X0:
        y = f(x)
        opt.register(params=dict(zip(names, x)), target=y)
        ys.append(y)
    while len(ys) < budget:
        p = opt.suggest()
        x = np.array([p[n] for n in names])
        y = f(np.clip(x, 0.0, 1.0))
        opt.register(params=p, target=y)
        ys.append(y)
    return np.asarray(ys)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--config", default=str(HERE / "crosscheck.toml"))
    ap.add_argument("--out", default=None)
    ap.add_argument("--num-functions", type=int, default=None,
                    help="override the config's 20 functions (bayes_opt takes ~1-2 min a run on 2 cores)")
    args = ap.parse_args(argv)
    with gp_jax.float64():
        return _main(args)


def _main(args):
    cfg = cfgm.load(args.config, num_functions=args.num_functions)
    out = Path(args.out) if args.out else runm.DEFAULT_ROOT / cfg.name
    runm.run_study(cfg, out, log=lambda s: print(s, flush=True))
    xi = float(cfg.pi_params[0])
    rows, curves = [], {}
    for d in cfg.dims:
        cell = next(c for c in res.load_cells(out) if c["cell"]["dims"] == d)
        g = cell["arrays"]["best_so_far"][0]  # (F, budget)
        path = out / f"bayes_opt_d{d}.npz"
        if path.exists():
            with np.load(path) as z:
                yb, secs = z["y"], float(z["seconds"])
        else:
            hills = fns.sample_batch(runm.function_keys(cfg.seed, d)[0], d, cfg.num_functions, cfg.family)
            X0 = np.asarray(runm.initial_designs(cfg.seed, d, cfg.sweep_n_init, "uniform", cfg.num_functions))
            # One file per finished function, so an interrupted run resumes where it stopped.
            part_dir = out / f"bayes_opt_d{d}_parts"
            part_dir.mkdir(exist_ok=True)
            ys, secs = [], 0.0
            for i in range(cfg.num_functions):
                part = part_dir / f"f{i:03d}.npz"
                if part.exists():
                    with np.load(part) as z:
                        y_i, s_i = z["y"], float(z["seconds"])
                else:
                    t0 = time.perf_counter()
                    y_i = bayes_opt_run(fns.take(hills, i), X0[i], cfg.budget, xi, cfg.seed + i)
                    s_i = time.perf_counter() - t0
                    np.savez_compressed(part, y=y_i, seconds=s_i)
                    print(f"bayes_opt d={d} function {i + 1}/{cfg.num_functions}: {s_i:.1f} s, "
                          f"y_{cfg.budget}^+ {y_i.max():.3f}", flush=True)
                ys.append(y_i)
                secs += s_i
            yb = np.stack(ys)
            np.savez_compressed(path, y=yb, seconds=secs)
            print(f"bayes_opt d={d}: {secs:.1f} s for {cfg.num_functions} runs", flush=True)
        b = np.maximum.accumulate(yb, axis=1)
        curves[d] = (g, b)
        for n in (10, 20, 30, 40, 50):
            gm, gh = res.mean_ci(g[:, n - 1])
            bm, bh = res.mean_ci(b[:, n - 1])
            dm, dh = res.mean_ci(g[:, n - 1] - b[:, n - 1])  # paired: same function, same init
            rows.append({"dims": d, "n": n, "gp_jax_mean": gm, "gp_jax_ci": gh, "bayes_opt_mean": bm,
                         "bayes_opt_ci": bh, "diff_mean": dm, "diff_ci": dh})
        auc_g, auc_b = g[:, 9:].mean(1), b[:, 9:].mean(1)
        dm, dh = res.mean_ci(auc_g - auc_b)
        rows.append({"dims": d, "n": "auc", "gp_jax_mean": auc_g.mean(), "bayes_opt_mean": auc_b.mean(),
                     "diff_mean": dm, "diff_ci": dh, "gp_jax_seconds_per_run": cell["timing"]["seconds_per_run"],
                     "bayes_opt_seconds_per_run": secs / cfg.num_functions})
    res.write_csv(out / "crosscheck.csv", rows)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(cfg.dims), figsize=(4.2 * len(cfg.dims), 3.2), sharey=True, squeeze=False)
    for ax, d in zip(axes[0], cfg.dims):
        g, b = curves[d]
        n = np.arange(1, cfg.budget + 1)
        for Y, lab, c in ((g, "gp_jax PI", "C0"), (b, "bayes_opt PI", "C3")):
            m, h = res.mean_ci(Y, axis=0)
            ax.plot(n, m, color=c, label=lab)
            ax.fill_between(n, m - h, m + h, color=c, alpha=0.15, lw=0)
        ax.set_title(f"d = {d}, {cfg.num_functions} functions, xi = {xi:g}", fontsize=9)
        ax.set_xlabel("observations n")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("normalised best value $y_n^+$")
    axes[0][0].legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(out / "crosscheck.png", dpi=90)
    for r in rows:
        print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()})


if __name__ == "__main__":
    main()
