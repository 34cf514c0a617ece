"""XLA's CPU code generator with and without its fusion emitters (`compile_cache.CPU_FLAG`): the
compile time and the wall time of `evaluate` at small batches, and whole `mjx-hexa learn` runs,
each setting in its own fresh process with the persistent cache off. Writes JSON.

  JAX_PLATFORMS=cpu python benchmarks/bench_cpu_codegen.py --out docs/bench/cpu_codegen.json
  JAX_PLATFORMS=cpu python benchmarks/bench_cpu_codegen.py --processes 0 \
      --learn-configs mjx_hexa/configs/learn_reference.toml --out docs/bench/cpu_codegen_learn_reference.json

"emitters" is XLA's default (`--xla_cpu_use_fusion_emitters=true`), "no_emitters" what the entry
points use. The two settings alternate, `--processes` fresh processes each, so that a change in
the machine's load hits both; the table gives each setting's best and median over its processes
and the ratio of each pair of processes that ran one after the other. The results of the two
settings are compared (rewards, failure flags, the learn runs' logged rewards, failed episodes and
best gains).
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

# Attitude gains at the top of the box: the episode fails (tests/sim/test_rollout.py).
DESTABILISING = [6, 6, 6, 50, 50, 50, 50, 50, 50, 8, 8, 8]
SETTINGS = {"emitters": "--xla_cpu_use_fusion_emitters=true",
            "no_emitters": "--xla_cpu_use_fusion_emitters=false"}


def child(batches: list[int], repeats: int) -> dict:
    """In this process (XLA_FLAGS set by the parent): evaluate's compile and call times."""
    import jax
    import numpy as np

    import mjx_hexa as mh
    from benchmarks.bench_small_batch import episodes, gains_for, time_mjx

    compile_s = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda e, s, **k: compile_s.append(s) if e.endswith("backend_compile_duration") else None)
    scene = mh.make_scene()
    rows = []
    for name, (task, spec) in episodes().items():
        for b in batches:
            before = len(compile_s)
            r = time_mjx(scene, task, spec, b, repeats)
            g = gains_for(b)
            if b > 1:  # one gain set that fails, so that the failure flags are compared too
                g[-1] = DESTABILISING
            m = mh.evaluate(scene, g, task, spec)
            r.update(episode=name, compile_s=sum(compile_s[before:]),
                     reward=[float(v) for v in np.asarray(m.reward)],
                     failed_flags=[bool(v) for v in np.asarray(m.failed)])
            rows.append(r)
    return dict(xla_flags=os.environ.get("XLA_FLAGS", ""), rows=rows)


def run_child(flags: str, batches: str, repeats: int) -> dict:
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu", JAX_ENABLE_COMPILATION_CACHE="false")
    p = subprocess.run([sys.executable, os.path.abspath(__file__), "--child", "--batches", batches,
                        "--repeats", str(repeats)], env=env, capture_output=True, text=True, cwd=ROOT)
    if p.returncode != 0:
        raise RuntimeError(p.stderr[-3000:])
    return json.loads(p.stdout.strip().splitlines()[-1])


def run_learn(flags: str, config: str) -> dict:
    """One `mjx-hexa learn` in a fresh process, persistent cache off."""
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR="")
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, "-m", "mjx_hexa", "learn", "-c", config, "--out", out, "-q",
                            "--progress", "never"], env=env, capture_output=True, text=True, cwd=ROOT)
        wall = time.perf_counter() - t0
        if p.returncode != 0:
            raise RuntimeError(p.stderr[-3000:])
        with open(os.path.join(out, "result.json")) as f:
            res = json.load(f)
    import mjx_hexa as mh

    return dict(config=config, xla_flags=flags, wall_s=wall, y=res["y"], best_x=res["best_x"],
                best_tracking_error_m=res.get("best_tracking_error_m"),
                failed_episodes=[i for i, v in enumerate(res["y"]) if v == mh.FAILURE_REWARD])


def compare(a: list[float], b: list[float]) -> dict:
    import numpy as np

    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        raise ValueError(f"cannot compare results of shapes {a.shape} and {b.shape}")
    return dict(identical=bool(np.array_equal(a, b)),
                max_abs_difference=float(np.max(np.abs(a - b))) if a.size else 0.0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batches", default="1,8,64")
    ap.add_argument("--repeats", type=int, default=3, help="timed calls per batch in each process")
    ap.add_argument("--processes", type=int, default=2, help="fresh processes per setting (alternating)")
    ap.add_argument("--learn-configs", default="mjx_hexa/configs/learn_fast.toml",
                    help="comma-separated; '' for none")
    ap.add_argument("--out", default="docs/bench/cpu_codegen.json")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        print(json.dumps(child([int(b) for b in a.batches.split(",")], a.repeats)))
        return

    from benchmarks.profile_step import device_info, git_state, write_doc

    load_at_start = os.getloadavg()
    evals = {k: [] for k in SETTINGS}
    learns = {k: [] for k in SETTINGS}
    for i in range(a.processes):
        for name, flags in SETTINGS.items():
            evals[name].append(run_child(flags, a.batches, a.repeats))
            for r in evals[name][-1]["rows"]:
                print(f"[{i}] {name:11s} {r['episode']:9s} B={r['batch']:3d} compile {r['compile_s']:5.2f} s "
                      f"call {r['call_s']:6.3f} s ({r['per_step_us']:6.1f} us per batched step)", flush=True)
    configs = [c for c in a.learn_configs.split(",") if c]
    for config in configs:
        for name, flags in SETTINGS.items():
            learns[name].append(run_learn(flags, config))
            print(f"learn {config} {name}: {learns[name][-1]['wall_s']:.1f} s", flush=True)

    import numpy as np

    def rows_of(name, episode, batch):
        """The row of (episode, batch) in each process of one setting, in run order."""
        return [next(r for r in p["rows"] if r["episode"] == episode and r["batch"] == batch)
                for p in evals[name]]

    table = []
    for r in (evals["emitters"][0]["rows"] if a.processes else []):
        ep, b = r["episode"], r["batch"]
        on, off = rows_of("emitters", ep, b), rows_of("no_emitters", ep, b)
        row = dict(episode=ep, batch=b, steps_per_episode=r["steps_per_episode"],
                   failed_episodes={"emitters": int(sum(on[0]["failed_flags"])),
                                    "no_emitters": int(sum(off[0]["failed_flags"]))},
                   same_failed_flags=on[0]["failed_flags"] == off[0]["failed_flags"],
                   reward=compare(on[0]["reward"], off[0]["reward"]))
        for name, rows in (("emitters", on), ("no_emitters", off)):
            row[name] = {f"{k}_{stat}": float(fn([x[k] for x in rows]))
                         for k in ("compile_s", "call_s", "per_step_us")
                         for stat, fn in (("min", np.min), ("median", np.median))}
        # Process i of one setting against process i of the other (they ran one after the other).
        for k in ("call_s", "compile_s"):
            row[f"{k.split('_')[0]}_ratio_per_process"] = [x[k] / y[k] for x, y in zip(on, off)]
        table.append(row)
        print(f"{ep:9s} B={b:3d}: default/off per process: call "
              + ", ".join(f"{v:.2f}x" for v in row["call_ratio_per_process"]) + "; compile "
              + ", ".join(f"{v:.2f}x" for v in row["compile_ratio_per_process"])
              + f"; failed {row['failed_episodes']}; rewards {row['reward']}", flush=True)
    learn_rows = [dict(config=e["config"], emitters_wall_s=e["wall_s"], no_emitters_wall_s=n["wall_s"],
                       ratio=e["wall_s"] / n["wall_s"], logged_rewards=compare(e["y"], n["y"]),
                       same_best_x=e["best_x"] == n["best_x"],
                       failed_episodes={"emitters": e["failed_episodes"], "no_emitters": n["failed_episodes"]})
                  for e, n in zip(learns["emitters"], learns["no_emitters"])]
    for procs in evals.values():  # the comparison is in `table`; keep the timings, not the raw rewards
        for proc in procs:
            for r in proc["rows"]:
                r.pop("reward"), r.pop("failed_flags")
    doc = dict(command="python " + " ".join([os.path.relpath(__file__, ROOT)] + (argv if argv is not None else sys.argv[1:])),
               device=device_info(), git=git_state(), settings=SETTINGS,
               load_average_at_start=load_at_start, load_average_at_end=os.getloadavg(),
               table=table, learn=learn_rows, processes=evals, learn_runs=learns)
    write_doc(a.out, doc)


if __name__ == "__main__":
    main()
