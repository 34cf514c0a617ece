"""Bounds of a 12-D search box that keep the attitude loop stable, checked on one task.

    python benchmarks/stable_box.py --preset fast --out docs/bench/stable_box_fast.json

Two parts, one batch: (1) a grid of rotational stiffness Kr and damping Kw (all axes alike) around
the default translational gains, the attitude loop's stable region with the 18 ms motor lag;
(2) --samples random 12-D gain sets, log-uniform in the thesis's box [0.01, 50]^12 and in the
"12d_stable" box (`sim.gains.STABLE_BOUNDS`), with their failure shares and reasons. Writes JSON
(device, versions, the boxes, every cell and sample).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import time

import jax
import numpy as np

import mjx_hexa as mh
from mjx_hexa.learning.runlog import device_info
from mjx_hexa.sim.gains import GAIN_BOUNDS, GAIN_NAMES, STABLE_BOUNDS


def _log_uniform(rng, n, lower, upper):
    lower, upper = np.broadcast_to(lower, (12,)), np.broadcast_to(upper, (12,))
    return lower * (upper / lower) ** rng.uniform(size=(n, 12))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shape", default="circle")
    ap.add_argument("--surface", default="glass")
    ap.add_argument("--preset", default="fast", choices=("reference", "fast"))
    ap.add_argument("--kr", default="0.1,0.3,1,3,6,12,18,25")
    ap.add_argument("--kw", default="0.03,0.1,0.2,0.5,0.8,1.2")
    ap.add_argument("--samples", type=int, default=48)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="results/bench/stable_box.json")
    args = ap.parse_args(argv)
    krs = [float(v) for v in args.kr.split(",")]
    kws = [float(v) for v in args.kw.split(",")]
    cells = [(kr, kw) for kr in krs for kw in kws]
    d = mh.DEFAULT_GAINS
    grid = np.stack([np.r_[d[:3], [kr] * 3, [kw] * 3, d[9:]] for kr, kw in cells])
    rng = np.random.default_rng(args.seed)
    stable = np.asarray(STABLE_BOUNDS, np.float64)
    boxes = {"thesis [0.01, 50]^12": _log_uniform(rng, args.samples, *GAIN_BOUNDS),
             "12d_stable": _log_uniform(rng, args.samples, stable[0], stable[1])}
    gains = np.concatenate([grid, *boxes.values()])
    task = mh.make_task(args.shape, args.surface, preset=args.preset)
    spec = mh.spec_for(task, phases=args.preset)
    t0 = time.perf_counter()
    m = jax.tree_util.tree_map(np.asarray, mh.evaluate(mh.make_scene(), gains, task, spec))
    wall_s = time.perf_counter() - t0

    def row(i):
        return dict(gains=gains[i].tolist(), failed=bool(m.failed[i]),
                    failure_reason=mh.FAILURE_NAMES[int(m.failure_reason[i])],
                    safety_margin=float(m.safety_margin[i]),
                    tracking_error_m=None if m.failed[i] else float(m.tracking_error_m[i]))

    print(f"{args.shape} {args.surface} ({args.preset}); Kr x Kw grid at the default Kt, Kv")
    print("Kr \\ Kw " + " ".join(f"{kw:>13g}" for kw in kws))
    rows = [dict(kr=kr, kw=kw, **row(i)) for i, (kr, kw) in enumerate(cells)]
    for a, kr in enumerate(krs):
        cols = rows[a * len(kws):(a + 1) * len(kws)]
        print(f"{kr:7g} " + " ".join(f"{r['failure_reason'] if r['failed'] else '%.2f cm' % (100 * r['tracking_error_m']):>13}"
                                     for r in cols))
    samples, start = {}, len(cells)
    for name, g in boxes.items():
        rs = [row(i) for i in range(start, start + len(g))]
        start += len(g)
        reasons = collections.Counter(r["failure_reason"] for r in rs if r["failed"])
        samples[name] = dict(failure_share=float(np.mean([r["failed"] for r in rs])), reasons=dict(reasons),
                             rows=rs)
        print(f"{name}: {len(rs)} log-uniform samples, failure share {samples[name]['failure_share']:.2f} "
              f"{dict(reasons)}")
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        cmd = " ".join(sys.argv[1:] if argv is None else argv)
        json.dump(dict(command=f"python benchmarks/stable_box.py {cmd}",
                       task=dict(shape=args.shape, surface=args.surface, preset=args.preset),
                       device=device_info(), mujoco=__import__("mujoco").__version__,
                       episodes=len(gains), wall_s=wall_s, gain_names=list(GAIN_NAMES),
                       stable_bounds=stable.tolist(), thesis_bounds=list(GAIN_BOUNDS),
                       grid=rows, samples=samples), f, indent=1)
    print(f"wrote {args.out} ({len(gains)} episodes, {wall_s:.1f} s)")


if __name__ == "__main__":
    main()
