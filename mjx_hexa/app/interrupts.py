"""Ctrl-C for long commands: the first SIGINT asks the run to stop at its next safe point, a second
one ends the process at once; either way the exit status is 130 and nothing waits on XLA's threads.

A safe point is a place where stopping loses nothing that a resume cannot redo (after an evaluation
is logged, after a study round). Long work calls `check()` there; `check()` raises `Interrupted`
once a Ctrl-C has arrived inside `stop_at_safe_points()`. A small thread watches for SIGINT through
`signal.set_wakeup_fd`, so a second Ctrl-C is acted on even while the main thread waits inside a
compiled XLA call (Python runs its own signal handlers only between bytecodes of the main thread).
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import socket
import sys
import threading

EXIT_CODE = 130  # 128 + SIGINT, what shells report for a Ctrl-C


class Interrupted(Exception):
    """Raised by `check()` at a safe point after a Ctrl-C (the work in flight has finished)."""


_requested = threading.Event()


def requested() -> bool:
    """True once a Ctrl-C arrived inside `stop_at_safe_points`."""
    return _requested.is_set()


def check() -> None:
    """A safe point: raise `Interrupted` if a Ctrl-C has arrived (else return at once)."""
    if _requested.is_set():
        raise Interrupted("interrupted by Ctrl-C")


def _say(text: str) -> None:
    try:
        os.write(2, text.encode("utf-8", "replace"))
    except OSError:
        pass


def exit_now(code: int = EXIT_CODE, message: str | None = None):
    """Flush stdout and stderr and end the process with `os._exit`: no interpreter teardown, where
    XLA's thread pools (with work still queued) can wait forever."""
    def flush():
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # a closed or broken stream must not keep the process alive
                pass

    # Flushed from a helper thread with a time limit: a stream blocked on a full pipe (or locked by
    # a thread stuck in a write) must not keep the process alive.
    flusher = threading.Thread(target=flush, daemon=True)
    flusher.start()
    flusher.join(timeout=2.0)
    if message:
        _say(message if message.endswith("\n") else message + "\n")
    os._exit(code)


@contextlib.contextmanager
def stop_at_safe_points(message: str = "interrupt: stopping at the next safe point",
                        safe_points: bool = True):
    """Within the block, Ctrl-C does not raise KeyboardInterrupt.

    safe_points=True: the first Ctrl-C prints `message` (plus how to quit at once) and makes the next
    `check()` raise `Interrupted`; a second Ctrl-C exits at once with status 130.
    safe_points=False (work that cannot stop part-way, and has nothing to keep): the first Ctrl-C
    prints `message` and exits at once with status 130.

    Outside the main thread (where Python cannot install signal handlers) it does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    reader, writer = socket.socketpair()
    reader.setblocking(False)
    writer.setblocking(False)
    done = threading.Event()

    def watch():
        count = 0
        while not done.is_set():
            ready, _, _ = select.select([reader], [], [], 0.2)
            if not ready:
                continue
            try:
                data = reader.recv(64)
            except OSError:
                continue
            for signum in data:
                if signum != signal.SIGINT:
                    continue
                count += 1
                if count == 1 and safe_points:
                    _requested.set()
                    _say(f"{message} (Ctrl-C again to quit at once)\n")
                else:
                    exit_now(EXIT_CODE, message if not safe_points else
                             "second interrupt: quitting now")

    old_handler = signal.signal(signal.SIGINT, lambda signum, frame: None)  # the watcher acts
    old_fd = signal.set_wakeup_fd(writer.fileno(), warn_on_full_buffer=False)
    thread = threading.Thread(target=watch, name="mjx-hexa-interrupts", daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join(timeout=2.0)
        signal.set_wakeup_fd(old_fd)
        signal.signal(signal.SIGINT, old_handler)
        reader.close()
        writer.close()
        _requested.clear()


def run(fn, hint, message: str = "interrupt: stopping at the next safe point",
        safe_points: bool = True, prog: str = ""):
    """`fn()` inside `stop_at_safe_points`; on `Interrupted` (or a KeyboardInterrupt) print
    "<prog>: interrupted; <hint>" and exit with status 130 via `exit_now`. Returns fn's value.

    hint: a string, or a callable returning one (evaluated after the interrupt)."""
    try:
        with stop_at_safe_points(message, safe_points):
            return fn()
    except (Interrupted, KeyboardInterrupt):
        text = hint() if callable(hint) else hint
        exit_now(EXIT_CODE, (f"{prog}: " if prog else "") + "interrupted" + (f"; {text}" if text else ""))


__all__ = ["EXIT_CODE", "Interrupted", "check", "exit_now", "requested", "run", "stop_at_safe_points"]
