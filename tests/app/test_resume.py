"""Checkpoint and resume of `mjx-hexa learn`: kill -9 (or Ctrl-C) a real subprocess, resume, compare
histories."""

import contextlib
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from mjx_hexa.app import cli, learn
from mjx_hexa.learning import runlog

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TINY = os.path.join(ROOT, "mjx_hexa", "configs", "tiny.toml")
BUDGET = 8  # tiny.toml
# The CLI with every log line followed by 0.7 s of sleep, so that a test can kill it mid-run.
SLOW_CLI = ("import sys, time\n"
            "from mjx_hexa.learning import runlog\n"
            "append = runlog.RunLog.append\n"
            "def slow_append(self, record):\n"
            "    append(self, record)\n"
            "    time.sleep(0.7)\n"
            "runlog.RunLog.append = slow_append\n"
            "from mjx_hexa.app import cli\n"
            "sys.exit(cli.main(sys.argv[1:]))\n")


def _env(**extra):
    env = dict(os.environ, JAX_PLATFORMS="cpu", CI="true",
               JAX_COMPILATION_CACHE_DIR=os.environ.get("JAX_COMPILATION_CACHE_DIR",
                                                        os.path.join(ROOT, ".jax_cache")))
    env.update(extra)
    return env


def _lines(path):
    try:
        with open(path, "rb") as f:
            return f.read().count(b"\n")
    except FileNotFoundError:
        return 0


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    """The uninterrupted run, in this process: the resumes below reuse its traced programs, and the
    kill -9 and Ctrl-C tests compare it with the lines a separate process wrote before it stopped
    (determinism across processes)."""
    out = str(tmp_path_factory.mktemp("ref"))
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert cli.main(["learn", "-c", TINY, "--out", out, "-q", "--progress", "never"]) == 0
    assert "report.html, best_trace.npz" in printed.getvalue()
    return out


def test_kill9_then_resume_equals_uninterrupted_run(reference_run, tmp_path, capsys):
    out = str(tmp_path / "crash")
    log_path = os.path.join(out, learn.LOG_NAME)
    proc = subprocess.Popen([sys.executable, "-c", SLOW_CLI, "learn", "-c", TINY, "-q", "--out", out],
                            env=_env(), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    t0 = time.time()
    while _lines(log_path) < 1 + 4 and proc.poll() is None and time.time() - t0 < 240:
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be killed: " + proc.stderr.read().decode()[-1000:]
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    _, before = runlog.read(log_path)  # every line written before the kill is complete
    assert 4 <= len(before) < BUDGET

    # The resume runs in this process (its programs are traced once per file): the crash was real.
    assert cli.main(["learn", "--out", out, "--resume", "-q", "--progress", "never"]) == 0
    assert f"({len(before)} from the log)" in capsys.readouterr().out

    resumed = learn.read_history(out)
    # Nothing lost, nothing repeated: indices 0..budget-1 once each, and the pre-kill lines kept.
    assert [r["index"] for r in resumed] == list(range(BUDGET))
    assert resumed[: len(before)] == learn.history(before)
    # And the whole history equals an uninterrupted run with the same seed (CPU backend).
    assert resumed == learn.read_history(reference_run)
    with open(os.path.join(out, "result.json")) as f, open(os.path.join(reference_run, "result.json")) as g:
        a, b = json.load(f), json.load(g)
    assert a["y"] == b["y"] and a["best_x"] == b["best_x"]


def test_sigint_stops_after_the_evaluation_in_flight_and_resume_completes(reference_run, tmp_path,
                                                                           capsys):
    """Ctrl-C: exit 130 within seconds, every logged line complete, the hint names the resume
    command, and the resumed history equals an uninterrupted run's."""
    out = str(tmp_path / "sigint")
    log_path = os.path.join(out, learn.LOG_NAME)
    proc = subprocess.Popen([sys.executable, "-c", SLOW_CLI, "learn", "-c", TINY, "-q", "--out", out],
                            env=_env(), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while _lines(log_path) < 1 + 4 and proc.poll() is None and time.time() - t0 < 240:
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be interrupted: " + proc.stderr.read()[-1000:]
    t_sig = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=60) == 130
    assert time.perf_counter() - t_sig < 10
    err = proc.stderr.read()
    assert "stopping once the evaluation in flight is logged" in err
    assert f"continue with: mjx-hexa learn --out {out} --resume" in err
    _, before = runlog.read(log_path)  # complete lines only, nothing truncated
    assert 4 <= len(before) < BUDGET
    assert not os.path.exists(os.path.join(out, "result.json"))

    assert cli.main(["learn", "--out", out, "--resume", "-q", "--progress", "never"]) == 0
    assert learn.read_history(out) == learn.read_history(reference_run)


def _truncate_last_line(path, keep_bytes=-15):
    with open(path, "rb") as f:
        data = f.read()
    with open(path, "wb") as f:
        f.write(data[:keep_bytes])


def test_truncated_last_line_is_refused_then_repaired(reference_run, tmp_path, capsys):
    out = str(tmp_path / "trunc")
    shutil.copytree(reference_run, out)
    log_path = os.path.join(out, learn.LOG_NAME)
    _truncate_last_line(log_path)
    with pytest.raises(runlog.TruncatedLogError, match=f"line {BUDGET + 1} is truncated"):
        runlog.read(log_path)

    rc = cli.main(["learn", "--out", out, "--resume", "-q", "--progress", "never"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "truncated" in err and "--repair-log" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1

    rc = cli.main(["learn", "--out", out, "--resume", "--repair-log", "-q", "--progress", "never"])
    assert rc == 0
    assert os.path.exists(log_path + ".bad-tail") and os.path.exists(log_path + ".bak")
    # The cut evaluation was simulated again, and the history matches the reference.
    assert learn.read_history(out) == learn.read_history(reference_run)


def test_corrupt_middle_line_is_refused(reference_run, tmp_path, capsys):
    out = str(tmp_path / "corrupt")
    shutil.copytree(reference_run, out)
    log_path = os.path.join(out, learn.LOG_NAME)
    with open(log_path) as f:
        lines = f.readlines()
    lines[3] = lines[3][:20] + "\n"
    with open(log_path, "w") as f:
        f.writelines(lines)
    rc = cli.main(["learn", "--out", out, "--resume", "--repair-log", "-q"])
    err = capsys.readouterr().err
    assert rc == 2 and "line 4 is truncated or corrupt" in err and "refusing" in err


def test_resume_with_a_changed_config_is_refused(reference_run, tmp_path, capsys):
    out = str(tmp_path / "changed")
    shutil.copytree(reference_run, out)
    rc = cli.main(["learn", "-c", TINY, "--out", out, "--resume", "--set", "learn.budget=9", "-q"])
    err = capsys.readouterr().err
    assert rc == 2 and "learn.budget: 8 != 9" in err


def test_existing_log_without_resume_is_refused(reference_run, capsys):
    rc = cli.main(["learn", "-c", TINY, "--out", reference_run, "-q"])
    assert rc == 2 and "--resume" in capsys.readouterr().err


def test_another_seed_gives_another_history(reference_run, tmp_path):
    """The seed is data: seed 1 proposes other gains than the reference run's seed 0. (That the
    same seed gives the same history across processes is checked by the kill -9 and Ctrl-C tests
    on the 4-7 lines their subprocess wrote before it stopped, each equal to this process's run.)"""
    from mjx_hexa.app import config as cfgm

    cfg1 = cfgm.load(TINY, {"run.out": str(tmp_path / "b"), "run.seed": 1})
    b = learn.history(learn.learn(cfg1, show_progress="never", echo=None).records)
    a = learn.read_history(reference_run)
    assert len(a) == len(b) == BUDGET and a[0].keys() == b[0].keys()
    assert a[0]["x"] == b[0]["x"] == [6.0, 6.0]  # both start from the default gains
    assert [r["x"] for r in b[1:]] != [r["x"] for r in a[1:]]


def test_logged_rewards_are_the_simulators(reference_run):
    """The log and result.json of a run agree with the simulator: each logged gain set, simulated
    again with `mh.evaluate`, gets its logged reward, and the best is the best of the log."""
    import mjx_hexa as mh
    from mjx_hexa.app import config as cfgm

    cfg = cfgm.load(TINY)
    _, records = runlog.read(os.path.join(reference_run, learn.LOG_NAME))
    with open(os.path.join(reference_run, "result.json")) as f:
        result = json.load(f)
    rewards = np.array([r["reward"] for r in records])
    assert result["best_index"] == int(np.argmax(rewards)) and result["best_reward"] == rewards.max()
    assert result["best_gains"] == records[result["best_index"]]["gains"]
    assert records[0]["x"] == [6.0, 6.0]  # the default gains are the first initial point
    task = learn.build_task(cfg)
    space = learn.build_space(cfg)
    m = mh.evaluate(mh.make_scene(), np.array([r["gains"] for r in records]), task,
                    learn.build_spec(cfg, task), learned_mask=space.learned_mask())
    np.testing.assert_allclose(np.asarray(m.reward), rewards, rtol=1e-5)
    assert [bool(v) for v in np.asarray(m.failed)] == [r["failed"] for r in records]


def test_learn_writes_the_final_report_and_the_best_episode(reference_run):
    """What `learn` adds to the log: result.json, the recorded episode of the best gains and the
    finished live report."""
    with open(os.path.join(reference_run, "result.json")) as f:
        res = json.load(f)
    with np.load(os.path.join(reference_run, "best_trace.npz")) as z:
        tr = {k: z[k] for k in z.files}
    assert int(tr["evaluation"]) == res["best_index"]
    np.testing.assert_array_equal(tr["gains"], res["best_gains"])
    # The recorded re-simulation is the logged episode: same E_t (another program: float noise).
    np.testing.assert_allclose(float(tr["tracking_error_m"]), res["best_tracking_error_m"], rtol=1e-3)
    assert tr["tracing"].sum() > 10 and tr["tool_pos"].shape == tr["surface_pos"].shape
    assert res["controller"] == dict(mass_kg=1.84, inertia_kgm2=[0.05097, 0.05027, 0.09434],
                                     parameterisation="source")
    page = open(os.path.join(reference_run, "report.html")).read()
    assert 'id="status">finished' in page and 'http-equiv="refresh"' not in page
    for fig in ("fig-learning-curve", "fig-drawn-shape", "fig-contact-force", "fig-gains-tried"):
        assert f'<figure id="{fig}">' in page
    assert '<span id="n-evals">8</span> / 8' in page
