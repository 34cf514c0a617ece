"""The gradient phase's E_t table against the protocol's BO (study doc "The same at 10 seeds a cell").

  python tools/gradient_table.py docs/results/hexarotor_gradient10_fused_cpu/gradient.json \
      docs/results/hexarotor_safe_gstart_onset02_d4005_fused_gpu/protocol.json

Reads a gradient.json and the protocol.json whose main method's best gains the hybrid started from: per cell, BO's E_t (mean of the gradient runs' seeds) and each method's last
iterate (mean E_t of the runs whose last iterate did not fail, and mean reward); then each
method's E_t and reward paired against BO's best of the same run (mean, 95 % half-width), and its
failed iterates.
"""

from __future__ import annotations

import json
import sys

import numpy as np


def mean_ci(x):
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(x.mean()), float(1.96 * x.std(ddof=1) / np.sqrt(len(x)))


def main(gradient_json: str, protocol_json: str) -> None:
    g = json.load(open(gradient_json))
    p = json.load(open(protocol_json))
    main_method = p["methods"][0]
    pcells = [tuple(c) for c in p["cells"]]
    seeds = len(p["best"][main_method]["tracking_error_m"]) // len(pcells)
    cell_idx = np.asarray(g.get("cell_idx", range(len(g["cells"]))))
    seed_idx = np.asarray(g.get("seed_idx", [0] * len(cell_idx)))
    rows = [pcells.index(tuple(g["cells"][c])) * seeds + s for c, s in zip(cell_idx, seed_idx)]
    bo_et = np.asarray(p["best"][main_method]["tracking_error_m"], float)[rows]
    bo_r = np.asarray(p["best"][main_method]["reward"], float)[rows]
    methods = list(g["final"])
    print("| cell | BO | " + " | ".join(methods) + " |")
    for k, cell in enumerate(g["cells"]):
        m = cell_idx == k
        cols = [f"{100 * bo_et[m].mean():.2f}"]
        for name in methods:
            et = np.asarray(g["final"][name]["tracking_error_m"], float)[m]
            r = np.asarray(g["final"][name]["reward"], float)[m]
            failed = int(np.sum(~np.isfinite(et)))
            cols.append(f"{100 * np.nanmean(et):.2f} ({r.mean():.2f})" + (f", {failed} failed" if failed else ""))
        print(f"| {', '.join(cell)} | " + " | ".join(cols) + " |")
    for name in methods:
        et = np.asarray(g["final"][name]["tracking_error_m"], float)
        r = np.asarray(g["final"][name]["reward"], float)
        print(f"{name}: E_t paired vs BO {100 * mean_ci(et - bo_et)[0]:+.2f} +- {100 * mean_ci(et - bo_et)[1]:.2f} cm, "
              f"reward paired {mean_ci(r - bo_r)[0]:+.2f} +- {mean_ci(r - bo_r)[1]:.2f}, "
              f"failed iterates {int(np.sum(g[name]['failed']))} of {np.size(g[name]['failed'])}")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
