"""One writer per run folder: an exclusive `flock` on `<folder>/run.lock`, held for the whole run.

The kernel drops the lock when its holder exits or is killed, so a crash never leaves a stale lock;
the file itself stays and names the last holder (pid, host, start time, command), which is what a
second writer is told. `flock` locks are reliable on local file systems; on NFS they depend on the
server (Linux NFS clients emulate them with POSIX locks).
"""

from __future__ import annotations

import datetime
import fcntl
import json
import os
import socket
import sys

LOCK_NAME = "run.lock"


class RunLockedError(RuntimeError):
    """Another process holds the run folder's lock."""


class RunLock:
    """An acquired lock; `release()` frees it, as does leaving `with acquire(folder):`."""

    def __init__(self, path: str, fd: int):
        self.path, self._fd = path, fd

    def release(self) -> None:
        if self._fd is not None:
            try:
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            finally:
                os.close(self._fd)
                self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def _command() -> str:
    prog = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else "python"
    prog = "mjx-hexa" if prog in ("cli.py", "mjx-hexa") else prog
    return " ".join([prog, *sys.argv[1:]])


def holder(folder: str) -> dict | None:
    """What the lock file of `folder` says about its (last) holder, or None."""
    try:
        with open(os.path.join(folder, LOCK_NAME), encoding="utf-8") as f:
            info = json.loads(f.read() or "null")
    except (OSError, ValueError):
        return None
    return info if isinstance(info, dict) else None


def acquire(folder: str, field: str = "run.out") -> RunLock:
    """Take the exclusive lock of an existing folder without waiting.

    Raises:
      RunLockedError: another process holds it; the message names the holder and `field`.
    """
    path = os.path.join(folder, LOCK_NAME)
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        info = holder(folder)
        who = ("another process (its lock file gives no details yet)" if info is None else
               f"pid {info.get('pid')} on {info.get('host')}, started {info.get('started')}"
               + (f": {info['command']}" if info.get("command") else ""))
        raise RunLockedError(f"{field}: {folder} is in use by {who}. Only one process may write a "
                             f"run folder; wait for it to end, or choose another {field}") from None
    except BaseException:
        os.close(fd)
        raise
    info = dict(pid=os.getpid(), host=socket.gethostname(),
                started=datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
                command=_command())
    os.ftruncate(fd, 0)
    os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
    os.fsync(fd)
    return RunLock(path, fd)


__all__ = ["LOCK_NAME", "RunLock", "RunLockedError", "acquire", "holder"]
