"""Project-wide test setup: CPU backend, headless matplotlib. JAX stays in its default 32-bit mode:
tests of float64 code enter `gp_jax.float64()` themselves (see tests/gp_jax/conftest.py), so a test
run can never hide a missing float64 boundary behind a process-wide flag."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")

import pytest  # noqa: E402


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
