"""gp_jax is float64 throughout: every test here runs inside `gp_jax.float64()`."""

import pytest

import gp_jax


@pytest.fixture(autouse=True)
def _float64():
    with gp_jax.float64():
        yield
