"""Safety model of the failure outcome: a GP on a safety margin m(x) (safe iff m > 0), observed for
failed episodes too, giving P(safe | x) = Phi(mu(x) / sigma(x)). Fitted with `fit.fit_gp` and
conditioned with `gp.posterior`; model space (unit-cube inputs) throughout, float64 by dtype.

The GP has a zero prior mean on the margin divided by its RMS over the observations, so far from
the data the prior sits on the boundary m = 0 (P(safe) = 1/2, which no delta < 1/2 accepts) and
only observations make a point probably safe.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import log_ndtr, ndtr

from . import fit as fitm
from . import gp as gpm
from . import kernels as kern
from . import validation

_F64 = jnp.float64
# Safety-fit boxes, in unit-cube units: an upper lengthscale bound keeps a few safe observations
# from vouching for the whole cube (a long lengthscale is what makes a safety GP over-confident).
LENGTHSCALE_BOUNDS = (1e-2, 1.0)
VARIANCE_BOUNDS = (1e-2, 1e2)


@dataclasses.dataclass(frozen=True)
class SafetyModel:
    """A fitted safety GP. posterior: `gp.Posterior` of margin / scale (zero prior mean);
    scale: () the RMS of the observed margins the data were divided by."""

    posterior: gpm.Posterior
    scale: jax.Array


jax.tree_util.register_dataclass(SafetyModel, data_fields=["posterior", "scale"], meta_fields=[])


def check_delta(delta, name: str = "delta"):
    """delta: allowed probability of an unsafe proposal, in (0, 1/2) (skipped for traced values).

    Below 1/2 because the prior (margin 0) gives P(safe) = 1/2 everywhere: delta >= 1/2 would
    accept points no observation supports.
    """
    if validation.is_traced(delta):
        return
    d = np.asarray(delta, np.float64)
    if d.shape != () or not np.isfinite(d) or not 0.0 < float(d) < 0.5:
        raise validation.FieldError(name, f"must be a scalar in the open interval (0, 0.5), got {delta!r}")


def _check_margin(X, margin, mask):
    if validation.is_traced(X, margin, mask):
        return
    validation.check_matrix(X, "X")
    n = np.asarray(X).shape[0]
    m = np.asarray(mask)
    if m.shape != (n,):
        raise ValueError(f"mask must have shape ({n},) to match X, got {m.shape}")
    validation.check_vector(margin, "margin", length=n, mask=m.astype(bool))


def margin_scale(margin, mask):
    """RMS of margin: (n,) over mask (1 when every observed margin is 0 or nothing is observed)."""
    m = jnp.asarray(mask, bool)
    v = jnp.where(m, jnp.asarray(margin, _F64), 0.0)
    rms = jnp.sqrt(jnp.sum(v * v) / jnp.maximum(jnp.sum(m), 1))
    return jnp.where(rms > 1e-12, rms, 1.0)


def condition_safety_model(params: gpm.GPParams, X, margin, mask) -> SafetyModel:
    """The safety GP with given hyperparameters (mean_kind "zero") on X: (n, d) unit-cube inputs,
    margin: (n,) (finite where mask), mask: (n,) bool."""
    _check_margin(X, margin, mask)
    mask = jnp.asarray(mask, bool)
    s = margin_scale(margin, mask)
    ys = jnp.where(mask, jnp.asarray(margin, _F64) / s, 0.0)
    return SafetyModel(gpm.posterior(params, X, ys, mask), s)


def fit_safety_model(
    key,
    X,
    margin,
    mask,
    kernel_kind: str = "matern52",
    num_restarts: int = 4,
    num_steps: int = 100,
    optimizer: str = "lbfgs",
    lengthscale_bounds=LENGTHSCALE_BOUNDS,
    variance_bounds=VARIANCE_BOUNDS,
    noise_bounds=fitm.NOISE_BOUNDS,
    noise_floor: float = gpm.NOISE_FLOOR,
    init_params: gpm.GPParams | None = None,
    return_info: bool = False,
):
    """Fit (ML-II, `fit.fit_gp` with a zero mean) and condition the safety GP.

    Args: X: (n, d) unit-cube inputs; margin: (n,) safety margins (> 0 safe), finite where mask;
      mask: (n,) bool. The rest as in `fit.fit_gp` (static: kernel_kind, counts, optimizer).
    Returns: SafetyModel, or (SafetyModel, FitInfo) with return_info.
    """
    _check_margin(X, margin, mask)
    mask = jnp.asarray(mask, bool)
    s = margin_scale(margin, mask)
    ys = jnp.where(mask, jnp.asarray(margin, _F64) / s, 0.0)
    params, info = fitm.fit_gp(
        key, X, ys, mask, kernel_kind=kernel_kind, num_restarts=num_restarts, num_steps=num_steps,
        mean_kind="zero", optimizer=optimizer, noise_floor=noise_floor, init_params=init_params,
        lengthscale_bounds=lengthscale_bounds, variance_bounds=variance_bounds,
        noise_bounds=noise_bounds, return_info=True,
    )
    model = SafetyModel(gpm.posterior(params, X, ys, mask), s)
    return (model, info) if return_info else model


def margin_moments(model: SafetyModel, X):
    """Latent margin mean and std at X: (m, d) -> (m,), (m,), in the margin's own units."""
    mu, var = gpm.predict(model.posterior, jnp.asarray(X, _F64))
    return model.scale * mu, model.scale * jnp.sqrt(var)


def probability_safe(model: SafetyModel, X):
    """P(m(x) > 0) = Phi(mu / sigma) at X: (m, d) -> (m,)."""
    mu, var = gpm.predict(model.posterior, jnp.asarray(X, _F64))
    return ndtr(mu / jnp.sqrt(var))


def log_probability_safe(model: SafetyModel, X):
    """log P(safe) = log Phi(mu / sigma) at X: (m, d) -> (m,), finite far into the unsafe side."""
    mu, var = gpm.predict(model.posterior, jnp.asarray(X, _F64))
    return log_ndtr(mu / jnp.sqrt(var))


def safe_observations(margin, mask, failed=None):
    """(n,) bool: observed rows with margin > 0 (and not flagged failed, when failed is given)."""
    ok = jnp.asarray(mask, bool) & (jnp.asarray(margin, _F64) > 0.0)
    return ok if failed is None else ok & ~jnp.asarray(failed, bool)


# --------------------------------------------------------------------------- margins from outcomes
def binary_margin(failed):
    """The outcome as a margin when only `failed` is known: +1 safe, -1 failed, (n,) float64.

    A GP on these labels is least-squares classification (Rasmussen & Williams, sec. 6.5): its
    Phi(mu / sigma) ranks points by how probably safe they are but is not a calibrated probability.
    """
    return jnp.where(jnp.asarray(failed, bool), -1.0, 1.0).astype(_F64)


def normalised_margin(value, limit):
    """1 - value / limit: > 0 while value < limit, 0 at the limit, -1 at twice it (same shapes)."""
    return 1.0 - jnp.asarray(value, _F64) / jnp.asarray(limit, _F64)


def combined_margin(margins):
    """The binding margin: min over the last axis of margins: (..., k) -> (...). Safe iff every
    normalised margin is > 0."""
    return jnp.min(jnp.asarray(margins, _F64), axis=-1)


def time_to_failure_margin(failed, failure_time_s, duration_s, margin_if_safe):
    """A margin that is informative on both sides: failure_time_s / duration_s - 1 in [-1, 0) for a
    failed episode (an early failure is more negative) and margin_if_safe (> 0) otherwise (all (n,))."""
    failed = jnp.asarray(failed, bool)
    frac = jnp.clip(jnp.asarray(failure_time_s, _F64) / jnp.asarray(duration_s, _F64), 0.0, 1.0)
    return jnp.where(failed, frac - 1.0, jnp.asarray(margin_if_safe, _F64))


def default_params(dims: int, kernel_kind: str = "matern52", lengthscale=0.3, variance=1.0, noise=1e-4):
    """Safety-GP hyperparameters from positive values (zero mean), e.g. for a fixed model;
    lengthscale: one number, or one per dimension."""
    ls = jnp.broadcast_to(jnp.asarray(lengthscale, _F64), (dims,))
    return gpm.GPParams.create(kern.make_kernel(kernel_kind, ls, variance),
                               noise, 0.0, "zero")
