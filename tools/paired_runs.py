"""E_t of methods from different hexarotor study runs, paired by task variant and seed: a method run in
one folder against a reference method run in another (e.g. a safe-learner setting run on its own,
against plain BO of an earlier run on the same cells and seeds). Refuses folders whose runs are not
the same variants and seeds in the same order.

  python tools/paired_runs.py results/hexarotor/fast8_safe_cpu:4d:local+logistic \\
      results/hexarotor/fast8_safe_delta001:4d:safe results/hexarotor/fast8_safe_delta001:12d_stable:safe \\
      [--out paired.json]

Prints JSON (and writes it to --out, since importing MuJoCo's MJX may print warnings to stdout): per
other method, E_t at its best minus the reference's (mean and 95 % half-width over
runs, metres; positive: worse than the reference) and on how many variants its mean E_t is at or
below the reference's, and within 10 % of it.
"""

import argparse
import json
import os
import sys

import numpy as np

from experiments.hexarotor.plot import paired_vs, per_variant, versus_per_variant


def load(spec: str):
    """'FOLDER:METHOD' -> (cells, cell_idx, seed_idx, per-run E_t at the best) of that protocol run."""
    folder, sep, method = spec.partition(":")
    if not sep or not method:
        raise ValueError(f"expected FOLDER:METHOD, got {spec!r}")
    with open(os.path.join(folder, "protocol.json")) as f:
        res = json.load(f)
    if method not in res["best"]:
        raise ValueError(f"{folder}: no method {method!r}; it has {sorted(res['best'])}")
    z = np.load(os.path.join(folder, "protocol.npz"))
    return (res["cells"], z["cell_idx"], z["seed_idx"],
            np.asarray(res["best"][method]["tracking_error_m"], float))


def compare(ref: str, others: list[str]) -> dict:
    cells, cell_idx, seed_idx, r = load(ref)
    out = {}
    for spec in others:
        c, ci, si, v = load(spec)
        if c != cells or not np.array_equal(ci, cell_idx) or not np.array_equal(si, seed_idx):
            raise ValueError(f"{spec}: its runs are not {ref}'s variants and seeds in the same order")
        d = paired_vs({"ref": r, "other": v}, "ref", higher_is_better=False)["other"]
        out[spec] = dict(paired_tracking_error_m=d, **versus_per_variant(
            per_variant(r, cell_idx, len(cells), np.mean), per_variant(v, cell_idx, len(cells), np.mean)))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("reference", help="FOLDER:METHOD")
    ap.add_argument("others", nargs="+", help="FOLDER:METHOD, paired against the reference")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)
    try:
        text = json.dumps(dict(reference=args.reference, vs=compare(args.reference, args.others)), indent=1)
        if args.out:
            with open(args.out, "w") as f:
                f.write(text + "\n")
    except (ValueError, OSError, KeyError) as e:
        print(f"paired_runs: {e}", file=sys.stderr)
        return 2
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
