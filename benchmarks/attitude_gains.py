"""Which rotational gains stay stable at the converged solver setting? A grid of rotational stiffness
Kr and damping Kw (all three axes alike) around the expert translational gains, on one task.

    python benchmarks/attitude_gains.py --shape square --surface silver --preset reference

Prints E_t, the failure reason and the saturation share per cell, and the angular-rate loop's
bandwidth Kw / J^2 (1/s, source parameterisation) against the motor lag; writes JSON to --out.
"""

from __future__ import annotations

import argparse
import json
import os

import jax
import numpy as np

import mjx_hexa as mh


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shape", default="square")
    ap.add_argument("--surface", default="silver")
    ap.add_argument("--preset", default="fast", choices=("reference", "fast"))
    ap.add_argument("--kr", default="3,6,12,25,50")
    ap.add_argument("--kw", default="0.5,0.8,1.5,3,6")
    ap.add_argument("--out", default="results/bench/attitude_gains.json")
    args = ap.parse_args(argv)
    krs = [float(v) for v in args.kr.split(",")]
    kws = [float(v) for v in args.kw.split(",")]
    cells = [(kr, kw) for kr in krs for kw in kws]
    gains = np.stack([np.r_[mh.EXPERT_GAINS[:3], [kr] * 3, [kw] * 3, mh.EXPERT_GAINS[9:]] for kr, kw in cells])
    task = mh.make_task(args.shape, args.surface, preset=args.preset)
    spec = mh.spec_for(task, phases=args.preset)
    params = mh.HexaParams()
    m = jax.tree_util.tree_map(np.asarray, mh.evaluate(mh.make_scene(params), gains, task, spec))
    j_min = min(params.airframe_inertia_kgm2)
    rows = []
    print(f"{args.shape} {args.surface} ({args.preset}), solver iterations {params.solver_iterations}")
    print("   Kr    Kw  rate bw (1/s)  bw*tau  E_t (cm)  saturation  result")
    for i, (kr, kw) in enumerate(cells):
        bw = kw / j_min**2  # Kw_phys / J = (Kw / J) / J
        r = dict(kr=kr, kw=kw, rate_bandwidth_per_s=bw, bandwidth_times_motor_lag=bw * params.motor_time_constant_s,
                 tracking_error_m=float(m.tracking_error_m[i]), failed=bool(m.failed[i]),
                 failure_reason=mh.FAILURE_NAMES[int(m.failure_reason[i])],
                 saturation_fraction=float(m.saturation_fraction[i]), reward=float(m.reward[i]))
        rows.append(r)
        print(f"{kr:5.1f} {kw:5.2f} {bw:14.0f} {r['bandwidth_times_motor_lag']:7.2f} "
              f"{100 * r['tracking_error_m']:9.2f} {r['saturation_fraction']:11.3f}  {r['failure_reason']}")
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(dict(task=dict(shape=args.shape, surface=args.surface, preset=args.preset),
                       solver_iterations=params.solver_iterations, expert=mh.EXPERT_GAINS.tolist(),
                       rows=rows), f, indent=1)


if __name__ == "__main__":
    main()
