"""How the entry points (CLI, demo, studies) compile: the persistent XLA compilation cache, so that
a second run of the same program loads its executables instead of compiling them (an MJX rollout
costs 5-30 s to compile on a CPU), and XLA's CPU code generator without its fusion emitters.

JAX reads `JAX_COMPILATION_CACHE_DIR` itself; where it is not set, the entry points use a cache
under the user's cache folder. `JAX_COMPILATION_CACHE_DIR=""` turns the cache off.

`CPU_FLAG` turns off the CPU backend's fusion emitters, the code generator XLA switched to in
jax 0.9.1 (openxla/xla#41173 reports its compile-time regression). For this project's programs on
the CPU it halves the compile and runs the episode faster (docs/bench/cpu_codegen.json,
docs/latency.md); it changes nothing on a GPU. XLA reads XLA_FLAGS at the process's first
computation, so it must be set before that. A flag for the same option already in XLA_FLAGS wins.

Library code never calls this: importing or calling the API changes no process state.
"""

from __future__ import annotations

import os

ENV = "JAX_COMPILATION_CACHE_DIR"
CPU_FLAG = "--xla_cpu_use_fusion_emitters=false"


def default_dir() -> str:
    """$XDG_CACHE_HOME/mjx-hexa/xla (XDG_CACHE_HOME defaults to ~/.cache)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "mjx-hexa", "xla")


def add_cpu_flag() -> None:
    """Add `CPU_FLAG` to XLA_FLAGS unless that names the option already."""
    flags = os.environ.get("XLA_FLAGS", "")
    if CPU_FLAG.split("=")[0] not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {CPU_FLAG}".strip()


def enable() -> str | None:
    """Turn the persistent cache on for this process and `add_cpu_flag`; returns the cache folder
    (None: turned off)."""
    add_cpu_flag()
    path = os.environ.get(ENV)
    if path == "":
        return None
    if path is None:
        import jax

        path = default_dir()
        jax.config.update("jax_compilation_cache_dir", path)
    return path
