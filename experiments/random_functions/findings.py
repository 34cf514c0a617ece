"""The thesis's six conclusions, tested on a finished grid with paired differences.

"final" means y_n^+ at n = budget (y_50^+ in the shipped configs).

python -m experiments.random_functions.findings --results results/random_functions/gpu [more folders]
Reads the cell files only (like plot.py) and writes <first folder or --out>/findings.json; prints a
compact summary. Every comparison is paired: within a dimension every setting of function i starts
from the same initial points, so differences are taken function by function (mean and 95% interval
over functions).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from . import results as res
from .plot import best_settings, merged_cells

ACQS = ("pi", "ei", "ucb")


def _variant(cells, acq, opt, n_init, dims, param=None, design="uniform"):
    """(best_so_far (F, budget), mean_seen_bo (F,), worst_seen_bo (F,)) of one variant, or None."""
    for c in cells:
        k = c["cell"]
        if (k["acquisition"], k["optimizer"], k["n_init"], k["dims"]) != (acq, opt, n_init, dims):
            continue
        for j, (p, dsg) in enumerate(k["variants"]):
            if dsg == design and (param is None or np.isclose(p, param)):
                a = c["arrays"]
                return a["best_so_far"][j].astype(np.float64), a["mean_seen_bo"][j], a["worst_seen_bo"][j]
    return None


def _paired(a, b):
    m, h = res.mean_ci(np.asarray(a, np.float64) - np.asarray(b, np.float64))
    return {"diff": round(float(m), 4), "ci": round(float(h), 4)}


def _first_n_reaching(best, level):
    """Smallest n with mean y_n^+ >= level (None if never)."""
    m = best.mean(0)
    hit = np.nonzero(m >= level)[0]
    return int(hit[0]) + 1 if hit.size else None


def findings(cells) -> dict:
    rows = res.aggregate_rows(cells)
    conf = cells[0]["config"]
    n0, sd = conf["sweep_n_init"], conf["sweep_design"]

    def sweep_rows(a, opt, d):
        """Aggregate rows of every setting of acquisition a in the sweep cell (opt, d)."""
        return [r for r in rows if (r["acquisition"], r["optimizer"], r["n_init"], r["dims"], r["design"])
                == (a, opt, n0, d, sd)]

    dims = sorted({c["cell"]["dims"] for c in cells})
    out = {"dims": dims, "num_functions": int(cells[0]["arrays"]["best_so_far"].shape[1]),
           "best_settings": {}, "per_dim": {}}
    for opt in ("global", "local"):
        out["best_settings"][opt] = best_settings(rows, opt, (n0, sd))
    bs = out["best_settings"]
    for d in dims:
        e = {}
        cur = {a: _variant(cells, a, "global", n0, d, bs["global"].get(a), sd) for a in ACQS}
        if all(v is not None for v in cur.values()):
            # 1-2: speed: mean y_n^+ at n = 15, 20, 30 and the first n reaching 0.9 / 0.95.
            B = cur["pi"][0].shape[1]
            e["speed"] = {a: {**{f"y{k}": round(float(v[0][:, k - 1].mean()), 4) for k in (15, 20, 30) if k <= B},
                              "y_final": round(float(v[0][:, -1].mean()), 4),
                              "n_to_0.9": _first_n_reaching(v[0], 0.9), "n_to_0.95": _first_n_reaching(v[0], 0.95)}
                          for a, v in cur.items()}
            k20 = min(20, B) - 1
            e["pi_minus_ei_y20"] = _paired(cur["pi"][0][:, k20], cur["ei"][0][:, k20])
            e["pi_minus_ucb_y20"] = _paired(cur["pi"][0][:, k20], cur["ucb"][0][:, k20])
            e["ei_minus_pi_final"] = _paired(cur["ei"][0][:, -1], cur["pi"][0][:, -1])
            # 3: safety of the BO-chosen points.
            e["safety_global"] = {a: {"mean_seen_bo": round(float(np.mean(v[1])), 4),
                                      "worst_seen_bo": round(float(np.mean(v[2])), 4)} for a, v in cur.items()}
        # Safety averaged over every setting of an acquisition (not only the best one).
        e["safety_all_settings"] = {}
        for opt in ("global", "local"):
            for a in ACQS:
                sel = sweep_rows(a, opt, d)
                if sel:
                    e["safety_all_settings"][f"{a}_{opt}"] = {
                        k: round(float(np.mean([r[f"{k}_mean"] for r in sel])), 4)
                        for k in ("mean_seen_bo", "worst_seen_bo")}
        # 4: local minus global at each acquisition's best setting (best of each optimiser) and
        # at the same (global-best) setting.
        loc = {}
        for a in ACQS:
            g = _variant(cells, a, "global", n0, d, bs["global"].get(a), sd)
            lb = _variant(cells, a, "local", n0, d, bs["local"].get(a), sd)
            ls = _variant(cells, a, "local", n0, d, bs["global"].get(a), sd)
            if g is None or lb is None or ls is None:
                continue
            loc[a] = {"final_best_vs_best": _paired(lb[0][:, -1], g[0][:, -1]),
                      "auc_best_vs_best": _paired(lb[0][:, n0 - 1:].mean(1), g[0][:, n0 - 1:].mean(1)),
                      "final_same_setting": _paired(ls[0][:, -1], g[0][:, -1]),
                      "mean_seen_bo_same_setting": _paired(ls[1], g[1])}
        e["local_minus_global"] = loc
        # Spread of the final value over an acquisition's 5 settings (consistency of settings).
        spread = {}
        for opt in ("global", "local"):
            for a in ACQS:
                v = [r[f"y{conf['budget']}_mean"] for r in sweep_rows(a, opt, d)]
                if v:
                    spread[f"{a}_{opt}"] = round(float(max(v) - min(v)), 4)
        e["final_spread_over_settings"] = spread
        # 5-6: initial designs (init acquisition and setting, init optimiser).
        ia, ip, io = conf["init_acquisition"], conf["init_param"], conf["init_optimizer"]
        init = {}
        for n in conf["init_n_inits"]:
            u = _variant(cells, ia, io, n, d, ip, "uniform")
            lh = _variant(cells, ia, io, n, d, ip, "lhs")
            if u is not None and lh is not None:
                B = u[0].shape[1]
                init[f"lhs_minus_random_{n}"] = {f"y{k}": _paired(lh[0][:, k - 1], u[0][:, k - 1])
                                                 for k in sorted({n, 20, 30, 50, B}) if n <= k <= B}
        u10 = _variant(cells, ia, io, 10, d, ip, "uniform")
        u25 = _variant(cells, ia, io, 25, d, ip, "uniform")
        if u10 is not None and u25 is not None:
            init["random25_minus_random10"] = {f"y{k}": _paired(u25[0][:, k - 1], u10[0][:, k - 1])
                                               for k in (30, 40, 50) if k <= u10[0].shape[1]}
        e["init"] = init
        out["per_dim"][str(d)] = e
    # Consistency across dimensions: the best parameter per dimension, by AUC.
    per_dim_best = {}
    for opt in ("global", "local"):
        for a in ACQS:
            b = {}
            for d in dims:
                sel = sweep_rows(a, opt, d)
                if sel:
                    b[str(d)] = max(sel, key=lambda r: r["auc_mean"])["param"]
            per_dim_best[f"{a}_{opt}"] = b
    out["best_param_per_dim"] = per_dim_best
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--results", required=True, nargs="+")
    ap.add_argument("--out", default=None, help="folder for findings.json (default: the first results folder)")
    args = ap.parse_args(argv)
    cells = merged_cells([Path(p) for p in args.results])
    if not cells:
        raise SystemExit(f"no finished cells under {args.results}")
    f = findings(cells)
    out = Path(args.out or args.results[0])
    out.mkdir(parents=True, exist_ok=True)
    (out / "findings.json").write_text(json.dumps(f, indent=1))
    print(json.dumps(f, indent=1))


if __name__ == "__main__":
    main()
