"""A learn's start with warm caches, with and without the program store: the same `mjx-hexa learn`
in fresh processes, two fresh compilation-cache folders, one for each setting: "traced"
(`MJX_HEXA_PROGRAM_STORE=0`: the executables cached, the round programs traced in every process:
the baseline), "stored" (the program store on, as the entry points run) and "serial" (the store on,
but the later rounds' program compiled before round 0 instead of in a thread beside it:
`driver.BACKGROUND_COMPILE = False`, the driver before 2026-12-25's background compile). First one cold process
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

# setting: (environment, the driver's BACKGROUND_COMPILE). "serial": the store on, the two round
# programs compiled one after the other before round 0 (the driver before 2026-12-25's background
# compile); "stored": as the entry points run
SETTINGS = {"traced": ({"MJX_HEXA_PROGRAM_STORE": "0"}, True), "stored": ({}, True), "serial": ({}, False)}
# `mjx-hexa learn` with the driver's BACKGROUND_COMPILE set first (argv: the flag, then learn's)
LAUNCH = ("import sys, runpy; import mjx_hexa.learning.driver as d; d.BACKGROUND_COMPILE = sys.argv.pop(1) == '1'; "
          "sys.argv[0] = 'mjx-hexa'; runpy.run_module('mjx_hexa.app.cli', run_name='__main__')")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="mjx_hexa/configs/learn_reference.toml")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="passed to `mjx-hexa learn --set` (evaluate.physics is 'fused' unless set)")
    ap.add_argument("--repeats", type=int, default=1, help="warm processes of each kind, alternating")
    ap.add_argument("--settings", default="traced,stored,serial",
                    help=f"which of {list(SETTINGS)}, comma-separated (each with its own cache folder)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    settings = [s for s in a.settings.split(",") if s]
    for s in settings:
        if s not in SETTINGS:
            ap.error(f"--settings: unknown {s!r}; allowed: {list(SETTINGS)}")
    sets = list(a.set)
    if not any(s.startswith("evaluate.physics=") for s in sets):
        sets.append('evaluate.physics="fused"')
    from mjx_hexa.learning.runlog import device_info

    # the project first, then what the caller's PYTHONPATH holds (e.g. a device's wheels in /tmp/site)
    pythonpath = os.pathsep.join([ROOT] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])
    work = tempfile.mkdtemp(prefix="bench_warm_start_")
    order = [("cold", s) for s in settings] + [("warm", s) for _ in range(a.repeats) for s in settings]
    rows = []
    for i, (start, setting) in enumerate(order):
        (env, background), cache = SETTINGS[setting], os.path.join(work, f"cache_{setting}")
        mode, out = f"{start}_{setting}", os.path.join(work, f"run{i}")
        cmd = [sys.executable, "-c", LAUNCH, "1" if background else "0", "learn", "-c", a.config, "-q",
               "--set", f'run.out="{out}"'] + [x for s in sets for x in ("--set", s)]
        t0 = time.perf_counter()
        p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True,
                           env=dict(os.environ, JAX_COMPILATION_CACHE_DIR=cache, PYTHONPATH=pythonpath, **env))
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
    summary = dict(what="mjx-hexa learn started cold, then warm: without the program store (traced), with it "
                        "(stored), and with it but the round programs compiled one after the other (serial)",
                   config=a.config, sets=sets, device=device_info(), rows=rows, same_best_gains=same)
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    with open(a.out, "w") as f:
        json.dump(summary, f, indent=1)
    print(f"same best gains in every process: {same}; wrote {a.out}")
    if not same:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
