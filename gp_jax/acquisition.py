"""Acquisition functions (maximisation) as pure `x -> value` closures over a posterior and incumbent.

z = (mu - y_best - xi) / sigma. PI = Phi(z); EI = (mu - y_best - xi) Phi(z) + sigma phi(z);
UCB = mu + kappa sigma; LogEI = log EI and LogPI = log Phi(z), computed stably in log space.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
from jax.scipy.special import log_ndtr, ndtr

from . import gp as gpm
from . import validation

_F64 = jnp.float64
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
ACQUISITIONS = ("pi", "ei", "ucb", "logei", "logpi")
# Default parameter per acquisition: xi for pi/ei/logei/logpi, kappa for ucb.
DEFAULT_PARAM = {"pi": 0.001, "ei": 0.0, "logei": 0.0, "logpi": 0.001, "ucb": 2.0}


def _normal_logpdf(z):
    return -0.5 * z * z - _LOG_SQRT_2PI


def log_h(z):
    """log(phi(z) + z Phi(z)), finite with a usable gradient for every finite z.

    z > -1: direct. -20 <= z <= -1: h = phi(z) (1 - |z| Phi(z)/phi(z)) with the ratio from
    log_ndtr (no cancellation in log space). z < -20: asymptotic Mills-ratio series
    1 - |z| R(z) = t^-2 - 3 t^-4 + 15 t^-6 - 105 t^-8 + 945 t^-10, t = |z|.
    Each branch gets its input clamped to its own range so unused branches never make NaNs.
    """
    z = jnp.asarray(z, _F64)
    zp = jnp.maximum(z, -1.0)
    direct = jnp.log(jnp.exp(_normal_logpdf(zp)) + zp * ndtr(zp))

    zm = jnp.clip(z, -20.0, -1.0)
    t = -zm
    log_ratio = jnp.log(t) + log_ndtr(zm) - _normal_logpdf(zm)  # log(t Phi/phi) < 0
    middle = _normal_logpdf(zm) + jnp.log(-jnp.expm1(log_ratio))

    za = jnp.minimum(z, -20.0)
    s = 1.0 / (za * za)
    series = s * (1.0 + s * (-3.0 + s * (15.0 + s * (-105.0 + s * 945.0))))
    asym = _normal_logpdf(za) + jnp.log(series)

    return jnp.where(z > -1.0, direct, jnp.where(z >= -20.0, middle, asym))


def acquisition_from_moments(name: str, mu, sigma, y_best, param):
    """Acquisition value from posterior mean mu and std sigma (same units as y_best)."""
    validation.check_choice(name, "acquisition", ACQUISITIONS)
    mu = jnp.asarray(mu, _F64)
    sigma = jnp.asarray(sigma, _F64)
    param = jnp.asarray(param, _F64)
    if name == "ucb":
        return mu + param * sigma
    imp = mu - y_best - param
    z = imp / sigma
    if name == "pi":
        return ndtr(z)
    if name == "logpi":
        return log_ndtr(z)
    if name == "ei":
        return imp * ndtr(z) + sigma * jnp.exp(_normal_logpdf(z))
    return jnp.log(sigma) + log_h(z)  # logei


def make_acquisition(name: str, post: gpm.Posterior, y_best, param):
    """Closure x: (d,) (model space, unit cube) -> scalar acquisition value. Its attribute
    `batch` is the same over the rows of a matrix, X (m, d) -> (m,).

    name: static, one of {"pi", "ei", "ucb", "logei", "logpi"}. y_best (incumbent, model
    units) and param (xi, or kappa for "ucb") are data: new values never recompile.
    """
    validation.check_choice(name, "acquisition", ACQUISITIONS)
    y_best = jnp.asarray(y_best, _F64)
    param = jnp.asarray(param, _F64)

    def acq(x):
        mu, var = gpm.mean_and_var(post, x)
        return acquisition_from_moments(name, mu, jnp.sqrt(var), y_best, param)

    def batch(X):  # rows of X: (m, d) -> (m,): one matrix product instead of m per-point ones
        mu, var = gpm.predict(post, X)
        return acquisition_from_moments(name, mu, jnp.sqrt(var), y_best, param)

    acq.batch = batch  # `optimize.evaluate_batch` uses it
    return acq
