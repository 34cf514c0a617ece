"""A learn's start with warm caches, with and without the program store: the same `mjx-hexa learn`
in fresh processes, two fresh compilation-cache folders, one for each setting: "traced"
(`MJX_HEXA_PROGRAM_STORE=0`: the executables cached, the round programs traced in every process:
the baseline) and "stored" (the program store on, as the entry points run). First one cold process
of each, then `--repeats` warm ones of each, alternating. Writes JSON with each process's
`compile_s` (the driver's preparation: initial states, round programs, executables), its run time
and wall time, the device and versions.

  PYTHONPATH=$PWD python benchmarks/bench_warm_start.py --repeats 2 --out docs/bench/warm_start_cpu.json
  PYTHONPATH=$PWD python benchmarks/bench_warm_start.py --set evaluate.cpu_max_batch=0 --out ...

The learned gains must be the same in every process (the stored programs are the traced ones).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

SETTINGS = {"traced": {"MJX_HEXA_PROGRAM_STORE": "0"}, "stored": {}}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="mjx_hexa/configs/learn_reference.toml")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="passed to `mjx-hexa learn --set` (evaluate.physics is 'fused' unless set)")
    ap.add_argument("--repeats", type=int, default=1, help="warm processes of each kind, alternating")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    sets = list(a.set)
    if not any(s.startswith("evaluate.physics=") for s in sets):
        sets.append('evaluate.physics="fused"')
    from mjx_hexa.learning.runlog import device_info

    work = tempfile.mkdtemp(prefix="bench_warm_start_")
    order = [("cold", s) for s in SETTINGS] + [("warm", s) for _ in range(a.repeats) for s in SETTINGS]
    rows = []
    for i, (start, setting) in enumerate(order):
        mode, env, cache = f"{start}_{setting}", SETTINGS[setting], os.path.join(work, f"cache_{setting}")
        out = os.path.join(work, f"run{i}")
        cmd = [sys.executable, "-m", "mjx_hexa.app.cli", "learn", "-c", a.config, "-q",
               "--set", f'run.out="{out}"'] + [x for s in sets for x in ("--set", s)]
        t0 = time.perf_counter()
        p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True,
                           env=dict(os.environ, JAX_COMPILATION_CACHE_DIR=cache, PYTHONPATH=ROOT, **env))
        wall = time.perf_counter() - t0
        if p.returncode != 0:
            raise SystemExit(f"{mode}: mjx-hexa learn failed ({p.returncode}):\n{p.stderr[-3000:]}")
        with open(os.path.join(out, "result.json")) as f:
            res = json.load(f)
        rows.append(dict(mode=mode, start=start, setting=setting, programs=res.get("programs"), compile_s=res["compile_s"], compile_parts=res.get("compile_parts"), run_s=res["run_s"], learn_wall_s=res["wall_s"],
                         process_wall_s=wall, best_gains=res["best_gains"], best_reward=res["best_reward"],
                         device=res["device"]))
        print(f"{mode:12s} compile_s {res['compile_s']:6.2f}  run_s {res['run_s']:6.2f}  process {wall:6.2f} s"
              f"  programs {res.get('programs')}", flush=True)
    same = all(r["best_gains"] == rows[0]["best_gains"] for r in rows)
    summary = dict(what="mjx-hexa learn started cold, then warm, without (traced) and with (stored) the program store",
                   config=a.config, sets=sets, device=device_info(), rows=rows, same_best_gains=same)
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    with open(a.out, "w") as f:
        json.dump(summary, f, indent=1)
    print(f"same best gains in every process: {same}; wrote {a.out}")
    if not same:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
