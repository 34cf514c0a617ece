"""Compare a reference-count side run (sidecheck.toml) with the grid's cheaper counts.

python -m experiments.random_functions.sidecheck --reference results/random_functions/sidecheck \
    --candidate results/random_functions/full
For every reference cell and variant, the candidate's matching cell restricted to the same
first F functions (same seed: same functions and initial points); the verdict is whether the
paired difference of y_n^+ (n = 20, 30, 50) and of the AUC has a 95% interval containing 0.
Writes <reference>/sidecheck.csv.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from . import results as res


def compare(reference_dir, candidate_dir) -> list[dict]:
    ref = {c["name"]: c for c in res.load_cells(reference_dir)}
    cand = {c["name"]: c for c in res.load_cells(candidate_dir)}
    rows = []
    for name, r in sorted(ref.items()):
        if name not in cand:
            rows.append({"cell": name, "status": "missing in candidate"})
            continue
        c = cand[name]
        cv = [tuple(v) for v in c["cell"]["variants"]]
        for j, v in enumerate(r["cell"]["variants"]):
            if tuple(v) not in cv:
                continue
            yr = r["arrays"]["best_so_far"][j]
            F = yr.shape[0]
            yc = c["arrays"]["best_so_far"][cv.index(tuple(v))][:F]
            n0 = r["cell"]["n_init"]
            row = {"cell": name, "param": v[0], "design": v[1], "num_functions": F}
            same = True
            for n in (20, 30, 50):
                m, h = res.mean_ci(yc[:, n - 1] - yr[:, n - 1])
                row[f"y{n}_ref"], row[f"y{n}_cand"] = yr[:, n - 1].mean(), yc[:, n - 1].mean()
                row[f"y{n}_diff"], row[f"y{n}_diff_ci"] = m, h
                same &= abs(m) <= h
            m, h = res.mean_ci(yc[:, n0 - 1:].mean(1) - yr[:, n0 - 1:].mean(1))
            row["auc_diff"], row["auc_diff_ci"] = m, h
            same &= abs(m) <= h
            row["same_within_ci"] = bool(same)
            row["ref_s_per_run"] = r["timing"]["seconds_per_run"]
            row["cand_s_per_run"] = c["timing"]["seconds_per_run"]
            rows.append(row)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--reference", required=True)
    ap.add_argument("--candidate", required=True)
    args = ap.parse_args(argv)
    rows = compare(args.reference, args.candidate)
    res.write_csv(Path(args.reference) / "sidecheck.csv", rows)
    for r in rows:
        print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()})
    if rows and not all(r.get("same_within_ci", False) for r in rows):
        print("WARNING: the cheaper counts differ from the reference beyond the 95% interval somewhere")
    return rows


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
