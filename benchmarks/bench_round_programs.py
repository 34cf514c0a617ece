"""What one program per method would cost to compile, against the driver's one lock-step program:
the hexarotor protocol's later-rounds program (every method's ask, the joint simulation and every
tell, `driver._bo_round`) compiled whole, then each method's ask compiled alone (`driver._ask_batch`
of that method). XLA compiles from scratch every time: the persistent cache is off. Writes JSON
with the device, the versions, the run count and each compile's seconds.

  PYTHONPATH=$PWD python benchmarks/bench_round_programs.py --seeds 1 --out docs/bench/round_programs_cpu.json

Issue 14's "cold compile <= 10 s per program" is missed by the protocol's later-rounds program
(31.5 s on one H200). This measures whether splitting that program by method would meet it: a
method's ask is most of its share of the program. The joint simulation and tells are left out of
the per-method figures.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import time

import jax

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import gp_jax  # noqa: E402
import mjx_hexa as mh  # noqa: E402
from benchmarks.profile_step import device_info, git_state  # noqa: E402
from experiments.hexarotor import run as study  # noqa: E402
from experiments.hexarotor.config import load_config  # noqa: E402
from mjx_hexa.learning import driver  # noqa: E402


def _seconds(fn):
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="experiments/hexarotor/full.toml")
    ap.add_argument("--seeds", type=int, default=1,
                    help="seeds a cell (runs = 8 cells x seeds); the program's size does not depend on it")
    ap.add_argument("--physics", default="fused", choices=list(mh.PHYSICS))
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    if a.seeds < 1:
        ap.error(f"--seeds: must be >= 1, got {a.seeds}")
    jax.config.update("jax_enable_compilation_cache", False)
    cfg = load_config(a.config, {"physics": a.physics, "seeds": a.seeds})
    scene, spec = mh.make_scene(), study.episode_spec(cfg)
    cells, tasks = study.task_grid(cfg)
    methods = study.protocol_methods(cfg, spec)
    _, _, run_tasks, keys = study.runs_for(cfg, cells, tasks, cfg.seeds)
    rows = []
    with gp_jax.float64():
        states = driver._initial_states(methods, keys)
        (_, later), _, _ = driver._lower(methods, (scene, run_tasks), states)
        whole = _seconds(later.compile)
        print(f"all {len(methods)} methods, the later-rounds program: {whole:.2f} s", flush=True)
        for m in methods:
            one = (m,)
            lowered = jax.jit(functools.partial(driver._ask_batch, one)).lower(driver._initial_states(one, keys))
            s = _seconds(lowered.compile)
            rows.append(dict(method=m.name, ask_compile_s=s))
            print(f"  {m.name}: its ask alone {s:.2f} s", flush=True)
    summary = dict(what="the protocol's later-rounds program compiled whole, then each method's ask alone "
                        "(persistent cache off)",
                   command="python " + " ".join([os.path.relpath(__file__)] + (argv or sys.argv[1:])),
                   config=a.config, physics=a.physics, runs=int(keys.shape[0]), methods=[m.name for m in methods],
                   whole_compile_s=whole, per_method=rows,
                   largest_ask_s=max(r["ask_compile_s"] for r in rows),
                   sum_of_asks_s=sum(r["ask_compile_s"] for r in rows),
                   device=device_info(), git=git_state())
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    with open(a.out, "w") as f:
        json.dump(summary, f, indent=1)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
