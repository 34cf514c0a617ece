"""Are two runs the same? Compares two `mjx-hexa learn` logs (log.jsonl) line by line, or two study
result folders file by file (every .json but progress/config/summary, every .npz), ignoring wall
times and output paths. Prints each difference (the largest absolute one for numbers) and exits 1
if there is any.

  python tools/compare_runs.py A/log.jsonl B/log.jsonl
  python tools/compare_runs.py results/hexarotor/tiny_a results/hexarotor/tiny_b
"""

import json
import os
import sys
import warnings

import numpy as np

# keys that hold times, hosts or paths rather than results
IGNORED = ("elapsed_s", "wall_s", "phase_wall_s", "compile_s", "run_s", "run_s_per_learning_run", "out",
           "device", "git")
SKIPPED_FILES = ("progress.json", "config.json", "summary.json")


def diff(a, b, where=""):
    """[(where, what)] for each place the two JSON values differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        keys = sorted(set(a) | set(b))
        return [d for k in keys if k not in IGNORED
                for d in (diff(a.get(k), b.get(k), f"{where}/{k}") if k in a and k in b
                          else [(f"{where}/{k}", "only in one")])]
    try:
        x, y = np.asarray(a, float), np.asarray(b, float)
    except (TypeError, ValueError):  # strings, or lists holding dicts or strings
        if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
            return [d for i, (x, y) in enumerate(zip(a, b)) for d in diff(x, y, f"{where}[{i}]")]
        return [] if a == b else [(where, f"{a!r} != {b!r}"[:200])]
    if x.shape != y.shape:
        return [(where, f"shapes {x.shape} != {y.shape}")]
    if np.array_equal(x, y, equal_nan=True):
        return []
    with warnings.catch_warnings():  # NaN against a number: the largest difference is NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        big, top = np.nanmax(np.abs(x - y)), np.nanmax(np.abs(x))
    return [(where, f"max abs difference {big:.3g} (max |value| {top:.3g})")]


def compare_logs(pa, pb):
    la = [json.loads(line) for line in open(pa)]
    lb = [json.loads(line) for line in open(pb)]
    if len(la) != len(lb):
        return [("", f"{len(la)} != {len(lb)} lines")]
    return [d for i, (x, y) in enumerate(zip(la, lb)) for d in diff(x, y, f"line {i}")]


def compare_folders(pa, pb):
    out = []
    for f in sorted(os.listdir(pa)):
        fa, fb = os.path.join(pa, f), os.path.join(pb, f)
        if not os.path.isfile(fa) or f in SKIPPED_FILES:
            continue
        if not os.path.exists(fb):
            out.append((f, "missing in the second folder"))
        elif f.endswith(".json"):
            out += diff(json.load(open(fa)), json.load(open(fb)), f)
        elif f.endswith(".npz"):
            x, y = np.load(fa), np.load(fb)
            out += [d for k in sorted(set(x.files) | set(y.files))
                    for d in (diff(x[k], y[k], f"{f}/{k}") if k in x.files and k in y.files
                              else [(f"{f}/{k}", "only in one")])]
    return out


def main(argv):
    if len(argv) != 2:
        sys.exit(__doc__)
    a, b = argv
    found = compare_folders(a, b) if os.path.isdir(a) else compare_logs(a, b)
    for where, what in found:
        print(f"{where}: {what}")
    print("same" if not found else f"{len(found)} difference(s)")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
