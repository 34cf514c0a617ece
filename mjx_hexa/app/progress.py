"""Progress reporting for long commands: a tqdm bar with rate and ETA, quiet under CI or a non-TTY."""

from __future__ import annotations

import os
import sys

MODES = ("auto", "always", "never")


def enabled(mode: str = "auto", stream=None) -> bool:
    """Whether to draw progress: "always", "never", or "auto" = stderr is a TTY and CI is not set."""
    if mode not in MODES:
        raise ValueError(f"progress: must be one of {list(MODES)}, got {mode!r}")
    if mode != "auto":
        return mode == "always"
    if os.environ.get("CI", "").strip().lower() in ("1", "true", "yes"):
        return False
    stream = sys.stderr if stream is None else stream
    return bool(getattr(stream, "isatty", lambda: False)())


class _NoBar:
    def update(self, n=1):
        pass

    def set_postfix_str(self, s):
        pass

    def write(self, s):
        pass

    def close(self):
        pass


class _Bar:
    def __init__(self, bar):
        self._bar = bar

    def update(self, n=1):
        self._bar.update(n)

    def set_postfix_str(self, s):
        self._bar.set_postfix_str(s, refresh=False)

    def write(self, s):
        self._bar.write(s, file=sys.stderr)

    def close(self):
        self._bar.close()


def bar(total: int, initial: int = 0, desc: str = "", unit: str = "ep", on: bool = True):
    """A progress bar on stderr (a no-op when `on` is False or tqdm is missing)."""
    if not on:
        return _NoBar()
    try:
        from tqdm import tqdm
    except ImportError:  # tqdm is the optional `progress` extra
        return _NoBar()
    return _Bar(tqdm(total=total, initial=initial, desc=desc, unit=unit, file=sys.stderr,
                     dynamic_ncols=True, smoothing=0.1))
