"""Project-wide test setup: CPU backend, headless matplotlib. JAX stays in its default 32-bit mode:
tests of float64 code enter `gp_jax.float64()` themselves (see tests/gp_jax/conftest.py), so a test
run can never hide a missing float64 boundary behind a process-wide flag."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def scene():
    """The default float32 scene, made once per session (it is data: every test may share it)."""
    import mjx_hexa as mh

    return mh.make_scene()
