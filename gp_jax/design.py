"""Initial designs, all jittable: uniform random, Latin hypercube, scrambled Sobol."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from . import validation

_F64 = jnp.float64
DESIGNS = ("uniform", "lhs", "sobol")


def _scale(U, bounds):
    bounds = jnp.asarray(bounds, _F64)
    return bounds[0] + U * (bounds[1] - bounds[0])


def uniform(key, n: int, bounds):
    """n i.i.d. uniform points in the box bounds: (2, d) -> (n, d)."""
    validation.check_bounds(bounds)
    d = jnp.shape(bounds)[1]
    return _scale(jax.random.uniform(key, (n, d), _F64), bounds)


def latin_hypercube(key, n: int, bounds):
    """Latin hypercube: in each dimension exactly one point per stratum [i/n, (i+1)/n).

    bounds: (2, d) -> (n, d). Strata are permuted independently per dimension and each
    point is uniform inside its stratum.
    """
    validation.check_bounds(bounds)
    d = jnp.shape(bounds)[1]
    kp, ku = jax.random.split(key)
    perms = jax.vmap(lambda k: jax.random.permutation(k, n))(jax.random.split(kp, d)).T  # (n, d)
    U = (perms + jax.random.uniform(ku, (n, d), _F64)) / n
    # Stay strictly inside the stratum despite rounding at its upper face.
    U = jnp.minimum(U, (perms + 1.0) / n - 1e-12)
    return _scale(U, bounds)


@functools.cache
def sobol_direction_numbers(d: int) -> np.ndarray:
    """(d, 32) uint32 Sobol direction numbers (Joe & Kuo), taken from SciPy on the host."""
    from scipy.stats import qmc

    eng = qmc.Sobol(d, scramble=False, bits=32)
    return np.asarray(eng._sv, dtype=np.uint32).copy()


def sobol(key, n: int, bounds, scramble: bool = True, skip: int = 0):
    """Sobol points with a random digital shift (XOR of every coordinate with a random word).

    Point i is XOR_b {bit b of (i + skip)} * v_b (natural order, so any first 2^m points
    form the usual (t, m, s)-net). The digital shift keeps that net property and makes
    the sequence random per key. Jittable; n, skip static. bounds: (2, d) -> (n, d).
    """
    validation.check_bounds(bounds)
    d = jnp.shape(bounds)[1]
    V = jnp.asarray(sobol_direction_numbers(int(d)))  # (d, 32)
    idx = jnp.arange(skip, skip + n, dtype=jnp.uint32)
    acc = jnp.zeros((n, d), jnp.uint32)
    for b in range(32):
        bit = ((idx >> jnp.uint32(b)) & jnp.uint32(1)).astype(bool)
        acc = acc ^ jnp.where(bit[:, None], V[None, :, b], jnp.uint32(0))
    if scramble:
        shift = jax.random.bits(key, (d,), jnp.uint32)
        acc = acc ^ shift[None, :]
    U = (acc.astype(_F64) + 0.5) / 2.0**32
    return _scale(U, bounds)


def initial_design(key, kind: str, n: int, bounds, initial_points=None):
    """n design points of `kind` ("uniform" | "lhs" | "sobol"); given points come first.

    initial_points: optional (k, d) with k <= n (e.g. default gains) overwriting rows 0..k-1.
    Returns (n, d).
    """
    validation.check_choice(kind, "design", DESIGNS)
    fn = {"uniform": uniform, "lhs": latin_hypercube, "sobol": sobol}[kind]
    X = fn(key, n, bounds)
    if initial_points is not None:
        P = jnp.asarray(initial_points, _F64)
        if P.ndim != 2 or P.shape[1] != X.shape[1] or P.shape[0] > n:
            raise ValueError(
                f"initial_points must have shape (k, {X.shape[1]}) with k <= {n}, got {P.shape}"
            )
        validation.check_in_bounds(P, bounds, "initial_points")
        X = X.at[: P.shape[0]].set(P)
    return X
