"""Synthetic benchmark functions carrying their facts (bounds, optimum value and locations).

Each `TestFunction` is called on a batch X: (q, d) -> (q,), jittable. By default it returns
the MAXIMISATION form (the negated classical function), so BO maximises it and
`optimum_value` is the maximum; `maximize=False` gives the classical minimisation form.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import jax.numpy as jnp
import numpy as np

_F64 = jnp.float64


@dataclasses.dataclass(frozen=True)
class TestFunction:
    """name; dims; bounds (2, d); minimum of the classical form and its locations (k, d).

    __call__(X (q, d)) -> (q,) in maximisation form when maximize is True.
    """

    name: str
    dims: int
    bounds: np.ndarray
    min_value: float
    minimizers: np.ndarray
    fn: Callable = dataclasses.field(repr=False)
    maximize: bool = True

    __test__ = False  # not a pytest class

    @property
    def optimum_value(self) -> float:
        """Best value in the form this object returns (maximum if maximize, else minimum)."""
        return -self.min_value if self.maximize else self.min_value

    @property
    def optimizers(self) -> np.ndarray:
        return self.minimizers

    def __call__(self, X):
        v = self.fn(jnp.atleast_2d(jnp.asarray(X, _F64)))
        return -v if self.maximize else v

    def minimization(self) -> TestFunction:
        return dataclasses.replace(self, maximize=False)


def _branin(X):
    x1, x2 = X[:, 0], X[:, 1]
    b = 5.1 / (4.0 * math.pi**2)
    c = 5.0 / math.pi
    t = 1.0 / (8.0 * math.pi)
    return (x2 - b * x1**2 + c * x1 - 6.0) ** 2 + 10.0 * (1.0 - t) * jnp.cos(x1) + 10.0


_H6_ALPHA = np.array([1.0, 1.2, 3.0, 3.2])
_H6_A = np.array(
    [
        [10, 3, 17, 3.5, 1.7, 8],
        [0.05, 10, 17, 0.1, 8, 14],
        [3, 3.5, 1.7, 10, 17, 8],
        [17, 8, 0.05, 10, 0.1, 14],
    ]
)
_H6_P = 1e-4 * np.array(
    [
        [1312, 1696, 5569, 124, 8283, 5886],
        [2329, 4135, 8307, 3736, 1004, 9991],
        [2348, 1451, 3522, 2883, 3047, 6650],
        [4047, 8828, 8732, 5743, 1091, 381],
    ]
)


def _hartmann6(X):
    inner = jnp.sum(_H6_A[None] * (X[:, None, :] - _H6_P[None]) ** 2, axis=-1)  # (q, 4)
    return -jnp.sum(_H6_ALPHA[None] * jnp.exp(-inner), axis=-1)


def _ackley(X):
    d = X.shape[1]
    a = -20.0 * jnp.exp(-0.2 * jnp.sqrt(jnp.sum(X**2, axis=1) / d))
    b = -jnp.exp(jnp.sum(jnp.cos(2.0 * math.pi * X), axis=1) / d)
    return a + b + 20.0 + math.e


def _rosenbrock(X):
    return jnp.sum(100.0 * (X[:, 1:] - X[:, :-1] ** 2) ** 2 + (X[:, :-1] - 1.0) ** 2, axis=1)


def branin(maximize: bool = True) -> TestFunction:
    """Branin on [-5, 10] x [0, 15]; classical minimum 0.397887 at three points."""
    return TestFunction(
        "branin",
        2,
        np.array([[-5.0, 0.0], [10.0, 15.0]]),
        0.39788735772973816,
        np.array([[-math.pi, 12.275], [math.pi, 2.275], [9.42477796, 2.475]]),
        _branin,
        maximize,
    )


def hartmann6(maximize: bool = True) -> TestFunction:
    """Hartmann-6 on [0, 1]^6; classical minimum -3.32237."""
    return TestFunction(
        "hartmann6",
        6,
        np.array([np.zeros(6), np.ones(6)]),
        -3.3223680114155147,
        np.array([[0.20168952, 0.15001069, 0.47687398, 0.27533243, 0.31165162, 0.65730054]]),
        _hartmann6,
        maximize,
    )


def ackley(dims: int = 2, maximize: bool = True) -> TestFunction:
    """Ackley (a=20, b=0.2, c=2 pi) on [-32.768, 32.768]^d; minimum 0 at the origin."""
    return TestFunction(
        f"ackley{dims}",
        dims,
        np.array([np.full(dims, -32.768), np.full(dims, 32.768)]),
        0.0,
        np.zeros((1, dims)),
        _ackley,
        maximize,
    )


def rosenbrock(dims: int = 2, maximize: bool = True) -> TestFunction:
    """Rosenbrock on [-5, 10]^d (d >= 2); minimum 0 at (1, ..., 1)."""
    if dims < 2:
        raise ValueError(f"dims must be >= 2 for rosenbrock, got {dims}")
    return TestFunction(
        f"rosenbrock{dims}",
        dims,
        np.array([np.full(dims, -5.0), np.full(dims, 10.0)]),
        0.0,
        np.ones((1, dims)),
        _rosenbrock,
        maximize,
    )


# --------------------------------------------------------------------------- GP regression data
def regression_problem(seed: int, n: int, dims: int, relevant: int, noise_std: float):
    """A deterministic GP-fitting data set: X: (n, dims) uniform on the unit cube and
    y: (n,) standardised (mean 0, std 1) values of a smooth function of the first `relevant`
    inputs plus Gaussian noise (noise_std before standardising); the other inputs are irrelevant,
    so their ML-II lengthscales should run to the upper bound. numpy arrays, float64.
    """
    rng = np.random.default_rng(seed)
    X = rng.uniform(0.0, 1.0, (n, dims))
    w = rng.uniform(2.0, 6.0, relevant)
    phase = rng.uniform(0.0, 2.0 * math.pi, relevant)
    f = np.sum(np.sin(w * X[:, :relevant] + phase), axis=1) + 0.5 * X[:, 0] * X[:, relevant - 1]
    y = f + noise_std * rng.normal(size=n)
    return X, (y - y.mean()) / y.std()


# Fixed problems on which `fit_gp` is checked against scikit-learn's L-BFGS-B with restarts
# (tests/gp_jax/test_gpjax_fit_sklearn.py, benchmarks/gp_fit_vs_sklearn.py).
REGRESSION_PROBLEMS = {
    "d5_two_irrelevant_rbf": dict(kernel="rbf", seed=0, n=50, dims=5, relevant=3, noise_std=0.05),
    "d5_two_irrelevant_matern52": dict(kernel="matern52", seed=0, n=50, dims=5, relevant=3, noise_std=0.05),
    "d5_two_irrelevant_noisy_rbf": dict(kernel="rbf", seed=1, n=50, dims=5, relevant=3, noise_std=0.3),
    "d5_two_irrelevant_noisy_matern52": dict(kernel="matern52", seed=1, n=50, dims=5, relevant=3, noise_std=0.3),
    "d5_all_relevant_matern52": dict(kernel="matern52", seed=2, n=50, dims=5, relevant=5, noise_std=0.1),
    "d5_one_relevant_rbf": dict(kernel="rbf", seed=3, n=50, dims=5, relevant=1, noise_std=0.1),
}
