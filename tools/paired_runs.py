"""E_t of methods from different hexarotor study runs, paired by task variant and seed: a method run in
one folder against a reference method run in another (e.g. a safe-learner setting run on its own,
against plain BO of an earlier run on the same cells and seeds). A method is a protocol method or a
batch-phase variant ("4d:q16", "12d_stable:safe:q16"; from batch.json, or batch.partial.json for a
phase cut short), so equal rounds pair too. Refuses folders whose runs are not
the same variants and seeds in the same order, or of another study seed. A folder of committed
summaries (docs/results/<study>/ with protocol.json and config.json, no protocol.npz) pairs too.

  python tools/paired_runs.py results/hexarotor/fast8_safe_cpu:4d:local+logistic \\
      results/hexarotor/fast8_safe_delta001:4d:safe results/hexarotor/fast8_safe_delta001:12d_stable:safe \\
      [--out paired.json] [--figure learners.png] [--common-runs]

A spec may end in "=LABEL" (FOLDER:METHOD=LABEL): the figure's legend and the JSON key use LABEL.

Prints JSON (and writes it to --out, since importing MuJoCo's MJX may print warnings to stdout): per
other method, E_t at its best minus the reference's (mean and 95 % half-width over
runs, metres; positive: worse than the reference) and on how many variants its mean E_t is at or
below the reference's, and within 10 % of it. --figure draws every method's failed episodes and
the E_t of its best gains so far against episodes (mean over runs; needs each folder's protocol.npz).
"""

import argparse
import json
import os
import sys

import numpy as np

from experiments.hexarotor.plot import (
    _plt,
    incumbent_error,
    paired_vs,
    per_variant,
    search_cost_lines,
    style_search_cost_axes,
    versus_per_variant,
)
from experiments.hexarotor.run import run_layout


def _result_of(folder: str, method: str):
    """(result file's stem, its cells, the method's per-run E_t at its best): the protocol's method,
    or a batch-phase variant ("4d:q<q>" or a safe "<space>:safe:q<q>") of batch.json or, for a phase
    cut short, batch.partial.json (`run --partial`)."""
    have = []
    for stem in ("protocol", "batch", "batch.partial"):
        path = os.path.join(folder, stem + ".json")
        if not os.path.exists(path):
            continue
        with open(path) as f:
            res = json.load(f)
        if stem == "protocol":
            rows = {m: b["tracking_error_m"] for m, b in res["best"].items()}
        else:
            rows = {f"4d:q{v['q']}": v["best_tracking_error_m"] for v in res["variants"]}
            rows.update({v["method"]: v["best_tracking_error_m"] for v in res.get("safe_variants", ())})
        if method in rows:
            return stem, res["cells"], np.asarray(rows[method], float)
        have += sorted(rows)
    if not have:
        raise ValueError(f"{folder}: no protocol.json, batch.json or batch.partial.json")
    raise ValueError(f"{folder}: no method {method!r}; it has {have}")


def split_label(spec: str) -> tuple[str, str]:
    """'FOLDER:METHOD=LABEL' -> ('FOLDER:METHOD', 'LABEL'); without '=LABEL' the label is the folder's
    last name and the method."""
    folder, colon, rest = spec.partition(":")  # a folder may hold '=', a method name does not
    method, sep, label = rest.partition("=")
    if sep and not label:
        raise ValueError(f"expected FOLDER:METHOD=LABEL with a label after '=', got {spec!r}")
    return folder + colon + method, label or f"{os.path.basename(folder.rstrip('/'))}:{method}"


def load(spec: str):
    """'FOLDER:METHOD' -> (cells, cell_idx, seed_idx, study seed or None, per-run E_t at the best) of
    that protocol or batch-phase run. The runs' order is the phase's NPZ's; a folder of summaries
    without it (e.g. docs/results/...) takes the study's layout (`run.run_layout`) from config.json's
    seeds."""
    folder, sep, method = split_label(spec)[0].partition(":")
    if not sep or not method:
        raise ValueError(f"expected FOLDER:METHOD, got {spec!r}")
    stem, cells, e_t = _result_of(folder, method)
    study = {}
    if os.path.exists(os.path.join(folder, "config.json")):
        with open(os.path.join(folder, "config.json")) as f:
            study = json.load(f)
    npz = os.path.join(folder, stem + ".npz")
    if os.path.exists(npz):
        z = np.load(npz)
        cell_idx, seed_idx = z["cell_idx"], z["seed_idx"]
    elif "seeds" in study:
        cell_idx, seed_idx = run_layout(len(cells), int(study["seeds"]))
        if len(cell_idx) != len(e_t):
            raise ValueError(f"{folder}: {len(e_t)} runs of {method!r}, but config.json's "
                             f"{len(cells)} cells x {study['seeds']} seeds are {len(cell_idx)}")
    else:
        raise ValueError(f"{folder}: neither {stem}.npz nor config.json's seeds give the runs' order")
    return cells, cell_idx, seed_idx, study.get("seed"), e_t


def compare(ref: str, others: list[str], common_runs: bool = False) -> dict:
    """Per other FOLDER:METHOD, its E_t at the best paired with the reference's. common_runs: an
    other whose runs are some of the reference's (the same variants, fewer seeds) pairs on those,
    the reference's other runs left out (`runs` says how many pair)."""
    cells, cell_idx, seed_idx, seed, r = load(ref)
    labels = [spec if bare == spec else label for spec, (bare, label) in zip(others, map(split_label, others))]
    if len(set(labels)) != len(labels):
        raise ValueError(f"two methods share a label: {sorted(x for x in labels if labels.count(x) > 1)}")
    out = {}
    for spec, name in zip(others, labels):
        c, ci, si, s, v = load(spec)
        rr, rci = r, cell_idx
        same = c == cells and np.array_equal(ci, cell_idx) and np.array_equal(si, seed_idx)
        if not same and common_runs and c == cells:
            where = {(int(a), int(b)): i for i, (a, b) in enumerate(zip(cell_idx, seed_idx))}
            missing = [(int(a), int(b)) for a, b in zip(ci, si) if (int(a), int(b)) not in where]
            if missing:
                raise ValueError(f"{spec}: runs (variant, seed) {missing[:3]} are not among {ref}'s")
            rows = np.asarray([where[(int(a), int(b))] for a, b in zip(ci, si)])
            rr, rci, same = r[rows], np.asarray(ci), True
        if not same:
            raise ValueError(f"{spec}: its runs are not {ref}'s variants and seeds in the same order"
                             + ("" if common_runs else " (--common-runs pairs on the runs both hold)"))
        if None not in (seed, s) and s != seed:
            raise ValueError(f"{spec}: study seed {s}, but {ref}'s is {seed}: its runs start elsewhere")
        d = paired_vs({"ref": rr, "other": v}, "ref", higher_is_better=False)["other"]
        out[name] = dict(paired_tracking_error_m=d, runs=int(len(v)), **versus_per_variant(
            per_variant(rr, rci, len(cells), np.mean), per_variant(v, rci, len(cells), np.mean)))
    return out


def figure(specs: list[str], path: str) -> None:
    """Failed episodes so far per run (mean, 95 % interval) and the mean E_t of the best gains so
    far, against episodes, one line per FOLDER:METHOD."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.4))
    for spec in specs:
        bare, label = split_label(spec)
        folder, _, method = bare.partition(":")
        npz_path = os.path.join(folder, "protocol.npz")
        if not os.path.exists(npz_path):
            raise ValueError(f"--figure: {folder} has no protocol.npz (a summary folder has no per-episode data)")
        z = np.load(npz_path)
        search_cost_lines(axes, label, z[f"{method}/failed"],
                          incumbent_error(z, method))
    style_search_cost_axes(axes)
    fig.suptitle("Failed flights and tracking error per learner (all variants and seeds)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("reference", help="FOLDER:METHOD")
    ap.add_argument("others", nargs="+", help="FOLDER:METHOD, paired against the reference")
    ap.add_argument("--out", help="also write the JSON here")
    ap.add_argument("--figure", help="also draw failures and E_t against episodes of every method here (PNG)")
    ap.add_argument("--common-runs", action="store_true",
                    help="pair a method run on some of the reference's runs (the same variants, fewer seeds) on those")
    args = ap.parse_args(argv)
    try:
        text = json.dumps(dict(reference=args.reference, vs=compare(args.reference, args.others, args.common_runs)),
                          indent=1)
        if args.out:
            with open(args.out, "w") as f:
                f.write(text + "\n")
        if args.figure:
            figure([args.reference, *args.others], args.figure)
    except (ValueError, OSError, KeyError) as e:
        print(f"paired_runs: {e}", file=sys.stderr)
        return 2
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
