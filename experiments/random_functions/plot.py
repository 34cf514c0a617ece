"""Figures and tables from a finished (or partial) grid; reads result files only, never re-runs.

python -m experiments.random_functions.plot --results results/random_functions/small
Writes <results>/figures/*.png and <results>/tables/*.csv.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from . import results as res  # noqa: E402

ACQ_LABEL = {"pi": "PI (xi)", "ei": "EI (xi)", "ucb": "UCB (kappa)"}
COLORS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


def curves(cells, acquisition, optimizer, n_init, design, param=None):
    """{dims: (param, best_so_far (F, budget))} for the matching variant(s)."""
    out = {}
    for c in cells:
        k = c["cell"]
        if (k["acquisition"], k["optimizer"], k["n_init"]) != (acquisition, optimizer, n_init):
            continue
        for j, (p, dsg) in enumerate(k["variants"]):
            if dsg == design and (param is None or np.isclose(p, param)):
                out.setdefault(k["dims"], []).append((p, c["arrays"]["best_so_far"][j]))
    return out


def best_settings(rows, optimizer, sweep=(10, "uniform")):
    """Per acquisition, the parameter with the highest AUC of y_n^+ averaged over dims."""
    best = {}
    for a in ("pi", "ei", "ucb"):
        sel = [r for r in rows if r["acquisition"] == a and r["optimizer"] == optimizer
               and (r["n_init"], r["design"]) == sweep]
        params = sorted({r["param"] for r in sel})
        if not params:
            continue
        score = {p: np.mean([r["auc_mean"] for r in sel if r["param"] == p]) for p in params}
        best[a] = max(score, key=score.get)
    return best


def _band(ax, n, Y, color, label, ls="-"):
    m, h = res.mean_ci(Y, axis=0)
    ax.plot(n, m, ls, color=color, label=label)
    ax.fill_between(n, m - h, m + h, color=color, alpha=0.15, lw=0)


def _dims_grid(dims):
    k = len(dims)
    cols = min(k, 4)
    rows = -(-k // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.0 * rows), squeeze=False, sharey=True)
    for ax in axes.flat[k:]:
        ax.set_visible(False)
    return fig, list(axes.flat)


def _finish(fig, axes, title, path):
    for ax in axes:
        if ax.get_visible():
            ax.set_xlabel("observations n")
            ax.grid(alpha=0.3)
    axes[0].set_ylabel("normalised best value $y_n^+$")
    axes[0].legend(fontsize=7, loc="lower right")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig_acquisitions(cells, rows, optimizer, path, sweep=(10, "uniform")):
    """y_n^+ vs n per dimension, each acquisition at its best setting (thesis Fig. 3.11)."""
    best = best_settings(rows, optimizer, sweep)
    dims = sorted({c["cell"]["dims"] for c in cells})
    fig, axes = _dims_grid(dims)
    for ax, d in zip(axes, dims):
        for i, (a, p) in enumerate(best.items()):
            cv = curves(cells, a, optimizer, *sweep, p).get(d)
            if cv:
                Y = cv[0][1]
                _band(ax, np.arange(1, Y.shape[1] + 1), Y, COLORS[i], f"{a.upper()} {p:g}")
        ax.set_title(f"d = {d}", fontsize=9)
    _finish(fig, list(axes), f"Best setting per acquisition, {optimizer} optimiser, {sweep[0]} {sweep[1]} initial points", path)
    return best


def fig_init(cells, n_init, optimizer, param, path):
    """Random (solid) vs LHS (dashed) initial points, PI (thesis Figs. 3.17, 3.18)."""
    fig, ax = plt.subplots(figsize=(6, 4))
    dims = sorted({c["cell"]["dims"] for c in cells})
    for i, d in enumerate(dims):
        for dsg, ls in (("uniform", "-"), ("lhs", "--")):
            cv = curves(cells, "pi", optimizer, n_init, dsg, param).get(d)
            if cv:
                Y = cv[0][1]
                _band(ax, np.arange(1, Y.shape[1] + 1), Y, COLORS[i % len(COLORS)],
                      f"{d}D {'random' if dsg == 'uniform' else 'LHS'}", ls)
    ax.axvline(n_init, color="k", lw=0.6, alpha=0.5)
    _finish(fig, [ax], f"PI xi={param:g}, {n_init} initial points: random (solid) vs LHS (dashed)", path)


def fig_optimizers(cells, rows, path, sweep=(10, "uniform")):
    """Global (solid) vs local (dashed) optimiser, each acquisition at its best global setting."""
    best = best_settings(rows, "global", sweep)
    dims = sorted({c["cell"]["dims"] for c in cells})
    fig, axes = _dims_grid(dims)
    for ax, d in zip(axes, dims):
        for i, (a, p) in enumerate(best.items()):
            for opt, ls in (("global", "-"), ("local", "--")):
                cv = curves(cells, a, opt, *sweep, p).get(d)
                if cv:
                    Y = cv[0][1]
                    _band(ax, np.arange(1, Y.shape[1] + 1), Y, COLORS[i], f"{a.upper()} {p:g} {opt}", ls)
        ax.set_title(f"d = {d}", fontsize=9)
    _finish(fig, list(axes), "Global (solid) vs local (dashed) acquisition optimiser", path)


def fig_heatmap(rows, optimizer, path, key="y50_mean", sweep=(10, "uniform")):
    """Final y_50^+ over (acquisition, setting) x dimension."""
    sel = [r for r in rows if r["optimizer"] == optimizer and (r["n_init"], r["design"]) == sweep]
    if not sel:
        return
    dims = sorted({r["dims"] for r in sel})
    ylab = sorted({(r["acquisition"], r["param"]) for r in sel}, key=lambda t: (("pi", "ei", "ucb").index(t[0]), t[1]))
    M = np.full((len(ylab), len(dims)), np.nan)
    for r in sel:
        M[ylab.index((r["acquisition"], r["param"])), dims.index(r["dims"])] = r[key]
    fig, ax = plt.subplots(figsize=(1.0 + 0.8 * len(dims), 0.6 + 0.32 * len(ylab)))
    im = ax.imshow(M, aspect="auto", cmap="viridis")
    for i in range(M.shape[0]):
        for j in range(M.shape[1]):
            ax.text(j, i, f"{M[i, j]:.3f}", ha="center", va="center", fontsize=6,
                    color="w" if M[i, j] < np.nanmean(M) else "k")
    ax.set_xticks(range(len(dims)), [f"{d}D" for d in dims])
    ax.set_yticks(range(len(ylab)), [f"{a.upper()} {p:g}" for a, p in ylab], fontsize=7)
    ax.set_xlabel("dimension")
    ax.set_ylabel("acquisition, setting")
    n = key.split("_")[0][1:]
    fig.colorbar(im, ax=ax, label=f"mean normalised best value $y_{{{n}}}^+$ over functions")
    ax.set_title(f"final $y_{{{n}}}^+$, {optimizer} optimiser", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def curve_table(cells):
    """Long table: mean and 95% half-width of y_n^+ for every n, cell and variant."""
    out = []
    for c in cells:
        k = c["cell"]
        for j, (p, dsg) in enumerate(k["variants"]):
            m, h = res.mean_ci(c["arrays"]["best_so_far"][j], axis=0)
            for n, (mm, hh) in enumerate(zip(m, h), start=1):
                out.append({"acquisition": k["acquisition"], "param": p, "optimizer": k["optimizer"],
                            "design": dsg, "n_init": k["n_init"], "dims": k["dims"], "n": n,
                            "y_mean": float(mm), "y_ci": float(hh)})
    return out


def merged_cells(results_dirs) -> list[dict]:
    """Cells of several results folders of one study (e.g. the d <= 5 GPU grid and a d = 8 run).

    Folders must agree on every setting but the name, the dims and the time cap (otherwise their
    cells are not comparable); a cell name found twice is taken from the first folder.
    """
    ignore = {"name", "dims", "max_minutes"}
    cells, seen, ref = [], set(), None
    for d in results_dirs:
        for c in res.load_cells(d):
            conf = {k: v for k, v in c["config"].items() if k not in ignore}
            if ref is None:
                ref = conf
            elif conf != ref:
                diff = sorted(k for k in set(ref) | set(conf) if ref.get(k) != conf.get(k))
                raise SystemExit(f"{d}: cell {c['name']} has other settings ({', '.join(diff)})")
            if c["name"] not in seen:
                seen.add(c["name"])
                cells.append(c)
    return cells


def make_all(results_dir, extra_dirs=(), out_dir=None) -> list[Path]:
    """Figures and tables of `results_dir` (plus the cells of `extra_dirs`) under out_dir
    (default results_dir)."""
    results_dir = Path(results_dir)
    cells = merged_cells([results_dir, *map(Path, extra_dirs)])
    if not cells:
        raise SystemExit(f"no finished cells under {results_dir}/cells")
    out = Path(out_dir) if out_dir else results_dir
    figs, tabs = out / "figures", out / "tables"
    figs.mkdir(parents=True, exist_ok=True)
    tabs.mkdir(parents=True, exist_ok=True)
    rows = res.aggregate_rows(cells)
    res.write_csv(tabs / "cells.csv", rows)
    res.write_csv(tabs / "curves.csv", curve_table(cells))
    written = [tabs / "cells.csv", tabs / "curves.csv"]
    conf = cells[0]["config"]
    sweep = (conf["sweep_n_init"], conf["sweep_design"])
    key = f"y{conf['budget']}_mean"
    best = {}
    for opt in ("global", "local"):
        if any(c["cell"]["optimizer"] == opt for c in cells):
            p = figs / f"acquisitions_best_{opt}.png"
            best[opt] = fig_acquisitions(cells, rows, opt, p, sweep)
            written.append(p)
            p = figs / f"heatmap_y50_{opt}.png"
            fig_heatmap(rows, opt, p, key, sweep)
            written.append(p)
    best_rows = [{"optimizer": o, "acquisition": a, "best_param": v} for o, b in best.items() for a, v in b.items()]
    res.write_csv(tabs / "best_settings.csv", best_rows)
    written.append(tabs / "best_settings.csv")
    n_inits = sorted({c["cell"]["n_init"] for c in cells if c["cell"]["acquisition"] == conf["init_acquisition"]
                      and c["cell"]["optimizer"] == conf["init_optimizer"]})
    if any(d == "lhs" for c in cells for _, d in c["cell"]["variants"]) or len(n_inits) > 1:
        for n in n_inits:
            p = figs / f"init_random_vs_lhs_{n}.png"
            fig_init(cells, n, conf["init_optimizer"], conf["init_param"], p)
            written.append(p)
    if {c["cell"]["optimizer"] for c in cells} >= {"global", "local"}:
        p = figs / "global_vs_local.png"
        fig_optimizers(cells, rows, p, sweep)
        written.append(p)
    return written


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--results", required=True, nargs="+",
                    help="results folder(s) written by run; cells of later folders are merged in")
    ap.add_argument("--out", default=None, help="where figures/ and tables/ go (default: the first folder)")
    args = ap.parse_args(argv)
    for p in make_all(args.results[0], args.results[1:], args.out):
        print(p)


if __name__ == "__main__":
    main()
