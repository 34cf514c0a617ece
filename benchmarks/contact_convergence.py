"""Does the sliding contact converge? Default gains on the 8 reference tasks at several solver settings.

    python benchmarks/contact_convergence.py                      # iterations 1, 2, 4, 10
    python benchmarks/contact_convergence.py --iterations 1,4 --preset fast

For each Newton iteration count (HexaParams.solver_iterations) it simulates the default gains on
circle and square over the four surfaces and reports E_t, the solver's mean and peak normal force while
tracing (unfiltered), the share of traced steps in contact, and the failure flags; beside them the
press force the spring commands (Kt_xx / m * Delta) and a first-principles E_t of the circle
(`mjx_hexa.sim.reference.circle_tracking_error_estimate_m`).
The chosen setting is the smallest iteration count whose E_t and mean force agree with the largest
count's to `--tol` (relative) on every task. Writes JSON (with device and versions) to --out.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import mujoco
import numpy as np

import mjx_hexa as mh
from mjx_hexa.sim.reference import circle_tracking_error_estimate_m


def press_force_n(gains, params: mh.HexaParams, depth_m: float) -> float:
    """Normal force of the translational spring at the command depth: Kt_xx / m * Delta (N)."""
    return float(gains[0]) / params.total_mass_kg * depth_m


def run(iterations, preset, record_every=50):
    cells = [(sh, s) for sh in ("circle", "square") for s in mh.FRICTION_PRESETS]
    tasks = [mh.make_task(sh, s, preset=preset) for sh, s in cells]
    batch = mh.stack_tasks(tasks)
    spec = mh.spec_for(batch, phases=preset)
    gains = np.stack([mh.DEFAULT_GAINS] * len(cells))
    rows = []
    for it in iterations:
        params = mh.HexaParams(solver_iterations=it)
        scene = mh.make_scene(params)
        t0 = time.perf_counter()
        m = jax.tree_util.tree_map(np.asarray, mh.evaluate(scene, gains, batch, spec))
        wall = time.perf_counter() - t0
        for i, (sh, s) in enumerate(cells):
            rows.append(dict(
                iterations=it, shape=sh, surface=s, friction=float(tasks[i].friction),
                tracking_error_m=float(m.tracking_error_m[i]),
                mean_normal_force_n=float(m.mean_contact_force_n[i]),
                peak_normal_force_n=float(m.peak_contact_force_n[i]),
                contact_fraction=float(m.contact_fraction[i]), max_gap_m=float(m.max_gap_m[i]),
                failed=bool(m.failed[i]),
                failure_reason=mh.FAILURE_NAMES[int(m.failure_reason[i])],
                press_force_n=press_force_n(gains[i], params, float(tasks[i].depth_m)),
                estimate_tracking_error_m=(circle_tracking_error_estimate_m(gains[i], tasks[i], params)
                                           if sh == "circle" else None)))
        print(f"iterations {it:3d}: {len(cells)} episodes in {wall:.1f} s (compile included)",
              flush=True)
    return cells, spec, rows


def choose(rows, iterations, tol):
    ref = max(iterations)
    by = {(r["iterations"], r["shape"], r["surface"]): r for r in rows}
    for it in sorted(iterations):
        ok = True
        for (i, sh, s), r in by.items():
            if i != it:
                continue
            rr = by[(ref, sh, s)]
            for k in ("tracking_error_m", "mean_normal_force_n"):
                if not (abs(r[k] - rr[k]) <= tol * abs(rr[k])):
                    ok = False
        if ok:
            return it
    return ref


def table(rows) -> str:
    lines = ["| iterations | task | E_t (m) | estimate (m) | mean F_n (N) | press force (N) | peak F_n (N) "
             "| contact fraction | max gap (mm) | failed |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        est = f"{r['estimate_tracking_error_m']:.4f}" if r["estimate_tracking_error_m"] else ""
        lines.append(f"| {r['iterations']} | {r['shape']} {r['surface']} | {r['tracking_error_m']:.4f} | "
                     f"{est} | {r['mean_normal_force_n']:.3f} | {r['press_force_n']:.3f} | "
                     f"{r['peak_normal_force_n']:.2f} | {r['contact_fraction']:.3f} | {1e3 * r['max_gap_m']:.2f} | "
                     f"{r['failure_reason'] if r['failed'] else 'no'} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--iterations", default="1,2,4,10", help="comma-separated Newton iteration counts")
    ap.add_argument("--preset", default="reference", choices=("reference", "fast"))
    ap.add_argument("--tol", type=float, default=0.01, help="relative agreement with the largest count")
    ap.add_argument("--out", default="results/bench/contact_convergence.json")
    args = ap.parse_args(argv)
    its = [int(v) for v in args.iterations.split(",")]
    cells, spec, rows = run(its, args.preset)
    chosen = choose(rows, its, args.tol)
    d = jax.devices()[0]
    res = dict(preset=args.preset, gains="default", iterations=its, tol=args.tol, chosen_iterations=chosen,
               episode_steps=spec.num_control_steps(0.002), rows=rows,
               device=dict(platform=d.platform, kind=getattr(d, "device_kind", str(d)),
                           jax=jax.__version__, mujoco=mujoco.__version__,
                           python=platform.python_version()))
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(res, f, indent=1)
    print(table(rows))
    print(f"\nsmallest iteration count within {100 * args.tol:.0f} % of {max(its)} iterations "
          f"(E_t and mean force, every task): {chosen}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
