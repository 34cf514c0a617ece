"""The probes of issue 15 (one writer per run, clean interrupts, no silent wrong results, output
folders, README commands), run against one source checkout; writes what each probe saw as JSON.

  python docs/reliability_probes.py --src /tmp/before --out docs/results/reliability/before.json
  python docs/reliability_probes.py --src . --out docs/results/reliability/after.json
  python docs/reliability_probes.py --table docs/results/reliability/before.json \\
      docs/results/reliability/after.json        # the table of docs/reliability.md

Every command runs as a subprocess with PYTHONPATH=--src on the CPU, in a fresh temporary working
folder (so default output folders land there). docs/reliability.md tabulates the two JSON files.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time

PY = sys.executable
# A hexarotor study small enough for a probe: one cell, one seed, a sequential BO of 30 rounds.
TINY_STUDY = """name = "tiny"
preset = "fast"
shapes = ["circle"]
surfaces = ["glass"]
batch_surfaces = ["glass"]
seeds = 1
budget = 8
n_init = 3
fit_restarts = 1
fit_steps = 10
num_raw_samples = 64
num_restarts = 1
num_steps = 5
num_samples_per_box = 16
num_restarts_per_box = 1
batch_q = [1]
batch_rounds = [30]
"""


class Ctx:
    def __init__(self, src, work):
        self.src = os.path.abspath(src)
        self.work = work
        self.tiny = os.path.join(self.src, "mjx_hexa", "configs", "tiny.toml")
        self.small = os.path.join(self.src, "experiments", "hexarotor", "small.toml")
        self.env = dict(os.environ, PYTHONPATH=self.src, JAX_PLATFORMS="cpu", CI="true")
        self.env.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(self.src, ".jax_cache"))
        self.env.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
        self.env.pop("MJX_HEXA_TEST_DELAY_S", None)
        self.env.pop("MUJOCO_GL", None)
        self._ref = None

    def folder(self, name):
        path = os.path.join(self.work, name)
        os.makedirs(path, exist_ok=True)
        return path

    def cmd(self, *args):
        return [PY, "-m", "mjx_hexa", *args]

    def study_cmd(self, *args):
        """The hexarotor study through its module (the form both checkouts have; `mjx-hexa study`
        went away when the library stopped importing the studies)."""
        return [PY, "-m", "experiments.hexarotor.run", *args]

    def environ(self, **extra):
        return {**self.env, **extra}

    def reference(self):
        """An uninterrupted tiny learn run (the histories below are compared to it)."""
        if self._ref is None:
            out = os.path.join(self.work, "reference")
            r = run(self, self.cmd("learn", "-c", self.tiny, "--out", out, "-q"))
            assert r["rc"] == 0, r
            self._ref = out
        return self._ref


def shown(argv, ctx):
    """The command as a user would type it (mjx-hexa, paths relative to the checkout)."""
    if argv[:3] == [PY, "-m", "mjx_hexa"]:
        argv = ["mjx-hexa", *argv[3:]]
    text = shlex.join(argv).replace(ctx.src + "/", "").replace(ctx.work + "/", "")
    return text


def run(ctx, argv, env=None, timeout=900, cwd=None):
    t0 = time.perf_counter()
    try:
        p = subprocess.run(argv, env=env or ctx.env, cwd=cwd or ctx.folder("cwd"), capture_output=True,
                           text=True, timeout=timeout)
        rc, out, err = p.returncode, p.stdout, p.stderr
    except subprocess.TimeoutExpired as e:
        rc, out, err = "timeout", (e.stdout or b"").decode(), (e.stderr or b"").decode()
    return dict(command=shown(argv, ctx), rc=rc, wall_s=round(time.perf_counter() - t0, 1),
                stdout_tail=_tail(out), stderr_tail=_tail(err), traceback="Traceback" in err)


def _tail(text, n=3):
    lines = [ln for ln in text.replace("\r", "\n").splitlines() if ln.strip()]
    return lines[-n:]


def _log_lines(path):
    try:
        with open(path, "rb") as f:
            return f.read().count(b"\n")
    except FileNotFoundError:
        return 0


def _indices(path):
    out = []
    with open(path, encoding="utf-8") as f:
        for line in f:
            rec = json.loads(line)
            if rec.get("type") == "eval":
                out.append(rec["index"])
    return out


def _history(path):
    out = []
    with open(path, encoding="utf-8") as f:
        for line in f:
            rec = json.loads(line)
            if rec.get("type") == "eval":
                rec.pop("elapsed_s", None)
                out.append(rec)
    return out


def _wait_lines(path, n, proc, timeout=600):
    t0 = time.time()
    while _log_lines(path) < n and proc.poll() is None and time.time() - t0 < timeout:
        time.sleep(0.05)


def _stop(proc, grace_s):
    """Wait for proc; if it still runs after grace_s, SIGTERM then SIGKILL. Returns (rc, hung)."""
    try:
        return proc.wait(timeout=grace_s), False
    except subprocess.TimeoutExpired:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        return proc.returncode, True


# ------------------------------------------------------------------------------------ item 1
def probe_two_writers(ctx):
    out = os.path.join(ctx.work, "two")
    log = os.path.join(out, "log.jsonl")
    first = ctx.cmd("learn", "-c", ctx.tiny, "--out", out, "-q")
    a = subprocess.Popen(first, env=ctx.environ(MJX_HEXA_TEST_DELAY_S="1.0"), cwd=ctx.folder("cwd"),
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    _wait_lines(log, 1 + 3, a)
    second = run(ctx, ctx.cmd("learn", "--out", out, "--resume", "-q"))
    a_err = a.communicate(timeout=900)[1]
    later = run(ctx, ctx.cmd("learn", "--out", out, "--resume", "-q"))
    return dict(first=dict(command=shown(first, ctx), rc=a.returncode, stderr_tail=_tail(a_err)),
                second_writer=second, log_indices=_indices(log), later_resume=later,
                history_equals_uninterrupted=_history(log) == _history(
                    os.path.join(ctx.reference(), "log.jsonl")))


def probe_repair_duplicates(ctx):
    """A log as two writers left it (evaluations 0..7, then 3..7 again): resume, then repair."""
    ref = ctx.reference()
    out = os.path.join(ctx.work, "dup")
    shutil.copytree(ref, out)
    log = os.path.join(out, "log.jsonl")
    with open(log, encoding="utf-8") as f:
        lines = f.readlines()
    with open(log, "a", encoding="utf-8") as f:
        f.writelines(lines[1 + 3:])  # evaluations 3..7 again
    os.remove(os.path.join(out, "result.json"))
    resume = run(ctx, ctx.cmd("learn", "--out", out, "--resume", "-q"))
    repair = run(ctx, ctx.cmd("learn", "--out", out, "--resume", "--repair-log", "-q"))
    return dict(resume=resume, repair=repair, log_indices_after=_indices(log),
                history_equals_uninterrupted=_history(log) == _history(os.path.join(ref, "log.jsonl")))


# ------------------------------------------------------------------------------------ item 2
def probe_sigint_learn(ctx):
    out = os.path.join(ctx.work, "sigint-learn")
    log = os.path.join(out, "log.jsonl")
    argv = ctx.cmd("learn", "-c", ctx.tiny, "--out", out, "-q")
    p = subprocess.Popen(argv, env=ctx.environ(MJX_HEXA_TEST_DELAY_S="1.0"), cwd=ctx.folder("cwd"),
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    _wait_lines(log, 1 + 4, p)
    t0 = time.perf_counter()
    p.send_signal(signal.SIGINT)
    rc, hung = _stop(p, 120)
    exit_s = round(time.perf_counter() - t0, 1)
    err = p.stderr.read()
    resume = run(ctx, ctx.cmd("learn", "--out", out, "--resume", "-q"))
    return dict(command=shown(argv, ctx) + "   (SIGINT after 4 logged evaluations)", rc=rc,
                seconds_to_exit=exit_s, hung_killed_after_120s=hung, stderr_tail=_tail(err),
                evaluations_logged=len(_indices(log)) if resume["rc"] != 0 else None, resume=resume,
                history_equals_uninterrupted=_history(log) == _history(
                    os.path.join(ctx.reference(), "log.jsonl")))


def probe_sigint_study(ctx):
    cfg = os.path.join(ctx.work, "tiny_study.toml")
    with open(cfg, "w") as f:
        f.write(TINY_STUDY)
    out = os.path.join(ctx.work, "sigint-study")
    argv = ctx.study_cmd("--config", cfg, "--phases", "batch", "--out", out)
    errf = open(os.path.join(ctx.work, "sigint-study.err"), "w+")
    p = subprocess.Popen(argv, env=ctx.env, cwd=ctx.folder("cwd"), stdout=subprocess.PIPE,
                         stderr=errf, text=True)
    lines = []
    seen = threading.Event()

    def reader():
        for line in p.stdout:
            lines.append(line.rstrip())
            if "round 1/" in line:
                seen.set()

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    seen.wait(timeout=900)
    t0 = time.perf_counter()
    p.send_signal(signal.SIGINT)
    rc, hung = _stop(p, 120)
    exit_s = round(time.perf_counter() - t0, 1)
    th.join(timeout=5)
    errf.seek(0)
    err = errf.read()
    errf.close()
    rerun = run(ctx, argv)
    return dict(command=shown(argv, ctx) + "   (SIGINT after round 1 of 30)", rc=rc,
                seconds_to_exit=exit_s, hung_killed_after_120s=hung,
                output_tail=(lines + [ln for ln in err.splitlines() if ln.strip()])[-3:],
                rerun=rerun, batch_json_after_rerun=os.path.exists(os.path.join(out, "batch.json")))


def _study_sigint(ctx, name, phase, signals_at):
    """`experiments.hexarotor.run --config small.toml --phases PHASE`, SIGINT at each of `signals_at` (seconds
    after the first output line), i.e. while the main thread is inside XLA (compiling or running)."""
    out = os.path.join(ctx.work, name)
    argv = ctx.study_cmd("--config", ctx.small, "--phases", phase, "--out", out)
    p = subprocess.Popen(argv, env=ctx.env, cwd=ctx.folder("cwd"), stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    lines, first = [], threading.Event()

    def reader():
        for ln in p.stdout:
            lines.append(ln.rstrip())
            first.set()

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    first.wait(timeout=600)
    t_first = time.perf_counter()
    sent = []
    for at in signals_at:
        time.sleep(max(0.0, t_first + at - time.perf_counter()))
        if p.poll() is not None:
            break
        p.send_signal(signal.SIGINT)
        sent.append(at)
    t_last = time.perf_counter()
    rc, hung = _stop(p, 120)
    th.join(timeout=5)
    return dict(command=shown(argv, ctx), sigint_at_s_after_first_line=sent, rc=rc,
                seconds_to_exit_after_last_sigint=round(time.perf_counter() - t_last, 1),
                hung_killed_after_120s=hung, output_tail=lines[-2:],
                phase_result_written=os.path.exists(os.path.join(out, f"{phase}.json")))


def probe_sigint_study_in_xla(ctx):
    """One SIGINT at several moments of the baselines phase (compile, then the batch)."""
    return [_study_sigint(ctx, f"sigint-xla-{at:g}", "baselines", [at]) for at in (2.0, 4.0, 6.0)]


def probe_double_sigint_study_in_xla(ctx):
    return _study_sigint(ctx, "sigint-xla2", "protocol", [20.0, 22.0])


# ------------------------------------------------------------------------------------ item 3
def probe_trace_cli(ctx):
    full = run(ctx, ctx.cmd("evaluate", "-c", ctx.tiny, "--no-figure", "-q", "--out",
                            os.path.join(ctx.work, "trace-full")))
    short = run(ctx, ctx.cmd("evaluate", "-c", ctx.tiny, "--no-figure", "-q", "--set",
                             "episode.trace_s=0.001", "--out", os.path.join(ctx.work, "trace-short")))
    return dict(full_path=full, short_window=short)


TRACE_API = """
import dataclasses, mjx_hexa as mh
task = mh.make_task("circle", "glass", preset="fast", radius_m=0.05, speed_mps=0.5)
spec = mh.spec_for(task, phases="fast", settle_s=0.2, ramp_s=0.2, hold_s=0.1)
scene = mh.make_scene()
for s in (spec, dataclasses.replace(spec, trace_s=0.01)):
    try:
        m = mh.evaluate(scene, mh.DEFAULT_GAINS, task, s)
        print(f"trace_s = {s.trace_s:.4g} s: reward {float(m.reward[0]):.3f}")
    except ValueError as e:
        print(f"trace_s = {s.trace_s:.4g} s: ValueError: {e}")
"""


def probe_trace_api(ctx):
    r = run(ctx, [PY, "-c", TRACE_API])
    r["command"] = "python: mh.evaluate(scene, gains, task, dataclasses.replace(spec, trace_s=0.01))"
    return r


# ------------------------------------------------------------------------------------ item 4
def probe_out_file_parent(ctx):
    f = os.path.join(ctx.work, "a_file")
    open(f, "w").close()
    return run(ctx, ctx.cmd("evaluate", "-c", ctx.tiny, "--no-figure", "-q", "--out",
                            os.path.join(f, "sub")))


def probe_out_unwritable(ctx):
    return run(ctx, ctx.cmd("evaluate", "-c", ctx.tiny, "--no-figure", "-q", "--out", "/sys/kernel"))


def probe_default_folders(ctx):
    cwd = ctx.folder("defaults")
    ev = run(ctx, ctx.cmd("evaluate", "--no-figure", "-q"), cwd=cwd)
    rd = run(ctx, ctx.cmd("render", "-q", "--no-frames", "--width", "64", "--height", "48",
                          "--set", "render.gif=false"), env=ctx.environ(MUJOCO_GL="egl"), cwd=cwd)
    # evaluate ran with --no-figure, render did not: `figure = false` marks evaluate's config.toml.
    found = {}
    for d, _, files in os.walk(cwd):
        if "config.toml" in files:
            with open(os.path.join(d, "config.toml")) as f:
                text = f.read()
            found[os.path.relpath(os.path.join(d, "config.toml"), cwd)] = dict(
                written_by="evaluate" if "figure = false" in text else "render",
                beside=sorted(f for f in files if f in ("metrics.json", "final.png")))
    return dict(evaluate=ev, render=rd, config_files=dict(sorted(found.items())))


def probe_gl_bogus(ctx):
    env = ctx.environ(MUJOCO_GL="bogus")
    return dict(evaluate=run(ctx, ctx.cmd("evaluate", "-q"), env=env),
                learn=run(ctx, ctx.cmd("learn", "-q", "--out", os.path.join(ctx.work, "gl")), env=env),
                render=run(ctx, ctx.cmd("render", "-q"), env=env))


def probe_study_set(ctx):
    return run(ctx, ctx.study_cmd("--config", ctx.small, "--set", "seeds=[1",
                            "--out", os.path.join(ctx.work, "study-set")))


def probe_study_phases(ctx):
    out = os.path.join(ctx.work, "study-phases")
    r = run(ctx, ctx.study_cmd("--config", ctx.small, "--phases", "bogus", "--out", out))
    r["out_folder_created"] = os.path.exists(out)
    r["files_written"] = sorted(os.listdir(out)) if os.path.exists(out) else []
    return r


# ------------------------------------------------------------------------------------ item 5
def _readme_commands(ctx):
    with open(os.path.join(ctx.src, "README.md"), encoding="utf-8") as f:
        text = f.read()
    block = text.split("## Command line", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    return [ln.split("#")[0].strip() for ln in block.splitlines() if ln.strip().startswith("mjx-hexa")]


def _readme_cwd(ctx):
    """A working folder that looks like the checkout's root (the README's relative paths work) but
    keeps the outputs out of it."""
    cwd = ctx.folder("readme")
    for name in ("experiments", "mjx_hexa"):
        if not os.path.exists(os.path.join(cwd, name)):
            os.symlink(os.path.join(ctx.src, name), os.path.join(cwd, name))
    return cwd


def probe_readme_evaluate(ctx):
    line = next(c for c in _readme_commands(ctx) if c.startswith("mjx-hexa evaluate"))
    argv = ctx.cmd(*shlex.split(line)[1:], "-q")
    p = subprocess.run(argv, env=ctx.env, cwd=_readme_cwd(ctx), capture_output=True, text=True,
                       timeout=900)
    return dict(readme_line=line, rc=p.returncode, traceback="Traceback" in p.stderr,
                result_line=next((ln for ln in p.stdout.splitlines() if ln.startswith("reward")), None),
                stderr_tail=_tail(p.stderr))


def probe_readme_study(ctx):
    line = next(c for c in _readme_commands(ctx) if c.startswith("mjx-hexa study"))
    argv = ctx.cmd(*shlex.split(line)[1:])
    phases = re.search(r"--phases\s+(\S+)", line)
    p = subprocess.Popen(argv, env=ctx.env, cwd=_readme_cwd(ctx), stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    t0 = time.perf_counter()
    lines, first = [], []

    def reader():
        for ln in p.stdout:
            if not first:
                first.append(round(time.perf_counter() - t0, 1))
            lines.append(ln.rstrip())

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    time.sleep(60)
    p.send_signal(signal.SIGINT)
    rc, hung = _stop(p, 60)
    th.join(timeout=5)
    return dict(readme_line=line, phases=phases.group(1) if phases else "all: " + ",".join(
        ("baselines", "protocol", "batch", "robust", "gradient")),
        seconds_to_first_output=first[0] if first else None, output_in_first_60s=lines[:4],
        rc_after_sigint=rc, hung_killed=hung)


PROBES = {name[len("probe_"):]: fn for name, fn in globals().items() if name.startswith("probe_")}


# ------------------------------------------------------------------------------------ the table
def _cut(text, n=170):
    text = " ".join(str(text).split()).replace("|", "\\|")
    text = re.sub(r"/tmp/probes-[a-z0-9_]+/", "", text)
    return text if len(text) <= n else text[: n - 3] + "..."


def _said(r):
    lines = r.get("stderr_tail") or r.get("stdout_tail") or []
    return f"`{_cut(lines[-1])}`" if lines else "(nothing)"


def _rc(r):
    return f"exit {r['rc']}" + (" with a traceback" if r.get("traceback") else "")


def _compact(ix):
    out, i = [], 0
    while i < len(ix):
        j = i
        while j + 1 < len(ix) and ix[j + 1] == ix[j] + 1:
            j += 1
        out.append(f"{ix[i]}..{ix[j]}" if j > i else f"{ix[i]}")
        i = j + 1
    return ", ".join(out)


def _cell(name, r):
    if r is None:
        return "not run"
    if name == "two_writers":
        return (f"second writer: {_rc(r['second_writer'])} in {r['second_writer']['wall_s']} s, "
                f"{_said(r['second_writer'])}; first writer: exit {r['first']['rc']}; log holds "
                f"evaluations {_compact(r['log_indices'])}; a later `--resume`: "
                f"{_rc(r['later_resume'])}, {_said(r['later_resume'])}")
    if name == "repair_duplicates":
        return (f"`--resume`: {_rc(r['resume'])}, {_said(r['resume'])}; `--resume --repair-log`: "
                f"{_rc(r['repair'])}, {_said(r['repair'])}; log then holds "
                f"{_compact(r['log_indices_after'])}, history equals the uninterrupted run: "
                f"{r['history_equals_uninterrupted']}")
    if name in ("sigint_learn", "sigint_study"):
        tail = r.get("stderr_tail") or r.get("output_tail") or []
        again = r.get("resume") or r.get("rerun")
        hung = " (hung: killed after 120 s)" if r["hung_killed_after_120s"] else ""
        extra = (f"history equals the uninterrupted run: {r['history_equals_uninterrupted']}"
                 if "history_equals_uninterrupted" in r else
                 f"batch.json written: {r['batch_json_after_rerun']}")
        return (f"exit {r['rc']} {r['seconds_to_exit']} s after SIGINT{hung}, `{_cut(tail[-1]) if tail else ''}`; "
                f"then `{_cut(again['command'], 80)}`: exit {again['rc']}; {extra}")
    if name in ("sigint_study_in_xla", "double_sigint_study_in_xla"):
        rs = r if isinstance(r, list) else [r]
        parts = []
        for x in rs:
            hung = ", hung: killed after 120 s" if x["hung_killed_after_120s"] else ""
            at = "+".join(f"{a:g}" for a in x["sigint_at_s_after_first_line"]) or "none sent"
            parts.append(f"SIGINT at {at} s: exit {x['rc']} after {x['seconds_to_exit_after_last_sigint']} s"
                         f"{hung}, phase result written: {x['phase_result_written']}")
        last = rs[-1]["output_tail"]
        return "; ".join(parts) + (f"; last line `{_cut(last[-1], 90)}`" if last else "")
    if name == "trace_cli":
        return (f"whole path: `{_cut(r['full_path']['stdout_tail'][0], 60)}`; `trace_s=0.001`: "
                f"{_rc(r['short_window'])}, "
                + (f"`{_cut(r['short_window']['stdout_tail'][0], 60)}`" if r['short_window']['rc'] == 0
                   else _said(r['short_window'])))
    if name == "trace_api":
        return "; ".join(f"`{_cut(x, 200)}`" for x in r["stdout_tail"]) + (
            "" if r["rc"] == 0 else f"; {_rc(r)}, {_said(r)}")
    if name in ("out_file_parent", "out_unwritable", "study_set"):
        return f"{_rc(r)} after {r['wall_s']} s: {_said(r)}"
    if name == "study_phases":
        return (f"{_rc(r)}: {_said(r)}; `--out` created: {r['out_folder_created']}, files written: "
                f"{r['files_written'] or 'none'}")
    if name == "default_folders":
        files = "; ".join(f"`{k}` written by {v['written_by']}, beside {', '.join(v['beside'])}"
                          for k, v in r["config_files"].items())
        return (f"evaluate: exit {r['evaluate']['rc']}, render: exit {r['render']['rc']}; "
                f"config.toml files left: {files}")
    if name == "gl_bogus":
        return "; ".join(f"{k}: {_rc(v)}, {_said(v)}" for k, v in r.items())
    if name == "readme_evaluate":
        return f"exit {r['rc']}: `{_cut(r['result_line'] or '')}`"
    if name == "readme_study":
        first = r["output_in_first_60s"]
        return (f"phases {r['phases']}; first output after {r['seconds_to_first_output']} s: "
                + "; ".join(f"`{_cut(x, 90)}`" for x in first[:3])
                + f"; after SIGINT at 60 s: exit {r['rc_after_sigint']}")
    return _cut(json.dumps(r))


ITEMS = [  # (issue item, probe, what it does)
    ("1", "two_writers", "`learn --out D --resume` started while `learn --out D` still writes"),
    ("1", "repair_duplicates", "resume a log holding evaluations 0..7 then 3..7 again"),
    ("2", "sigint_learn", "SIGINT to `learn` (tiny.toml) after 4 logged evaluations"),
    ("2", "sigint_study", "SIGINT to `study hexarotor` (tiny study, batch phase) after round 1"),
    ("2", "sigint_study_in_xla", "one SIGINT 2, 4 or 6 s into `study hexarotor` (small.toml, baselines: inside XLA)"),
    ("2", "double_sigint_study_in_xla", "two SIGINTs 2 s apart while the protocol phase compiles"),
    ("3", "trace_cli", "`evaluate -c tiny.toml --set episode.trace_s=0.001`"),
    ("3", "trace_api", "`mh.evaluate(..., dataclasses.replace(spec, trace_s=0.01))`"),
    ("4", "out_file_parent", "`evaluate -c tiny.toml --out a_file/sub` (a file as parent)"),
    ("4", "out_unwritable", "`evaluate -c tiny.toml --out /sys/kernel` (not writable, as root)"),
    ("4", "default_folders", "`evaluate`, then `render`, both without `--out`"),
    ("4", "gl_bogus", "`MUJOCO_GL=bogus` with `evaluate`, `learn`, `render`"),
    ("4", "study_set", "`study hexarotor --set 'seeds=[1'`"),
    ("4", "study_phases", "`study hexarotor --phases bogus --out O`"),
    ("5", "readme_evaluate", "the README's first command, verbatim"),
    ("5", "readme_study", "the README's study command, verbatim (SIGINT after 60 s)"),
]


def table(before_path, after_path):
    with open(before_path) as f:
        before = json.load(f)
    with open(after_path) as f:
        after = json.load(f)
    rows = [f"| item | probe | before ({before['src_commit']}) | after ({after['src_commit']}) |",
            "|---|---|---|---|"]
    for item, name, what in ITEMS:
        rows.append(f"| {item} | {what} | {_cell(name, before['probes'].get(name))} | "
                    f"{_cell(name, after['probes'].get(name))} |")
    return "\n".join(rows)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--src", help="source checkout to probe")
    ap.add_argument("--out", help="JSON file to write")
    ap.add_argument("--only", default="", help="comma-separated probe names (default: all)")
    ap.add_argument("--table", nargs=2, metavar=("BEFORE_JSON", "AFTER_JSON"),
                    help="print the markdown table of docs/reliability.md from two probe files")
    args = ap.parse_args(argv)
    if args.table:
        print(table(*args.table))
        return 0
    if not (args.src and args.out):
        ap.error("--src and --out are required to run probes")
    names = [n for n in args.only.split(",") if n] or list(PROBES)
    results = {}
    if os.path.exists(args.out):
        with open(args.out) as f:
            results = json.load(f).get("probes", {})
    work = tempfile.mkdtemp(prefix="probes-")
    ctx = Ctx(args.src, work)
    commit = subprocess.run(["git", "-C", ctx.src, "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    try:
        for n in names:
            t0 = time.perf_counter()
            print(f"probe {n} ...", flush=True)
            results[n] = PROBES[n](ctx)
            print(f"probe {n}: {time.perf_counter() - t0:.0f} s\n"
                  + json.dumps(results[n], indent=1)[:3000], flush=True)
            os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
            with open(args.out, "w") as f:
                json.dump(dict(src_commit=commit, host=dict(cpus=os.cpu_count(), python=platform.python_version()),
                               probes=results), f, indent=1)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
