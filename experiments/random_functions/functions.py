"""Random black-box functions for the study: sums of Gaussian hills on [0, 1]^d, scaled to max 1.

f(x) = scale * sum_k h_k exp(-|x - c_k|^2 / (2 (w_k sqrt(d))^2)), h_k > 0. The raw maximum
is found by dense Sobol search plus projected-gradient refinement from every hill centre and
the best samples; `scale` = 1 / that maximum, so max f = 1 (checked in the tests against an
independent dense search) and 0 < f <= 1 everywhere. Widths grow with sqrt(d) so a hill covers
a similar share of the typical inter-point distance in every dimension.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from gp_jax import design, optimize

_F64 = jnp.float64
SUPPORTED_DIMS = (1, 2, 3, 4, 5, 8, 12)


@dataclasses.dataclass(frozen=True)
class HillsFamily:
    """Static description of the family (what fixes shapes and the sampling ranges).

    num_hills(d) = hills_base + hills_per_dim * d; heights ~ U(height_min, 1);
    widths w ~ U(width_min, width_max) times sqrt(d) (unit-cube units).
    Normalisation: num_dense Sobol points, num_refine best of them plus every centre refined
    by refine_steps of projected Adam.
    """

    hills_base: int = 2
    hills_per_dim: int = 2
    height_min: float = 0.3
    width_min: float = 0.06
    width_max: float = 0.16
    num_dense: int = 8192
    num_refine: int = 32
    refine_steps: int = 200

    def num_hills(self, dims: int) -> int:
        return self.hills_base + self.hills_per_dim * dims


@dataclasses.dataclass(frozen=True)
class Hills:
    """One function (or a batch, with a leading axis on every leaf).

    centres: (K, d); widths: (K,) (already times sqrt(d)); heights: (K,); scale: () so the
    maximum is 1; argmax: (d,) where the maximum was found.
    """

    centres: jax.Array
    widths: jax.Array
    heights: jax.Array
    scale: jax.Array
    argmax: jax.Array


jax.tree_util.register_dataclass(
    Hills, data_fields=[f.name for f in dataclasses.fields(Hills)], meta_fields=[]
)



def unit_bounds(dims: int):
    """(2, d) bounds of the unit cube."""
    return jnp.stack([jnp.zeros(dims, _F64), jnp.ones(dims, _F64)])


def raw_value(h: Hills, X):
    """Unscaled sum of hills at X: (q, d) -> (q,)."""
    X = jnp.asarray(X, _F64)
    r2 = jnp.sum((X[:, None, :] - h.centres[None, :, :]) ** 2, axis=-1)  # (q, K)
    return jnp.sum(h.heights * jnp.exp(-0.5 * r2 / h.widths**2), axis=-1)


def evaluate(h: Hills, X):
    """Normalised value (max 1) at X: (q, d) -> (q,)."""
    return h.scale * raw_value(h, X)


def sample_raw(key, dims: int, family: HillsFamily = HillsFamily()) -> Hills:
    """Draw centres, widths and heights (scale 1, argmax unset)."""
    K = family.num_hills(dims)
    kc, kw, kh = jax.random.split(key, 3)
    centres = jax.random.uniform(kc, (K, dims), _F64)
    widths = jax.random.uniform(kw, (K,), _F64, family.width_min, family.width_max) * math.sqrt(dims)
    heights = jax.random.uniform(kh, (K,), _F64, family.height_min, 1.0)
    return Hills(centres, widths, heights, jnp.ones((), _F64), jnp.zeros(dims, _F64))


def find_maximum(key, h: Hills, family: HillsFamily = HillsFamily()):
    """Raw maximum of h over the unit cube: dense Sobol search, then refinement.

    Starts: the num_refine best Sobol points and every hill centre. Returns (x (d,), value ()).
    """
    d = h.centres.shape[1]
    unit = unit_bounds(d)
    U = design.sobol(key, family.num_dense, unit)
    vals = raw_value(h, U)
    _, idx = jax.lax.top_k(vals, family.num_refine)
    starts = jnp.concatenate([U[idx], h.centres], axis=0)
    f = lambda u: raw_value(h, u[None, :])[0]  # noqa: E731
    xs, vs = jax.vmap(
        lambda u0: optimize.projected_ascent(f, u0, unit[0], unit[1], family.refine_steps, 0.02)
    )(starts)
    i = jnp.argmax(vs)
    return xs[i], vs[i]


def sample(key, dims: int, family: HillsFamily = HillsFamily()) -> Hills:
    """One normalised function: max over [0, 1]^d equal to 1 at `argmax`."""
    if dims < 1:
        raise ValueError(f"dims must be >= 1, got {dims}")
    ks, km = jax.random.split(key)
    h = sample_raw(ks, dims, family)
    x, v = find_maximum(km, h, family)
    return dataclasses.replace(h, scale=1.0 / v, argmax=x)


def sample_batch(key, dims: int, num_functions: int, family: HillsFamily = HillsFamily()) -> Hills:
    """num_functions functions; function i depends only on (key, i), so a prefix is stable."""
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(num_functions))
    return jax.jit(jax.vmap(lambda k: sample(k, dims, family)))(keys)


def take(h: Hills, i) -> Hills:
    """Function i of a batch."""
    return jax.tree_util.tree_map(lambda a: a[i], h)


def as_objective(h: Hills):
    """Batched objective X (q, d) -> (q,) for gp_jax.run_bo."""
    return lambda X: evaluate(h, X)
