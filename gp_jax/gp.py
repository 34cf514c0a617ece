"""Exact GP regression on masked (fixed-size, padded) data buffers, in float64.

All functions here work in *model space*: inputs in the unit cube and standardised
outputs. `prepare_data` / `DataScaling` hold the explicit map from original units.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from . import kernels as kern
from . import linalg, validation

_F64 = jnp.float64
NOISE_FLOOR = 1e-6
# Diagonal jitter tried in turn until the Cholesky factor is finite. 0 first: a gram that
# factors as it is (the noise floor makes that the rule) is left exact.
JITTER_LADDER = (0.0, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2)
MEAN_KINDS = ("zero", "constant")


# --------------------------------------------------------------------------- parameters
@dataclasses.dataclass(frozen=True)
class GPParams:
    """GP hyperparameters (all leaves unconstrained).

    kernel: a Kernel pytree; raw_noise: noise variance = softplus(raw_noise) + noise_floor;
    mean: constant mean (ignored when mean_kind == "zero"). Static: mean_kind, noise_floor.
    """

    kernel: kern.Kernel
    raw_noise: jax.Array
    mean: jax.Array
    mean_kind: str = "constant"
    noise_floor: float = NOISE_FLOOR

    @classmethod
    def create(cls, kernel, noise=1e-3, mean=0.0, mean_kind="constant", noise_floor=NOISE_FLOOR):
        """From positive values: noise is the total noise variance (must exceed noise_floor)."""
        validation.check_choice(mean_kind, "mean_kind", MEAN_KINDS)
        extra = jnp.maximum(jnp.asarray(noise, _F64) - noise_floor, 1e-12)
        return cls(kernel, kern.inverse_softplus(extra), jnp.asarray(mean, _F64), mean_kind, noise_floor)

    @property
    def noise(self):
        return kern.softplus(self.raw_noise) + self.noise_floor

    @property
    def mean_value(self):
        return self.mean if self.mean_kind == "constant" else jnp.zeros_like(self.mean)


jax.tree_util.register_dataclass(
    GPParams, data_fields=["kernel", "raw_noise", "mean"], meta_fields=["mean_kind", "noise_floor"]
)


# --------------------------------------------------------------------------- scaling
@dataclasses.dataclass(frozen=True)
class DataScaling:
    """Map between original units and model space.

    lower, upper: (d,) input bounds -> unit cube; y_mean, y_std: output standardisation.
    """

    lower: jax.Array
    upper: jax.Array
    y_mean: jax.Array
    y_std: jax.Array

    def to_unit(self, x):
        return (jnp.asarray(x, _F64) - self.lower) / (self.upper - self.lower)

    def from_unit(self, u):
        return self.lower + jnp.asarray(u, _F64) * (self.upper - self.lower)

    def standardize(self, y):
        return (jnp.asarray(y, _F64) - self.y_mean) / self.y_std

    def unstandardize(self, mean, var=None):
        """Model-space mean (and variance) -> original units."""
        m = self.y_mean + self.y_std * mean
        return m if var is None else (m, var * self.y_std**2)


jax.tree_util.register_dataclass(
    DataScaling, data_fields=["lower", "upper", "y_mean", "y_std"], meta_fields=[]
)


def masked_mean_std(y, mask):
    """Mean and std of y over mask; std floored at 1e-9 (all-equal data -> std 1)."""
    y = jnp.asarray(y, _F64)
    m = jnp.asarray(mask, bool)
    n = jnp.maximum(jnp.sum(m), 1)
    mu = jnp.sum(jnp.where(m, y, 0.0)) / n
    var = jnp.sum(jnp.where(m, (y - mu) ** 2, 0.0)) / n
    std = jnp.sqrt(var)
    return mu, jnp.where(std > 1e-9, std, 1.0)


def prepare_data(X, y, mask, bounds):
    """Scale X: (n, d) to the unit cube given bounds: (2, d) and standardise y: (n,) over mask.

    Returns (X_unit (n, d), y_std (n,), DataScaling). Padded rows of y are set to 0.
    """
    validation.check_bounds(bounds)
    validation.check_data(X, y, mask)
    bounds = jnp.asarray(bounds, _F64)
    mask = jnp.asarray(mask, bool)
    mu, sd = masked_mean_std(y, mask)
    s = DataScaling(bounds[0], bounds[1], mu, sd)
    ys = jnp.where(mask, s.standardize(jnp.where(mask, y, 0.0)), 0.0)
    return s.to_unit(X), ys, s


# --------------------------------------------------------------------------- linear algebra
def masked_gram(params: GPParams, X, mask):
    """Noisy covariance on the buffer, padded rows decoupled: (n, n).

    Observed block: K + noise I. Padded rows/cols: identity, so they leave the
    Cholesky factor, the solves and the log-determinant unchanged (whatever X holds there,
    NaN included: those rows are zeroed before the kernel sees them, so no gradient is NaN).
    """
    m = jnp.asarray(mask, bool)
    X = observed_rows(X, m)
    K = params.kernel.gram(X, X)
    both = m[:, None] & m[None, :]
    K = jnp.where(both, K, 0.0)
    return K + jnp.diag(jnp.where(m, params.noise, 1.0))


def observed_rows(X, mask):
    """X: (n, d) with the rows outside mask set to 0 (padding may hold anything, NaN included)."""
    X = jnp.asarray(X, _F64)
    return jnp.where(jnp.asarray(mask, bool)[:, None], X, 0.0)


def _observed_eye(K, mask):
    """Identity on the observed rows of K's buffer (all rows when mask is None): where jitter goes."""
    m = jnp.ones((K.shape[-1],), bool) if mask is None else jnp.asarray(mask, bool)
    return jnp.diag(m.astype(K.dtype))


def _factor_with_jitter(K, mask, ladder=JITTER_LADDER):
    """Non-differentiable (L, jitter): the Cholesky factor of K + j I (j on observed rows) for
    the first j in `ladder` that gives a finite factor, found in a while_loop that carries the
    factor, so the common case costs one factorisation."""
    eye = _observed_eye(K, mask)
    levels = jnp.asarray(ladder, K.dtype)
    Ks = jax.lax.stop_gradient(K)

    def cond(state):
        i, done, _ = state
        return (~done) & (i < len(ladder))

    def body(state):
        i, _, _ = state
        L = linalg.cholesky(Ks + levels[i] * eye)
        good = jnp.all(jnp.isfinite(L))
        return jnp.where(good, i, i + 1), good, L

    # Level 0 outside the loop: when it succeeds (the common case) the loop runs no iteration.
    L0 = linalg.cholesky(Ks + levels[0] * eye)
    good0 = jnp.all(jnp.isfinite(L0))
    i0 = jnp.where(good0, 0, 1)
    i, _, L = jax.lax.while_loop(cond, body, (i0, good0, L0))
    return L, levels[jnp.minimum(i, len(ladder) - 1)]


def cholesky_with_jitter(K, mask=None, ladder=JITTER_LADDER):
    """Cholesky factor of K + j I for the first j in `ladder` that gives a finite factor.

    Jittable: the level is chosen in a while_loop on stop_gradient(K) (cheap: usually the
    first level succeeds); the returned factor is recomputed outside the loop so it stays
    differentiable. Jitter is added only on observed rows (mask). Returns (L, jitter).
    """
    _, jitter = _factor_with_jitter(K, mask, ladder)
    return linalg.cholesky(K + jitter * _observed_eye(K, mask)), jitter


def lower_triangular_inverse(L):
    """L^-1 for a lower-triangular L: (n, n).

    Solved as X L = I (right-side, untransposed): on CPU this variant of XLA's triangular
    solve is ~100x faster than the left-side/transposed ones, and with L^-1 in hand every
    later solve is a matmul (fast and trivially differentiable on any device). Like every
    factorisation here it goes through `gp_jax.linalg` (one matrix at a time under vmap on CPU).
    """
    return linalg.lower_triangular_inverse(L)


@jax.custom_vjp
def quad_and_logdet(K, r, L):
    """(r^T K^-1 r, log det K) for symmetric positive-definite K: (n, n), r: (n,), given its
    Cholesky factor L (treated as a function of K: no cotangent flows into L itself).

    Custom VJP: d/dK = -g_q a a^T + g_l K^-1 with a = K^-1 r, so no Cholesky derivative
    (and no slow triangular solves) is ever formed.
    """
    Li = lower_triangular_inverse(L)
    v = Li @ r
    return jnp.dot(v, v), 2.0 * jnp.sum(jnp.log(jnp.diagonal(L)))


def _quad_logdet_fwd(K, r, L):
    Li = lower_triangular_inverse(L)
    v = Li @ r
    Kinv = Li.T @ Li
    a = Li.T @ v
    return (jnp.dot(v, v), 2.0 * jnp.sum(jnp.log(jnp.diagonal(L)))), (Kinv, a, L)


def _quad_logdet_bwd(res, g):
    Kinv, a, L = res
    gq, gl = g
    return (-gq * jnp.outer(a, a) + gl * Kinv, 2.0 * gq * a, jnp.zeros_like(L))


quad_and_logdet.defvjp(_quad_logdet_fwd, _quad_logdet_bwd)


def _residual(params, y, mask):
    return jnp.where(mask, jnp.asarray(y, _F64) - params.mean_value, 0.0)


def log_marginal_likelihood(params: GPParams, X, y, mask):
    """log p(y | X, params) over the observed rows only.

    Args: X: (n, d) model-space inputs; y: (n,) model-space outputs; mask: (n,) bool.
    Returns: scalar float64. Padded rows contribute exactly nothing.
    """
    validation.check_data(X, y, mask)
    X = jnp.asarray(X, _F64)
    mask = jnp.asarray(mask, bool)
    r = _residual(params, y, mask)
    K = masked_gram(params, X, mask)
    L, jitter = _factor_with_jitter(K, mask)  # one factorisation, reused by the VJP
    K = K + jnp.diag(jnp.where(mask, jitter, 0.0))
    # Padded rows are identity rows of K: they add 0 to both terms.
    quad, logdet = quad_and_logdet(K, r, L)
    n_obs = jnp.sum(mask)
    return -0.5 * quad - 0.5 * logdet - 0.5 * n_obs * jnp.log(2.0 * jnp.pi)


# --------------------------------------------------------------------------- posterior
@dataclasses.dataclass(frozen=True)
class Posterior:
    """GP posterior conditioned on a masked buffer (model space).

    X: (n, d); mask: (n,); L: (n, n) Cholesky of the masked noisy gram (jitter included);
    L_inv: (n, n) its inverse; alpha: (n,) = K^-1 (y - m) (zero on padded rows).
    """

    params: GPParams
    X: jax.Array
    mask: jax.Array
    L: jax.Array
    L_inv: jax.Array
    alpha: jax.Array

    def mean_and_var(self, xq):
        """Latent mean and variance at one point xq: (d,) -> (scalar, scalar)."""
        return mean_and_var(self, xq)


jax.tree_util.register_dataclass(
    Posterior, data_fields=["params", "X", "mask", "L", "L_inv", "alpha"], meta_fields=[]
)


def posterior(params: GPParams, X, y, mask) -> Posterior:
    """Condition the GP on the observed rows of a buffer X: (n, d), y: (n,), mask: (n,)."""
    validation.check_data(X, y, mask)
    mask = jnp.asarray(mask, bool)
    X = observed_rows(X, mask)
    r = _residual(params, y, mask)
    L, _ = cholesky_with_jitter(masked_gram(params, X, mask), mask)
    Li = lower_triangular_inverse(L)
    alpha = Li.T @ (Li @ r)
    return Posterior(params, X, mask, L, Li, jnp.where(mask, alpha, 0.0))


def _cross(post: Posterior, Xq):
    Kx = post.params.kernel.gram(jnp.asarray(Xq, _F64), post.X)  # (m, n)
    return jnp.where(post.mask[None, :], Kx, 0.0)


def predict(post: Posterior, Xq, include_noise: bool = False):
    """Marginal posterior at Xq: (m, d) -> mean (m,), var (m,) (latent unless include_noise)."""
    Xq = jnp.asarray(Xq, _F64)
    Kx = _cross(post, Xq)
    mean = post.params.mean_value + Kx @ post.alpha
    V = post.L_inv @ Kx.T  # (n, m)
    var = post.params.kernel.diag(Xq) - jnp.sum(V * V, axis=0)
    var = jnp.maximum(var, 1e-12)
    if include_noise:
        var = var + post.params.noise
    return mean, var


def mean_and_var(post: Posterior, x):
    """Single point x: (d,) -> (mean, var) scalars. Convenient inside vmap/grad."""
    m, v = predict(post, x[None, :])
    return m[0], v[0]


def joint_covariance(post: Posterior, Xq):
    """Joint latent posterior at Xq: (m, d) -> mean (m,), cov (m, m)."""
    Xq = jnp.asarray(Xq, _F64)
    Kx = _cross(post, Xq)
    mean = post.params.mean_value + Kx @ post.alpha
    V = post.L_inv @ Kx.T
    cov = post.params.kernel.gram(Xq, Xq) - V.T @ V
    return mean, 0.5 * (cov + cov.T)


def sample_joint(key, post: Posterior, Xq, num_samples: int):
    """Joint samples of the latent function at Xq: (m, d) -> (num_samples, m)."""
    mean, cov = joint_covariance(post, Xq)
    L, _ = cholesky_with_jitter(cov)
    z = jax.random.normal(key, (num_samples, mean.shape[0]), _F64)
    return mean[None, :] + z @ L.T
