"""Stationary covariance kernels (RBF, Matern 3/2, Matern 5/2) as pytrees, with `+`/`*` composition."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

_F64 = jnp.float64


def softplus(x):
    """Positive map used for every hyperparameter: log(1 + exp(x))."""
    return jnp.logaddexp(x, 0.0)


def inverse_softplus(y):
    """Inverse of `softplus` for y > 0, stable for small and large y."""
    y = jnp.asarray(y, _F64)
    return y + jnp.log(-jnp.expm1(-y))


class Kernel:
    """Base class: subclasses define `evaluate(x1, x2)` for one pair of points (d,), (d,)."""

    def evaluate(self, x1, x2):  # pragma: no cover - abstract
        raise NotImplementedError

    def __call__(self, x1, x2):
        return self.evaluate(x1, x2)

    def gram(self, X1, X2):
        """Covariance matrix. X1: (n, d), X2: (m, d) -> (n, m)."""
        X1 = jnp.asarray(X1, _F64)
        X2 = jnp.asarray(X2, _F64)
        return jax.vmap(lambda a: jax.vmap(lambda b: self.evaluate(a, b))(X2))(X1)

    def diag(self, X):
        """Diagonal of gram(X, X). X: (n, d) -> (n,)."""
        X = jnp.asarray(X, _F64)
        return jax.vmap(lambda a: self.evaluate(a, a))(X)

    def __add__(self, other):
        return Sum(self, other)

    def __mul__(self, other):
        return Product(self, other)


@dataclasses.dataclass(frozen=True)
class Stationary(Kernel):
    """Kernel k(r) of the scaled distance r = |(x1 - x2) / lengthscale|, times variance.

    Leaves are unconstrained: lengthscale = softplus(raw_lengthscale) (shape (d,)),
    variance = softplus(raw_variance) (scalar).
    """

    raw_lengthscale: jax.Array
    raw_variance: jax.Array

    @classmethod
    def create(cls, lengthscale, variance=1.0):
        """Build from positive values. lengthscale: scalar or (d,); variance: scalar."""
        ls = jnp.atleast_1d(jnp.asarray(lengthscale, _F64))
        return cls(inverse_softplus(ls), inverse_softplus(jnp.asarray(variance, _F64)))

    @property
    def lengthscale(self):
        return softplus(self.raw_lengthscale)

    @property
    def variance(self):
        return softplus(self.raw_variance)

    def _scaled_sqdist(self, x1, x2):
        diff = (jnp.asarray(x1, _F64) - jnp.asarray(x2, _F64)) / self.lengthscale
        return jnp.sum(diff * diff)

    @staticmethod
    def _safe_dist(r2):
        # sqrt has an infinite derivative at 0; the double-where keeps gradients finite on the diagonal
        # (the threshold absorbs the rounding of the matmul form of gram, where r2 is ~1e-16, not 0).
        pos = r2 > 1e-12
        return jnp.where(pos, jnp.sqrt(jnp.where(pos, r2, 1.0)), 0.0)

    def evaluate(self, x1, x2):
        return self.from_sqdist(self._scaled_sqdist(x1, x2))

    def gram(self, X1, X2):
        """Covariance matrix via |a|^2 + |b|^2 - 2 a.b of the scaled inputs: (n, d), (m, d) -> (n, m).

        A matmul instead of a vmap over pairs, so neither the value nor its gradient builds
        (n, m, d) arrays (they dominated the vmapped hyperparameter fit)."""
        a = jnp.asarray(X1, _F64) / self.lengthscale
        b = jnp.asarray(X2, _F64) / self.lengthscale
        r2 = jnp.sum(a * a, -1)[:, None] + jnp.sum(b * b, -1)[None, :] - 2.0 * a @ b.T
        return self.from_sqdist(jnp.maximum(r2, 0.0))


@dataclasses.dataclass(frozen=True)
class RBF(Stationary):
    """Squared-exponential kernel: variance * exp(-r^2 / 2)."""

    def from_sqdist(self, r2):
        return self.variance * jnp.exp(-0.5 * r2)

    # Spectral density of the unit-lengthscale kernel is a standard normal.
    nu = math.inf


@dataclasses.dataclass(frozen=True)
class Matern32(Stationary):
    """Matern 3/2 kernel: variance * (1 + sqrt(3) r) exp(-sqrt(3) r)."""

    nu = 1.5

    def from_sqdist(self, r2):
        r = math.sqrt(3.0) * self._safe_dist(r2)
        return self.variance * (1.0 + r) * jnp.exp(-r)


@dataclasses.dataclass(frozen=True)
class Matern52(Stationary):
    """Matern 5/2 kernel: variance * (1 + sqrt(5) r + 5 r^2 / 3) exp(-sqrt(5) r)."""

    nu = 2.5

    def from_sqdist(self, r2):
        r = math.sqrt(5.0) * self._safe_dist(r2)
        return self.variance * (1.0 + r + 5.0 * r2 / 3.0) * jnp.exp(-r)


@dataclasses.dataclass(frozen=True)
class Sum(Kernel):
    """k1 + k2."""

    k1: Kernel
    k2: Kernel

    def evaluate(self, x1, x2):
        return self.k1.evaluate(x1, x2) + self.k2.evaluate(x1, x2)


@dataclasses.dataclass(frozen=True)
class Product(Kernel):
    """k1 * k2."""

    k1: Kernel
    k2: Kernel

    def evaluate(self, x1, x2):
        return self.k1.evaluate(x1, x2) * self.k2.evaluate(x1, x2)


for _cls in (RBF, Matern32, Matern52):
    jax.tree_util.register_dataclass(
        _cls, data_fields=["raw_lengthscale", "raw_variance"], meta_fields=[]
    )
for _cls in (Sum, Product):
    jax.tree_util.register_dataclass(_cls, data_fields=["k1", "k2"], meta_fields=[])


KERNELS = {"rbf": RBF, "matern32": Matern32, "matern52": Matern52}


def make_kernel(kind: str, lengthscale, variance=1.0) -> Stationary:
    """Kernel of a named kind ("rbf", "matern32", "matern52") from positive values."""
    if kind not in KERNELS:
        raise ValueError(f"kernel_kind must be one of {sorted(KERNELS)}, got {kind!r}")
    return KERNELS[kind].create(lengthscale, variance)


def sample_spectral_frequencies(key, kernel: Stationary, num_features: int):
    """Frequencies w ~ spectral density of `kernel`, scaled by its lengthscales.

    RBF: w = z / lengthscale with z ~ N(0, I). Matern nu: multivariate Student-t with
    2 nu degrees of freedom, w = z * sqrt(2 nu / u) / lengthscale, u ~ chi^2(2 nu).

    Returns: (num_features, d) float64.
    """
    if not isinstance(kernel, Stationary):
        raise ValueError(
            "kernel must be a stationary base kernel (RBF, Matern32, Matern52) for spectral sampling"
        )
    d = kernel.raw_lengthscale.shape[-1]
    kz, ku = jax.random.split(key)
    z = jax.random.normal(kz, (num_features, d), _F64)
    if math.isinf(kernel.nu):
        scale = jnp.ones((num_features, 1), _F64)
    else:
        u = 2.0 * jax.random.gamma(ku, kernel.nu, (num_features, 1), _F64)
        scale = jnp.sqrt(2.0 * kernel.nu / u)
    return z * scale / kernel.lengthscale
