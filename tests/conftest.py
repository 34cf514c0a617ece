"""Project-wide test setup: CPU backend, headless matplotlib. JAX stays in its default 32-bit mode:
tests of float64 code enter `gp_jax.float64()` themselves (see tests/gp_jax/conftest.py), so a test
run can never hide a missing float64 boundary behind a process-wide flag.

MJX_HEXA_TEST_COMPILE_REPORT=path.json writes, per test, the seconds JAX spent tracing, lowering
and compiling (XLA compiles, persistent-cache hits) and the names of what it compiled: the suite is
compile-dominated, and this says which tests compile what (docs/testing.md)."""

import json
import os
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")

import pytest  # noqa: E402

from mjx_hexa.app import compile_cache  # noqa: E402

# The tests compile as the entry points do (XLA's CPU flag, mjx_hexa/app/compile_cache.py): the
# same arithmetic as `mjx-hexa` on a CPU. Set before the first computation, inherited by the
# subprocess tests.
compile_cache.add_cpu_flag()


@pytest.fixture(scope="session")
def scene():
    """The default float32 scene, made once per session (it is data: every test may share it).
    MJX_HEXA_SOLVER_ITERATIONS=N runs the tests at another solver setting (e.g. 1, the old one with
    the Euler motor filter, to see which physics facts it breaks)."""
    import mjx_hexa as mh

    iterations = os.environ.get("MJX_HEXA_SOLVER_ITERATIONS")
    if iterations:
        return mh.make_scene(mh.HexaParams(solver_iterations=int(iterations), motor_dyntype="filter"))
    return mh.make_scene()


@pytest.fixture()
def run_example(monkeypatch, capsys):
    """Run a script of examples/ as `__main__` in this process with the given arguments and return
    what it printed. In-process, its programs are traced and compiled in the test's process, so a
    test that checks its numbers with the same evaluate call reuses them (a subprocess paid its own
    interpreter start, imports and traces)."""
    import runpy
    import sys

    def run(path, *args):
        monkeypatch.setattr(sys, "argv", [path, *args])
        runpy.run_path(path, run_name="__main__")
        return capsys.readouterr().out

    return run


# ------------------------------------------------------------------ opt-in compile-time report
_REPORT = os.environ.get("MJX_HEXA_TEST_COMPILE_REPORT")
_EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace_s",
           "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
           "/jax/core/compile/backend_compile_duration": "compile_s"}
_per_test: dict = {}
_current = ["(collection)"]


def _on_duration(event, secs, **kw):
    key = _EVENTS.get(event)
    if key is None:
        return
    row = _per_test.setdefault(_current[0], dict(trace_s=0.0, lower_s=0.0, compile_s=0.0,
                                                 compiled=[]))
    row[key] += secs
    if key == "compile_s":
        row["compiled"].append([kw.get("fun_name", "?"), round(secs, 2)])


def _on_event(event, **kw):
    if event == "/jax/compilation_cache/cache_hits":
        row = _per_test.setdefault(_current[0], dict(trace_s=0.0, lower_s=0.0, compile_s=0.0,
                                                     compiled=[]))
        row["cache_hits"] = row.get("cache_hits", 0) + 1


if _REPORT:
    import jax

    jax.monitoring.register_event_duration_secs_listener(_on_duration)
    jax.monitoring.register_event_listener(_on_event)

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        _current[0] = item.nodeid
        t0 = time.perf_counter()
        yield
        _per_test.setdefault(item.nodeid, dict(trace_s=0.0, lower_s=0.0, compile_s=0.0,
                                               compiled=[]))["wall_s"] = time.perf_counter() - t0
        _current[0] = "(between tests)"

    def pytest_sessionfinish(session):
        worker = os.environ.get("PYTEST_XDIST_WORKER")
        path = _REPORT if worker is None else f"{_REPORT}.{worker}"
        rows = {k: {n: (round(v, 2) if isinstance(v, float) else v) for n, v in r.items()}
                for k, r in _per_test.items()}
        with open(path, "w") as f:
            json.dump(rows, f, indent=1)
