"""Per-cell result files (NPZ + JSON) and their aggregation: mean and 95% interval over functions."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

# Normal-approximation 95% interval of the mean over functions: mean +- Z95 * sd / sqrt(F).
Z95 = 1.959963984540054
CHECKPOINTS = (10, 20, 30, 40, 50)


def cell_paths(results_dir, cell_name: str):
    d = Path(results_dir) / "cells"
    return d / f"{cell_name}.npz", d / f"{cell_name}.json"


def write_cell(results_dir, cell_name: str, arrays: dict, meta: dict):
    """Arrays first, metadata last: the JSON's presence marks a finished cell."""
    npz, js = cell_paths(results_dir, cell_name)
    npz.parent.mkdir(parents=True, exist_ok=True)
    tmp = npz.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(npz)
    js.write_text(json.dumps(meta, indent=1))


def cell_done(results_dir, cell_name: str) -> bool:
    npz, js = cell_paths(results_dir, cell_name)
    return npz.exists() and js.exists()


def load_cells(results_dir) -> list[dict]:
    """Every finished cell: its JSON metadata plus its arrays under 'arrays'."""
    out = []
    for js in sorted((Path(results_dir) / "cells").glob("*.json")):
        npz = js.with_suffix(".npz")
        if not npz.exists():
            continue
        meta = json.loads(js.read_text())
        with np.load(npz) as z:
            meta["arrays"] = {k: z[k] for k in z.files}
        out.append(meta)
    return out


def mean_ci(x, axis=-1):
    """Mean and half-width of the 95% interval of the mean along axis."""
    x = np.asarray(x, np.float64)
    n = x.shape[axis]
    m = x.mean(axis)
    half = Z95 * x.std(axis, ddof=1) / np.sqrt(n) if n > 1 else np.zeros_like(m)
    return m, half


def aggregate_rows(cells: list[dict]) -> list[dict]:
    """One row per (cell, acquisition parameter): checkpoints of y_n^+, AUC, safety figures."""
    rows = []
    for c in cells:
        a = c["arrays"]
        best = a["best_so_far"]  # (P, F, budget)
        n_init = c["cell"]["n_init"]
        for j, (p, dsg) in enumerate(c["cell"]["variants"]):
            row = {k: c["cell"][k] for k in ("acquisition", "optimizer", "n_init", "dims")}
            row["param"], row["design"] = p, dsg
            row["num_functions"] = best.shape[1]
            for n in sorted({n_init, best.shape[2], *CHECKPOINTS}):
                if n <= best.shape[2]:
                    m, h = mean_ci(best[j, :, n - 1])
                    row[f"y{n}_mean"], row[f"y{n}_ci"] = m, h
            # Area under the y_n^+ curve over the BO phase (n_init..budget): sample efficiency.
            m, h = mean_ci(best[j, :, n_init - 1:].mean(-1))
            row["auc_mean"], row["auc_ci"] = m, h
            for k in ("mean_seen", "mean_seen_bo", "worst_seen", "worst_seen_bo"):
                m, h = mean_ci(a[k][j])
                row[f"{k}_mean"], row[f"{k}_ci"] = m, h
            row["cell_seconds"] = c["timing"]["total_s"]
            row["seconds_per_run"] = c["timing"]["seconds_per_run"]
            rows.append(row)
    return rows


def write_csv(path, rows: list[dict]):
    if not rows:
        return
    keys = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
