"""Where the failures and the improvements lie around the default gains: episodes at random points of
a box (log coordinates) centred on the default gains, with each learned gain's correlation with the
safety margin and with E_t. It explains what the safe learner meets (docs/study_hexarotor.md).

    python benchmarks/margin_probe.py --shape circle --surface glass --box-frac 0.4 --points 128 \\
        --out docs/bench/margin_probe_fast_cpu.json

Writes JSON: device, versions, settings, per point its offset from the default (unit cube of the
log gains), failure flag and reason, safety margin and E_t; per gain the correlations; the share of
points that failed and of those that halve the default's E_t; which failure check binds (sets the
episode margin) at the safe points, and their margin's quantiles.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

import mjx_hexa as mh
from gp_jax.coordinates import log_from_unit, log_to_unit
from mjx_hexa.learning.runlog import device_info
from mjx_hexa.sim.failure import MARGIN_NAMES
from mjx_hexa.sim.gains import search_space


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shape", default="circle")
    ap.add_argument("--surface", default="glass")
    ap.add_argument("--preset", default="fast", choices=("reference", "fast"))
    ap.add_argument("--space", default="4d")
    ap.add_argument("--box-frac", type=float, default=0.4, help="side of the box, fraction of the log-gain cube")
    ap.add_argument("--points", type=int, default=128, help="episodes (the first is the default gains)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="results/bench/margin_probe.json")
    a = ap.parse_args(argv)
    if not 0 < a.box_frac <= 1 or a.points < 8:
        ap.error("--box-frac must be in (0, 1] and --points >= 8")
    task = mh.make_task(a.shape, a.surface, preset=a.preset)
    space = search_space(a.space)
    spec = mh.spec_for(task, phases=a.preset)
    bounds = np.stack(space.lower_upper())
    rng = np.random.default_rng(a.seed)
    with jax.enable_x64(True):  # the log-coordinate maps are float64
        u0 = np.asarray(log_to_unit(np.clip(space.project(mh.DEFAULT_GAINS), *bounds), bounds))
        U = np.clip(u0 + (rng.uniform(size=(a.points, space.dim)) - 0.5) * a.box_frac, 0.0, 1.0)
        U[0] = u0
        X = np.asarray(log_from_unit(U, bounds))
    scene = mh.make_scene()
    # one batch of the study objective's episodes: its figures, each check's margin (which one binds at a
    # safe point) and the mean normal force over the slide's first second (Metrics.onset_force_n,
    # a candidate precursor of the contact loss that fails most episodes)
    m = jax.tree_util.tree_map(np.asarray, mh.evaluate(
        scene, np.asarray(space.expand(jnp.asarray(X))), mh.broadcast_task(task, a.points), spec,
        learned_mask=space.learned_mask()))
    failed, margin, e_t, reason = m.failed, m.safety_margin, m.tracking_error_m, m.failure_reason
    per_check = np.stack([m.margins[k] for k in MARGIN_NAMES])
    onset_force = m.onset_force_n
    D = U - u0
    ok = ~failed
    binding = np.asarray(MARGIN_NAMES)[np.argmin(per_check, 0)]
    corr = {name: dict(with_margin=float(np.corrcoef(D[:, j], margin)[0, 1]),
                       with_tracking_error_of_safe_points=float(np.corrcoef(D[ok, j], e_t[ok])[0, 1]))
            for j, name in enumerate(space.names)}
    halved = ok & (e_t <= e_t[0] / 2)
    out = dict(command="python benchmarks/margin_probe.py " + " ".join(sys.argv[1:] if argv is None else argv),
               device=device_info(), mujoco=__import__("mujoco").__version__,
               task=dict(shape=a.shape, surface=a.surface, preset=a.preset), space=a.space, names=space.names,
               box_frac=a.box_frac, points=a.points, seed=a.seed, default_unit=u0.tolist(),
               default_tracking_error_m=float(e_t[0]), default_margin=float(margin[0]),
               failed_share=float(failed.mean()),
               failure_reasons={mh.FAILURE_NAMES[int(c)]: int(np.sum(reason[failed] == c))
                                for c in np.unique(reason[failed])},
               halved_share=float(halved.mean()), correlations=corr,
               onset_force_n=dict(  # the precursor above, safe against failed points
                   safe_quantiles_0_5_25_50=np.quantile(onset_force[~failed], [0, 0.05, 0.25, 0.5]).round(4).tolist()
                   if (~failed).any() else None,
                   failed_max=float(onset_force[failed].max()) if failed.any() else None,
                   safe_at_or_below_failed_max=int(np.sum(onset_force[~failed] <= onset_force[failed].max()))
                   if failed.any() else None),
               binding_check_of_safe_points={k: int(np.sum(binding[ok] == k)) for k in MARGIN_NAMES},
               margin_of_safe_points_quantiles_5_25_50_75_95=np.quantile(margin[ok], [0.05, 0.25, 0.5, 0.75, 0.95]
                                                                        ).round(4).tolist() if ok.any() else None,
               points_data=dict(offset_unit=np.round(D, 4).tolist(), failed=failed.tolist(),
                                margin=np.round(margin, 4).tolist(),
                                onset_force_n=np.round(onset_force, 4).tolist(),
                                margin_per_check={k: np.round(per_check[i], 4).tolist() for i, k in enumerate(MARGIN_NAMES)},
                                tracking_error_m=[None if not np.isfinite(v) else round(float(v), 5) for v in e_t]))
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    with open(a.out, "w") as f:
        json.dump(out, f, indent=1)
    for name, c in corr.items():
        print(f"{name:8s} corr(offset, margin) {c['with_margin']:+.2f}   corr(offset, E_t of safe points) "
              f"{c['with_tracking_error_of_safe_points']:+.2f}")
    print(f"binding check of the safe points: {out['binding_check_of_safe_points']}")
    print(f"failed {100 * out['failed_share']:.1f} % {out['failure_reasons']}, safe and halving the default's "
          f"E_t ({100 * e_t[0]:.2f} cm) {100 * out['halved_share']:.1f} %; wrote {a.out}")


if __name__ == "__main__":
    main()
