"""Ctrl-C (issue 15): the first SIGINT stops at a safe point and exits 130 with the right resume
hint, a second one exits at once even while the main thread is busy; a study stops after its round
in flight and a rerun of the same command completes. Real subprocesses, real signals."""

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TINY_STUDY = os.path.join(ROOT, "tests", "data", "hexarotor_tiny.toml")


def _env():
    return dict(os.environ, PYTHONPATH=ROOT, JAX_PLATFORMS="cpu", CI="true",
                JAX_COMPILATION_CACHE_DIR=os.environ.get("JAX_COMPILATION_CACHE_DIR",
                                                         os.path.join(ROOT, ".jax_cache")))


class Lines:
    """Reads a child's stdout line by line in a thread; `wait_for(text)` blocks until it appears."""

    def __init__(self, proc):
        self.lines, self._new = [], threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(proc.stdout,), daemon=True)
        self._thread.start()

    def _read(self, stream):
        for line in stream:
            with self._new:
                self.lines.append(line.rstrip("\n"))
                self._new.notify_all()

    def wait_for(self, text, timeout):
        end = time.time() + timeout
        with self._new:
            while not any(text in ln for ln in self.lines):
                if not self._new.wait(timeout=max(0.0, end - time.time())) and time.time() > end:
                    raise AssertionError(f"{text!r} not seen in {timeout} s: {self.lines[-5:]}")

    def text(self):
        self._thread.join(timeout=5)
        return "\n".join(self.lines)


BUSY = """
import sys, time
from mjx_hexa.app import interrupts
mode = sys.argv[1]
with interrupts.stop_at_safe_points("first interrupt", safe_points=mode != "no-safe-points"):
    print("ready", flush=True)
    t0 = time.time()
    while time.time() - t0 < 120:
        if mode == "safe-points":
            time.sleep(0.05)
            try:
                interrupts.check()
            except interrupts.Interrupted:
                print("stopped at a safe point", flush=True)
                sys.exit(7)
        else:
            time.sleep(120)  # the main thread never reaches a safe point
print("not interrupted", flush=True)
"""


def _busy(mode):
    p = subprocess.Popen([sys.executable, "-c", BUSY, mode], env=_env(), cwd=ROOT, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    out = Lines(p)
    out.wait_for("ready", 120)
    return p, out


def test_first_interrupt_stops_at_the_next_safe_point():
    p, out = _busy("safe-points")
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=10) == 7
    text = out.text()
    assert "first interrupt (Ctrl-C again to quit at once)" in text and "stopped at a safe point" in text


def test_second_interrupt_exits_at_once_while_the_main_thread_is_busy():
    p, out = _busy("busy")
    p.send_signal(signal.SIGINT)
    time.sleep(0.5)
    assert p.poll() is None  # no safe point reached: the first Ctrl-C only asked to stop
    t0 = time.perf_counter()
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=10) == 130
    assert time.perf_counter() - t0 < 5
    assert "second interrupt: quitting now" in out.text()


def test_without_safe_points_the_first_interrupt_exits_at_once():
    p, out = _busy("no-safe-points")
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=10) == 130
    assert "first interrupt" in out.text() and "not interrupted" not in out.text()


@pytest.fixture()
def study_cmd(tmp_path):
    out = str(tmp_path / "study")
    return [sys.executable, "-m", "experiments.hexarotor.run", "--config", TINY_STUDY,
            "--phases", "batch", "--out", out], out


def test_sigint_stops_a_study_after_its_round_and_a_rerun_completes(study_cmd):
    cmd, out = study_cmd
    p = subprocess.Popen(cmd, env=_env(), cwd=ROOT, text=True, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT)
    lines = Lines(p)
    lines.wait_for("round 1/5", 600)
    t0 = time.perf_counter()
    p.send_signal(signal.SIGINT)
    rc = p.wait(timeout=60)
    took = time.perf_counter() - t0
    text = lines.text()
    assert rc == 130, text[-2000:]
    assert took < 10, f"{took:.1f} s from SIGINT to exit"
    assert "stopping after the round in flight" in text
    assert ("finished phases and rounds are kept; run the same command again to resume: python -m "
            f"experiments.hexarotor.run --config {TINY_STUDY} --phases batch --out {out}") in text
    assert "--resume" not in text  # learn's hint is wrong for a study
    assert "round 5/5" not in text and not os.path.exists(os.path.join(out, "batch.json"))

    p = subprocess.run(cmd, env=_env(), cwd=ROOT, text=True, capture_output=True, timeout=900)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    assert "round 5/5" in p.stdout and os.path.exists(os.path.join(out, "batch.json"))
