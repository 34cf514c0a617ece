"""The persistent XLA compilation cache for the entry points (CLI, demo, studies): a second run of
the same program loads its executables instead of compiling them (an MJX rollout costs 5-30 s to
compile on a CPU).

JAX reads `JAX_COMPILATION_CACHE_DIR` itself; where it is not set, the entry points use a cache
under the user's cache folder. `JAX_COMPILATION_CACHE_DIR=""` turns the cache off. Library code
never calls this: importing or calling the API changes no process state.
"""

from __future__ import annotations

import os

ENV = "JAX_COMPILATION_CACHE_DIR"


def default_dir() -> str:
    """$XDG_CACHE_HOME/mjx-hexa/xla (XDG_CACHE_HOME defaults to ~/.cache)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "mjx-hexa", "xla")


def enable() -> str | None:
    """Turn the persistent cache on for this process; returns its folder (None: turned off)."""
    path = os.environ.get(ENV)
    if path == "":
        return None
    if path is None:
        import jax

        path = default_dir()
        jax.config.update("jax_compilation_cache_dir", path)
    return path
