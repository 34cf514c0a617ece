"""Issue 15: one writer per run folder, repair of a log two writers left, the trace window, results
folders checked before any work, and the command line's one-line errors. Fast: a stand-in simulator
(`stand_in.LogPeak`, and `evaluate_fn` for `evaluate_in_chunks`) or checks that fire before anything is compiled."""

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from stand_in import log_peak_for

import mjx_hexa as mh
from mjx_hexa.app import cli, learn, outdir
from mjx_hexa.app import config as cfgm
from mjx_hexa.learning import runlock, runlog
from mjx_hexa.sim.evaluation import evaluate_in_chunks

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TINY = os.path.join(ROOT, "mjx_hexa", "configs", "tiny.toml")
SMALL_STUDY = os.path.join(ROOT, "experiments", "hexarotor", "small.toml")


def fake_objective(gains):
    """A deterministic stand-in for the simulator: reward peaks at gains of 5."""
    g = np.asarray(gains, np.float64)
    r = (-np.sum(np.log(g / 5.0) ** 2, axis=1)).astype(np.float32)
    z = np.zeros(len(g), np.float32)
    return mh.Metrics(reward=r, terms=dict(position=r), tracking_error_m=-r, rotation_error_rad=z,
                      failed=np.zeros(len(g), bool), failure_reason=np.zeros(len(g), np.int32),
                      failure_time_s=z, peak_contact_force_n=z, mean_contact_force_n=z,
                      contact_fraction=z, saturation_fraction=z)


def _cfg(out, **over):
    return cfgm.load(TINY, {"run.out": str(out), **over})


@pytest.fixture(scope="module")
def fake_run(tmp_path_factory):
    """An uninterrupted tiny run on the stand-in (the histories below are compared to it)."""
    out = tmp_path_factory.mktemp("fake-ref")
    res = learn.learn(_cfg(out), objective=log_peak_for(_cfg(out)), show_progress="never", echo=None)
    assert [r["index"] for r in res.records] == list(range(8))
    return str(out)


def _hold_lock_in_subprocess(folder):
    """A second process that takes the folder's lock and keeps it until killed."""
    code = ("import sys, time; from mjx_hexa.learning import runlock; runlock.acquire(sys.argv[1]); "
            "print('locked', flush=True); time.sleep(600)")
    p = subprocess.Popen([sys.executable, "-c", code, folder], stdout=subprocess.PIPE, text=True,
                         env=dict(os.environ, PYTHONPATH=ROOT), cwd=ROOT)
    # (MJX may print a notice about its optional Warp backend first.)
    assert any(line.strip() == "locked" for line in iter(p.stdout.readline, ""))
    return p


# ----------------------------------------------------------------------------- one writer per run
def test_lock_is_exclusive_names_its_holder_and_dies_with_it(tmp_path):
    p = _hold_lock_in_subprocess(str(tmp_path))
    try:
        with pytest.raises(runlock.RunLockedError) as e:
            runlock.acquire(str(tmp_path))
        msg = str(e.value)
        assert msg.startswith("run.out: ") and f"pid {p.pid}" in msg and "started 20" in msg
        assert runlock.holder(str(tmp_path))["pid"] == p.pid
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=30)
    # The kernel released the lock of the killed holder: no stale lock to clean up by hand.
    with runlock.acquire(str(tmp_path)):
        assert runlock.holder(str(tmp_path))["pid"] == os.getpid()
        with pytest.raises(runlock.RunLockedError):  # a second open file in this process too
            runlock.acquire(str(tmp_path))
    runlock.acquire(str(tmp_path)).release()


@pytest.mark.parametrize("resume", [False, True])
def test_second_writer_exits_2_naming_the_holder(fake_run, tmp_path, capsys, resume):
    out = str(tmp_path / "run")
    if resume:
        shutil.copytree(fake_run, out)
    else:
        os.makedirs(out)
    before = open(os.path.join(out, learn.LOG_NAME), "rb").read() if resume else None
    p = _hold_lock_in_subprocess(out)
    try:
        argv = ["learn", "--out", out, "--resume", "-q"] if resume else ["learn", "-c", TINY, "--out",
                                                                         out, "-q"]
        rc = cli.main(argv)
    finally:
        p.kill()
        p.wait(timeout=30)
    err = capsys.readouterr().err
    assert rc == 2 and f"is in use by pid {p.pid}" in err and "run.out" in err
    assert len(err.strip().splitlines()) == 1
    log_path = os.path.join(out, learn.LOG_NAME)
    assert (open(log_path, "rb").read() == before) if resume else not os.path.exists(log_path)


def test_log_is_created_exclusively(tmp_path):
    path = str(tmp_path / "log.jsonl")
    runlog.create(path, dict(config={})).close()
    with pytest.raises(FileExistsError):
        runlog.create(path, dict(config={}))
    assert runlog.read(path)[1] == []


def _duplicate(log_path, first_dup):
    """Append copies of evaluations first_dup.. (what two writers left before the lock)."""
    with open(log_path, encoding="utf-8") as f:
        lines = f.readlines()
    with open(log_path, "a", encoding="utf-8") as f:
        for line in lines[1 + first_dup:]:
            rec = json.loads(line)
            rec["elapsed_s"] = 123.0  # timing differs between the copies, nothing else
            f.write(json.dumps(rec, separators=(",", ":")) + "\n")


def test_duplicated_evaluations_are_refused_then_repaired(fake_run, tmp_path, capsys):
    out = str(tmp_path / "dup")
    shutil.copytree(fake_run, out)
    log_path = os.path.join(out, learn.LOG_NAME)
    _duplicate(log_path, 3)
    with pytest.raises(runlog.DuplicateEvaluationsError, match="5 evaluations are logged twice"):
        runlog.read(log_path)
    cfg = _cfg(out)
    with pytest.raises(runlog.DuplicateEvaluationsError, match="--repair-log"):
        learn.learn(cfg, resume=True, objective=log_peak_for(cfg), show_progress="never", echo=None)

    said = []
    res = learn.learn(cfg, resume=True, repair_log=True, objective=log_peak_for(cfg),
                      show_progress="never", echo=said.append)
    assert "5 evaluations were logged twice" in said[0] and "0 of them differ" in said[0]
    assert res.summary["resumed_from"] == 8  # nothing simulated again
    assert learn.read_history(out) == learn.read_history(fake_run)
    with open(log_path + ".duplicates") as f:
        assert [json.loads(line)["index"] for line in f] == [3, 4, 5, 6, 7]
    assert os.path.getsize(log_path + runlog.DEDUP_BACKUP) > os.path.getsize(log_path)


def test_interleaved_duplicates_keep_the_first_copy_and_are_checked_by_the_replay(fake_run, tmp_path):
    out = str(tmp_path / "mixed")
    shutil.copytree(fake_run, out)
    log_path = os.path.join(out, learn.LOG_NAME)
    with open(log_path, encoding="utf-8") as f:
        lines = f.readlines()
    bad = json.loads(lines[1 + 4])
    bad["x"] = [v * 1.5 for v in bad["x"]]  # a later copy of #4 that the replay would not produce
    with open(log_path, "w", encoding="utf-8") as f:
        f.writelines(lines[:1 + 5] + [json.dumps(bad) + "\n"] + lines[1 + 5:])
    said = []
    learn.learn(_cfg(out), resume=True, repair_log=True, objective=log_peak_for(_cfg(out)),
                show_progress="never", echo=said.append)
    assert "1 evaluations were logged twice" in said[0] and "1 of them differ" in said[0]
    assert learn.read_history(out) == learn.read_history(fake_run)

    # A first copy that does not replay is refused: the repair never hides a wrong point.
    out2 = str(tmp_path / "wrong-first")
    shutil.copytree(fake_run, out2)
    log2 = os.path.join(out2, learn.LOG_NAME)
    with open(log2, "w", encoding="utf-8") as f:
        f.writelines(lines[:1 + 4] + [json.dumps(bad) + "\n"] + lines[1 + 4:])
    with pytest.raises(runlog.CorruptLogError, match=r"log.jsonl: round 2, learn, run 0: logged candidate"):
        learn.learn(_cfg(out2), resume=True, repair_log=True, objective=log_peak_for(_cfg(out2)),
                    show_progress="never", echo=None)


def test_a_gap_is_not_mistaken_for_duplicates(fake_run, tmp_path):
    out = str(tmp_path / "gap")
    shutil.copytree(fake_run, out)
    log_path = os.path.join(out, learn.LOG_NAME)
    with open(log_path, encoding="utf-8") as f:
        lines = f.readlines()
    with open(log_path, "w", encoding="utf-8") as f:
        f.writelines(lines[:1 + 3] + lines[1 + 4:] + lines[1 + 5:1 + 6])  # #3 missing, #5 twice
    with pytest.raises(runlog.CorruptLogError, match="expected evaluation 3, got 'eval' #4") as e:
        runlog.read(log_path)
    assert not isinstance(e.value, runlog.DuplicateEvaluationsError)


# ----------------------------------------------------------------------------- the trace window
def test_evaluate_refuses_a_trace_window_shorter_than_the_path():
    task = mh.make_task("circle", "glass", preset="fast", radius_m=0.05, speed_mps=0.5)
    spec = mh.spec_for(task, phases="fast")
    need = 2 * np.pi * 0.05 / 0.5
    assert spec.trace_s == pytest.approx(need)
    short = dataclasses.replace(spec, trace_s=0.01)
    with pytest.raises(ValueError, match=r"EpisodeSpec.trace_s: .*\(0.01 s\) .* >= 0.628319 s"):
        mh.evaluate(None, mh.DEFAULT_GAINS, task, short)  # refused before the scene is even used
    calls = []
    with pytest.raises(ValueError, match="EpisodeSpec.trace_s"):
        evaluate_in_chunks(None, mh.DEFAULT_GAINS[None], task, short,
                           evaluate_fn=lambda *a, **k: calls.append(1))
    assert calls == []
    # A batch: the window must cover its longest path (a square of the same r is 8 r / v).
    both = mh.stack_tasks([task, mh.make_task("square", "glass", preset="fast", radius_m=0.05,
                                              speed_mps=0.5)])
    with pytest.raises(ValueError, match=">= 0.8 s"):
        evaluate_in_chunks(None, np.stack([mh.DEFAULT_GAINS] * 2), both, spec,
                           evaluate_fn=lambda *a, **k: calls.append(1))
    # On purpose (benchmarks, short tests): partial_trace lets it through.
    fake = lambda scene, g, t, s, o, m, chunk_size=None: fake_objective(g)  # noqa: E731
    m = evaluate_in_chunks(None, mh.DEFAULT_GAINS[None], task,
                           dataclasses.replace(short, partial_trace=True), evaluate_fn=fake)
    assert m.reward.shape == (1,)


def test_cli_and_learn_refuse_a_short_trace_window(tmp_path, capsys):
    out = tmp_path / "ev"
    rc = cli.main(["evaluate", "-c", TINY, "-q", "--set", "episode.trace_s=0.001", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "episode.trace_s: 0.001 s is shorter than the task's path" in err
    assert ">= 0.628319" in err and not out.exists()  # nothing written, nothing simulated
    cfg = _cfg(tmp_path / "l", **{"episode.trace_s": 0.5})
    with pytest.raises(cfgm.ConfigError, match="episode.trace_s"):
        learn.learn(cfg, objective=log_peak_for(cfg), show_progress="never", echo=None)
    assert not (tmp_path / "l").exists()
    ok = learn.build_spec(_cfg(tmp_path, **{"episode.trace_s": 0.7}), learn.build_task(_cfg(tmp_path)))
    assert ok.trace_s == 0.7  # longer than the path: allowed (the tool holds at the path's end)


# ----------------------------------------------------------------------------- results folders
def test_out_folder_is_checked_before_any_work(tmp_path, capsys):
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    t0 = time.perf_counter()
    for out, words in [(a_file / "sub", "a part of the path is a file"),
                       (a_file, "exists and is not a folder")]:
        rc = cli.main(["evaluate", "-c", TINY, "-q", "--out", str(out)])
        err = capsys.readouterr().err
        assert rc == 2 and "error: run.out: " in err and words in err and "Errno" not in err
    rc = cli.main(["learn", "-c", TINY, "-q", "--out", str(a_file / "sub")])
    assert rc == 2 and "run.out: cannot create the folder" in capsys.readouterr().err
    assert time.perf_counter() - t0 < 30  # refused before compiling anything (a jit takes longer)


def test_unwritable_out_folder_is_reported(tmp_path, monkeypatch):
    def refuse(*a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(outdir.tempfile, "mkstemp", refuse)
    with pytest.raises(outdir.OutDirError, match=r"^run.out: cannot write in .*: Permission denied$"):
        outdir.prepare(str(tmp_path))
    monkeypatch.undo()
    assert outdir.prepare(str(tmp_path / "new" / "deep")) and os.listdir(tmp_path / "new" / "deep") == []


def test_each_subcommand_has_its_own_default_folder():
    outs = {c: cli.resolve(cli.build_parser().parse_args([c]))["run"]["out"]
            for c in ("evaluate", "learn", "render")}
    assert outs == {c: f"results/mjx-hexa/{c}" for c in outs}
    args = cli.build_parser().parse_args(["evaluate", "-c", TINY])
    assert cli.resolve(args)["run"]["out"] == "results/learn/tiny"  # a config's run.out wins


def test_bad_mujoco_gl_is_one_line_for_every_subcommand(tmp_path):
    env = dict(os.environ, MUJOCO_GL="bogus", PYTHONPATH=ROOT, JAX_PLATFORMS="cpu")
    for cmd in ([sys.executable, "-m", "mjx_hexa", "evaluate", "-q"],
                [sys.executable, "-m", "mjx_hexa", "render", "-q"],
                [sys.executable, "-m", "experiments.hexarotor.run", "--config", SMALL_STUDY]):
        p = subprocess.run(cmd, env=env, cwd=str(tmp_path), capture_output=True, text=True, timeout=300)
        assert p.returncode == 2, p.stderr[-2000:]
        assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1
        assert "MUJOCO_GL='bogus'" in p.stderr and "egl" in p.stderr
    assert os.listdir(tmp_path) == []


def test_study_arguments_are_checked_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "study"
    from experiments.hexarotor import run as study

    rc = study.main(["--config", SMALL_STUDY, "--phases", "baselines,bogus", "--out", str(out)])
    assert rc == 2 and "--phases: unknown phase 'bogus'" in capsys.readouterr().err
    rc = study.main(["--config", SMALL_STUDY, "--set", "seeds=[1", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "--set seeds: malformed TOML value '[1'" in err
    rc = study.main(["--config", SMALL_STUDY, "--set", "seeds", "--out", str(out)])
    assert rc == 2 and "expected KEY=VALUE" in capsys.readouterr().err
    assert not out.exists()
