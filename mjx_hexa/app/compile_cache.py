"""How the entry points (CLI, demo, studies) compile: the persistent XLA compilation cache, so that
a second run of the same program loads its executables instead of compiling them (an MJX rollout
costs 5-30 s to compile on a CPU), and XLA's CPU code generator without its fusion emitters.

JAX reads `JAX_COMPILATION_CACHE_DIR` itself; where it is not set, the entry points use a cache
under the user's cache folder. `JAX_COMPILATION_CACHE_DIR=""` turns the cache off.

`CPU_FLAG` turns off the CPU backend's fusion emitters (openxla/xla#41173 reports their
compile-time regression from jax 0.9.0 to 0.9.1). For this project's programs on
the CPU it compiles faster and runs a lone episode faster (docs/bench/cpu_codegen.json,
docs/latency.md); it changes nothing on a GPU. XLA reads XLA_FLAGS at the process's first
computation, so it must be set before that. A flag for the same option already in XLA_FLAGS wins.
XLA aborts the process on a flag it does not know, and later XLA versions are reported to have
removed this one, so it is added only for jaxlib versions in `CPU_FLAG_JAXLIB` (inclusive); with
another jaxlib (the GPU hosts' 0.11.2 among them, untested) the entry points compile with XLA's
default.

`GPU_FLAG` turns off the GPU backend's fusion autotuner, for the entry points that ask for it
(`enable(gpu_fusion_autotuner=False)`: the random-function study). With it on, the d = 12 cells of
that study did not finish compiling in 100 s on an H100 (jaxlib 0.11.2; XLA's slow-compile alarm in
a `loop_reduce_fusion`); with it off they compile in 5.4-8.3 s
(`docs/results/random_functions_gpu/d12/`). On the CPU it changes nothing. It too is added only
for the jaxlib versions in `GPU_FLAG_JAXLIB`, where XLA knows it.

`program_store()` is the folder of traced round programs (mjx_hexa.learning.program_store) that
the entry points hand to the learning driver: `programs/` inside the compilation cache's folder, so
that one setting turns both on or off (`MJX_HEXA_PROGRAM_STORE=0` turns the program store off
alone). With both warm, a learn's start skips tracing and compiling (docs/latency.md, "The final
code on the GPU, and the warm start").

Library code never calls `enable`: importing or calling the API changes no process state, and
`program_store()` is None in a process whose entry point did not enable the cache.
"""

from __future__ import annotations

import os
import re

ENV = "JAX_COMPILATION_CACHE_DIR"
CPU_FLAG = "--xla_cpu_use_fusion_emitters=false"
# From the release whose emitters the issue above reports to the newest one tested (jaxlib 0.10.2).
CPU_FLAG_JAXLIB = ((0, 9, 1), (0, 10, 2))
GPU_FLAG = "--xla_gpu_experimental_enable_fusion_autotuner=false"
# Known to this CPU's jaxlib 0.10.2 (a no-op there) and used on the GPU hosts' 0.11.2.
GPU_FLAG_JAXLIB = ((0, 10, 2), (0, 11, 2))


def default_dir() -> str:
    """$XDG_CACHE_HOME/mjx-hexa/xla (XDG_CACHE_HOME defaults to ~/.cache)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "mjx-hexa", "xla")


def _version(text: str) -> tuple[int, ...]:
    return tuple(int(p) for p in re.findall(r"\d+", text)[:3])


def _add_flag(flag: str, versions, jaxlib_version: str | None) -> bool:
    if jaxlib_version is None:
        from jaxlib import version

        jaxlib_version = version.__version__
    lo, hi = versions
    if not lo <= _version(jaxlib_version) <= hi:
        return False
    flags = os.environ.get("XLA_FLAGS", "")
    option = flag.split("=")[0].lstrip("-")
    if any(word.split("=")[0].lstrip("-") == option for word in flags.split()):
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {flag}".strip()
    return True


def add_cpu_flag(jaxlib_version: str | None = None) -> bool:
    """Add `CPU_FLAG` to XLA_FLAGS unless a flag there names the same option or the installed
    jaxlib (or `jaxlib_version`) is outside `CPU_FLAG_JAXLIB`; returns whether it was added."""
    return _add_flag(CPU_FLAG, CPU_FLAG_JAXLIB, jaxlib_version)


def add_gpu_flag(jaxlib_version: str | None = None) -> bool:
    """`add_cpu_flag` for `GPU_FLAG` and `GPU_FLAG_JAXLIB`."""
    return _add_flag(GPU_FLAG, GPU_FLAG_JAXLIB, jaxlib_version)


_ENABLED: list[str | None] = [None]  # the folder `enable` turned on in this process


def enable(gpu_fusion_autotuner: bool = True) -> str | None:
    """Turn the persistent cache on for this process and `add_cpu_flag` (and `add_gpu_flag` if
    not gpu_fusion_autotuner); returns the cache folder (None: turned off)."""
    add_cpu_flag()
    if not gpu_fusion_autotuner:
        add_gpu_flag()
    path = os.environ.get(ENV)
    if path == "":
        _ENABLED[0] = None
        return None
    import jax

    if path is None:
        path = default_dir()
        jax.config.update("jax_compilation_cache_dir", path)
    # JAX keeps only programs that took >= 1 s to compile by default; a learn's start also
    # compiles small ones (the initial states' program, 0.3-1 s), each again in every process.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    _ENABLED[0] = path
    return path


PROGRAMS_ENV = "MJX_HEXA_PROGRAM_STORE"  # "0": keep the compilation cache, trace every process


def program_store():
    """The ProgramStore under the folder `enable` turned on (`programs/` in it), or None when this
    process did not enable the cache or turned it off, or when MJX_HEXA_PROGRAM_STORE is "0" (the
    executables stay cached; the round programs are traced in every process)."""
    if _ENABLED[0] is None or os.environ.get(PROGRAMS_ENV) == "0":
        return None
    from mjx_hexa.learning.program_store import ProgramStore

    return ProgramStore(os.path.join(_ENABLED[0], "programs"))
