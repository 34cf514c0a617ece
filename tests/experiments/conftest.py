"""The studies run BO (float64): every test here runs inside `gp_jax.float64()`, as the runners do."""

import pytest

import gp_jax


@pytest.fixture(autouse=True, scope="module")
def _float64():
    with gp_jax.float64():
        yield
