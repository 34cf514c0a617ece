"""Results folders: created and proved writable before any work, and file-system errors reported in
one line that names the config field (`run.out: ...`)."""

from __future__ import annotations

import errno
import os
import tempfile


class OutDirError(ValueError):
    """The results folder cannot be used; the message starts with the field (e.g. `run.out:`)."""


def describe(err: OSError, with_path: bool = True) -> str:
    """'<path>: <reason>' of an OSError, without the '[Errno N]' prefix."""
    reason = err.strerror or str(err)
    if err.errno == errno.ENOTDIR:
        reason += " (a part of the path is a file)"
    where = err.filename if with_path and err.filename is not None else ""
    return f"{where}: {reason}" if where else reason


def prepare(folder: str, field: str = "run.out") -> str:
    """Create `folder` (and its parents) and prove it writable by creating and removing a file.

    Returns the folder. Raises OutDirError naming `field` when it cannot be created or written."""
    if not folder:
        raise OutDirError(f"{field}: must be a folder path, got {folder!r}")
    try:
        os.makedirs(folder, exist_ok=True)
    except FileExistsError:
        raise OutDirError(f"{field}: {folder} exists and is not a folder") from None
    except OSError as e:
        raise OutDirError(f"{field}: cannot create the folder {folder}: {describe(e, False)}") from None
    if not os.path.isdir(folder):
        raise OutDirError(f"{field}: {folder} exists and is not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".write-probe-", dir=folder)
        try:
            os.write(fd, b"ok")
            os.fsync(fd)
        finally:
            os.close(fd)
            os.unlink(probe)
    except OSError as e:
        raise OutDirError(f"{field}: cannot write in {folder}: {e.strerror or e}") from None
    return folder


__all__ = ["OutDirError", "describe", "prepare"]
