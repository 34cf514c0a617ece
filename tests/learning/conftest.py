"""BO is float64: every learning test runs inside `gp_jax.float64()` (the driver enters it itself;
the tests' own GP calls need it too)."""

import pytest

import gp_jax


@pytest.fixture(autouse=True, scope="module")
def _float64():
    with gp_jax.float64():
        yield
