"""The fused step against `mjx.step` on profile_step.py's check set (8 gain vectors, 2,250 control
steps of the fast silver circle, 3 failure kinds), in float64 and float32, beside the spread of
MJX itself (float32 against float64, 4 against 20 Newton iterations): the largest tip distance
before the first failure of either run, and whether the failure reasons agree. Writes JSON.

  PYTHONPATH=$PWD JAX_PLATFORMS=cpu python benchmarks/fused_check.py --out docs/bench/fused_check_cpu.json
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import mjx_hexa as mh  # noqa: E402
from benchmarks.profile_step import (  # noqa: E402
    check_gains,
    check_task_spec,
    device_info,
    git_state,
    trajectory_difference,
    write_doc,
)

# (name, dtype, solver iterations, physics)
RUNS = (("mjx32", jnp.float32, 4, "mjx"), ("mjx64", jnp.float64, 4, "mjx"), ("mjx64_it20", jnp.float64, 20, "mjx"),
        ("fused64", jnp.float64, 4, "fused"), ("fused32", jnp.float32, 4, "fused"))
PAIRS = (("mjx64", "fused64"), ("mjx64_it20", "fused64"), ("mjx64", "mjx64_it20"), ("mjx32", "mjx64"),
         ("fused32", "fused64"), ("mjx32", "fused32"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    task, spec = check_task_spec()
    gains = check_gains()
    runs = {}
    for name, dtype, iterations, physics in RUNS:
        with jax.enable_x64(dtype == jnp.float64):  # a float64 scene is made and used in 64-bit mode
            scene = mh.make_scene(dataclasses.replace(mh.HexaParams(), solver_iterations=iterations), dtype)
            m = mh.evaluate(scene, gains, task, spec, mh.RolloutOptions(physics=physics), num_devices=1)
            runs[name] = jax.tree_util.tree_map(np.asarray, m)
    dt = mh.HexaParams().timestep_s
    pairs = []
    for x, y in PAIRS:
        r = dict(a=x, b=y, **trajectory_difference(runs[x], runs[y], dt),
                 tracking_error_m_a=runs[x].tracking_error_m.tolist(),
                 tracking_error_m_b=runs[y].tracking_error_m.tolist())
        print(f"{x:11s} vs {y:11s} max tip difference {r['max_tip_difference_m']:.3g} m, "
              f"same failure reasons {r['same_failure_reasons']}", flush=True)
        pairs.append(r)
    write_doc(a.out, dict(what=__doc__.split("\n\n")[0], command="python " + " ".join(sys.argv),
                          device=device_info(), git=git_state(), pairs=pairs))


if __name__ == "__main__":
    main()
