"""Log-scaled coordinates for boxes of positive values (gains): u in [0, 1]^d <-> x in [lower, upper]
log-uniformly, x = lower (upper / lower)^u. Pure, invertible, float64."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from . import validation

_F64 = jnp.float64


def check_log_bounds(bounds, dims: int | None = None, name: str = "bounds"):
    """bounds: (2, d) with 0 < lower < upper, finite (skipped for traced values)."""
    validation.check_bounds(bounds, dims, name)
    if validation.is_traced(bounds):
        return
    b = np.asarray(bounds, np.float64)
    bad = np.nonzero(~(b[0] > 0.0))[0]
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{name}: log-scaled coordinates need lower > 0; dimension {i} has lower={b[0, i]}")


def log_to_unit(x, bounds):
    """Positive values x: (..., d) inside bounds: (2, d) -> unit coordinates (..., d) in [0, 1].

    u = log(x / lower) / log(upper / lower): equal ratios of x are equal steps of u.
    """
    check_log_bounds(bounds)
    b = jnp.asarray(bounds, _F64)
    return jnp.log(jnp.asarray(x, _F64) / b[0]) / jnp.log(b[1] / b[0])


def log_from_unit(u, bounds):
    """Unit coordinates u: (..., d) -> values (..., d) = lower (upper / lower)^u, the inverse of
    `log_to_unit` (u = 0 gives lower exactly). Not clipped: u outside [0, 1] leaves the box."""
    check_log_bounds(bounds)
    b = jnp.asarray(bounds, _F64)
    return b[0] * jnp.exp(jnp.asarray(u, _F64) * jnp.log(b[1] / b[0]))


def unit_bounds(dims: int):
    """(2, dims) bounds of the unit cube, the box a BO run over log coordinates searches."""
    return jnp.stack([jnp.zeros(dims, _F64), jnp.ones(dims, _F64)])


def in_log_coordinates(objective, bounds):
    """The objective over unit coordinates: U (k, d) -> objective(log_from_unit(U, bounds)).

    Whatever the objective returns is passed through (y, or a tuple such as (y, margin)).
    """
    check_log_bounds(bounds)
    b = jnp.asarray(bounds, _F64)
    return lambda U: objective(log_from_unit(U, b))
