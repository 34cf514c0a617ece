"""gp_jax is float64 throughout: every test module here runs inside `gp_jax.float64()` (module
scope, so that module-scoped fixtures run inside it too)."""

import pytest

import gp_jax


@pytest.fixture(autouse=True, scope="module")
def _float64():
    with gp_jax.float64():
        yield
