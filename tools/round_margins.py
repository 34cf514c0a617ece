"""The safety margins the objective reported (what the safe learner's margin GP learns, before any
SafeSearchConfig.failed_margin_floor) in a study phase's stored rounds (out/rounds/<phase>/, `learning.runlog.RoundLog`), per method, split into safe and failed
episodes, with when the failed ones failed. Reads the round files only (no config, no simulator),
so it works on a phase in flight or cut short.

  python tools/round_margins.py results/hexarotor/full_batch_safe/rounds/batch-q16-12d_stable \\
      [--out margins.json]

Prints JSON: per method the episodes, the failed share, quantiles (0, 5, 25, 50, 75, 95, 100 %) of
the margin of safe and of failed episodes, of a failed episode's failure time in seconds, and (for
rounds that hold it) of the onset force (`Metrics.onset_force_n`) of safe and of failed episodes.
A margin that sits near +m for safe and near -m for failed episodes is close to a binary label:
a GP regression on it has no slope to follow towards the edge of the safe set.
"""

import argparse
import json
import os
import sys

import numpy as np

from mjx_hexa.learning import runlog

QUANTILES = (0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0)


def _quantiles(a):
    return [float(v) for v in np.quantile(a, QUANTILES)] if len(a) else None


def summarise(folder: str) -> dict:
    meta_path = os.path.join(folder, "meta.json")
    if not os.path.exists(meta_path):
        raise ValueError(f"{folder}: no meta.json (not a RoundLog folder)")
    with open(meta_path) as f:
        meta = json.load(f)
    store = runlog.RoundLog(folder, meta)
    history = store.history()
    if not history:
        raise ValueError(f"{folder}: no round files")
    out = dict(folder=folder, rounds=int(history[0][2].max()) + 1, quantiles=list(QUANTILES), methods={})
    for name, (_, obs, _) in zip(meta["methods"], history):
        for field in ("safety_margin", "failure_time_s"):
            if field not in obs.aux:
                raise ValueError(f"{folder}: method {name!r} stored no aux {field!r}")
        margin, failed = obs.aux["safety_margin"].ravel(), np.asarray(obs.failed, bool).ravel()
        row = dict(episodes=int(margin.size), failed_share=float(failed.mean()),
                   margin_safe=_quantiles(margin[~failed]), margin_failed=_quantiles(margin[failed]),
                   failure_time_s=_quantiles(obs.aux["failure_time_s"].ravel()[failed]))
        if "onset_force_n" in obs.aux:  # rounds stored since the rollout reports it
            onset = obs.aux["onset_force_n"].ravel()
            row.update(onset_force_n_safe=_quantiles(onset[~failed]), onset_force_n_failed=_quantiles(onset[failed]))
        out["methods"][name] = row
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folder", help="a phase's rounds folder: <study out>/rounds/<phase>")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)
    try:
        text = json.dumps(summarise(args.folder), indent=1)
    except (ValueError, OSError) as e:
        print(f"round_margins: {e}", file=sys.stderr)
        return 2
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
