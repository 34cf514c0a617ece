"""`make demo`: default against expert-intuition gains on circle and square over the four surfaces,
one MJX batch; prints reward and tracking error and writes a PNG of the drawn shapes."""

from __future__ import annotations

import argparse
import os
import time

import jax
import numpy as np

import mjx_hexa as mh
from mjx_hexa.app import compile_cache
from mjx_hexa.app.plots import plot_drawn_shapes, surface_label


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--preset", choices=("reference", "fast"), default="reference",
                    help="reference: r = 1 m, v = 0.2 m/s (SPEC); fast: r = 0.15 m, v = 0.3 m/s")
    ap.add_argument("--out", default="results/demo")
    args = ap.parse_args(argv)
    compile_cache.enable()
    os.makedirs(args.out, exist_ok=True)

    surfaces = list(mh.FRICTION_PRESETS)
    cells = [(shape, s) for shape in ("circle", "square") for s in surfaces]
    gain_sets = {"default": mh.DEFAULT_GAINS, "expert": mh.EXPERT_GAINS}
    tasks = mh.stack_tasks([mh.make_task(sh, s, preset=args.preset) for sh, s in cells] * len(gain_sets))
    gains = np.concatenate([np.tile(g, (len(cells), 1)) for g in gain_sets.values()])
    spec = mh.spec_for(tasks, phases="reference" if args.preset == "reference" else "fast",
                       record_every=25)
    scene = mh.make_scene()
    print(f"{len(gains)} episodes of {spec.num_control_steps(scene.params.timestep_s)} steps at 500 Hz on "
          f"{jax.devices()[0].platform} (first call compiles)...", flush=True)
    t0 = time.perf_counter()
    m = jax.tree_util.tree_map(np.asarray, mh.evaluate(scene, gains, tasks, spec))
    print(f"done in {time.perf_counter() - t0:.1f} s\n")

    n = len(cells)
    print(f"{'shape':7s} {'surface':9s} | {'reward':>8s} {'E_t (cm)':>9s} | {'reward':>8s} {'E_t (cm)':>9s}")
    print(f"{'':17s} | {'default gains':^18s} | {'expert gains':^18s}")
    for i, (sh, s) in enumerate(cells):
        row = []
        for k in range(len(gain_sets)):
            j = k * n + i
            flag = "" if not m.failed[j] else f" [{mh.FAILURE_NAMES[int(m.failure_reason[j])]}]"
            row.append(f"{m.reward[j]:8.2f} {100 * m.tracking_error_m[j]:9.2f}{flag}")
        print(f"{sh:7s} {s:9s} | " + " | ".join(row))

    panels = []
    for r, shape in enumerate(("circle", "square")):
        row = []
        for c, s in enumerate(surfaces):
            i = r * len(surfaces) + c
            tr = m.trace
            row.append(dict(title=f"{shape}, {surface_label(mh.FRICTION_PRESETS[s])}",
                            surface=tr["surface_pos"][i], tracing=tr["tracing"][i],
                            tools=[(name, tr["tool_pos"][k * n + i], float(m.tracking_error_m[k * n + i]))
                                   for k, name in enumerate(gain_sets)]))
        panels.append(row)
    path = plot_drawn_shapes(panels, os.path.join(args.out, "drawn_shapes.png"),
                             title=f"Default vs expert gains, {args.preset} task (tool path on the wall)")
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
