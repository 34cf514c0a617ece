"""Type-II maximum likelihood for GP hyperparameters: vmapped random restarts, lax.scan over optax steps."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from . import gp as gpm
from . import kernels as kern
from . import validation

_F64 = jnp.float64
PRIORS = ("none", "lognormal", "gamma")
OPTIMIZERS = ("adam", "lbfgs")


def lengthscale_log_prior(lengthscale, prior: str, prior_params):
    """Sum over dimensions of log p(lengthscale) (up to a constant).

    prior: "none" | "lognormal" (prior_params = (mu, sigma) of log lengthscale)
    | "gamma" (prior_params = (concentration, rate)).
    """
    if prior == "none":
        return jnp.zeros((), _F64)
    a, b = prior_params[0], prior_params[1]
    ls = lengthscale
    if prior == "lognormal":
        z = (jnp.log(ls) - a) / b
        return jnp.sum(-0.5 * z * z - jnp.log(ls))
    if prior == "gamma":
        return jnp.sum((a - 1.0) * jnp.log(ls) - b * ls)
    raise ValueError(f"prior must be one of {PRIORS}, got {prior!r}")


def _base_kernels(k):
    if isinstance(k, (kern.Sum, kern.Product)):
        return _base_kernels(k.k1) + _base_kernels(k.k2)
    return [k]


def log_posterior_objective(params, X, y, mask, prior="none", prior_params=(0.0, 1.0)):
    """LML plus the log prior on every base kernel's lengthscales (scalar)."""
    lp = sum(
        lengthscale_log_prior(k.lengthscale, prior, jnp.asarray(prior_params, _F64))
        for k in _base_kernels(params.kernel)
    )
    return gpm.log_marginal_likelihood(params, X, y, mask) + lp


def random_init(key, dims: int, kernel_kind: str, mean_kind: str = "constant",
                noise_floor: float = gpm.NOISE_FLOOR):
    """Random starting hyperparameters for model-space data (unit cube, standardised y).

    lengthscales log-uniform in [0.05, 2], variance log-uniform in [0.3, 3],
    noise log-uniform in [1e-4, 1e-1], mean 0.
    """
    k1, k2, k3 = jax.random.split(key, 3)
    ls = jnp.exp(jax.random.uniform(k1, (dims,), _F64, jnp.log(0.05), jnp.log(2.0)))
    var = jnp.exp(jax.random.uniform(k2, (), _F64, jnp.log(0.3), jnp.log(3.0)))
    noise = jnp.exp(jax.random.uniform(k3, (), _F64, jnp.log(1e-4), jnp.log(1e-1)))
    return gpm.GPParams.create(
        kern.make_kernel(kernel_kind, ls, var), noise + noise_floor, 0.0, mean_kind, noise_floor
    )


def default_init(dims: int, kernel_kind: str, mean_kind: str = "constant",
                 noise_floor: float = gpm.NOISE_FLOOR):
    """Deterministic sensible start: lengthscale 0.3, variance 1, noise 1e-2."""
    return gpm.GPParams.create(
        kern.make_kernel(kernel_kind, jnp.full((dims,), 0.3), 1.0), 1e-2, 0.0, mean_kind, noise_floor
    )


def fit_gp(
    key,
    X,
    y,
    mask,
    kernel_kind: str = "matern52",
    num_restarts: int = 8,
    num_steps: int = 200,
    learning_rate: float = 0.05,
    mean_kind: str = "constant",
    optimizer: str = "adam",
    prior: str = "none",
    prior_params=(0.0, 1.0),
    noise_floor: float = gpm.NOISE_FLOOR,
    init_params: gpm.GPParams | None = None,
) -> gpm.GPParams:
    """Maximise the (penalised) LML from `num_restarts` starts at once; return the best.

    Args:
      key: PRNG key. X: (n, d) unit-cube inputs; y: (n,) standardised outputs; mask: (n,).
      kernel_kind, mean_kind, optimizer ("adam" | "lbfgs"), prior, counts: static.
      learning_rate, prior_params: data.
      init_params: optional GPParams (data) to start restart 0 from instead of
        `default_init`, e.g. the previous round's fit (a warm start).
    Restart 0 is `init_params` or the deterministic `default_init`; the others are
    `random_init` draws.
    Non-finite objectives never win; a step with a non-finite gradient is skipped.
    Returns: GPParams (a pytree; jittable and vmappable).
    """
    validation.check_choice(kernel_kind, "kernel_kind", kern.KERNELS)
    validation.check_choice(optimizer, "optimizer", OPTIMIZERS)
    validation.check_choice(prior, "prior", PRIORS)
    validation.check_choice(mean_kind, "mean_kind", gpm.MEAN_KINDS)
    validation.check_data(X, y, mask)
    X = jnp.asarray(X, _F64)
    y = jnp.asarray(y, _F64)
    mask = jnp.asarray(mask, bool)
    dims = X.shape[1]
    n_obs = jnp.maximum(jnp.sum(mask), 1).astype(_F64)

    keys = jax.random.split(key, num_restarts)
    inits = jax.vmap(lambda k: random_init(k, dims, kernel_kind, mean_kind, noise_floor))(keys)
    first = default_init(dims, kernel_kind, mean_kind, noise_floor) if init_params is None else init_params
    inits = jax.tree_util.tree_map(lambda a, b: a.at[0].set(b), inits, first)

    def loss(p):
        # Per-observation scale keeps one learning rate sensible for any n.
        return -log_posterior_objective(p, X, y, mask, prior, prior_params) / n_obs

    if optimizer == "adam":
        tx = optax.adam(learning_rate)
    else:
        tx = optax.lbfgs()
    value_and_grad = optax.value_and_grad_from_state(loss) if optimizer == "lbfgs" else jax.value_and_grad(loss)

    def run_one(p0):
        def step(carry, _):
            p, s = carry
            if optimizer == "lbfgs":
                v, g = value_and_grad(p, state=s)
                upd, s_new = tx.update(g, s, p, value=v, grad=g, value_fn=loss)
            else:
                v, g = value_and_grad(p)
                upd, s_new = tx.update(g, s, p)
            good = jnp.isfinite(v) & jnp.all(
                jnp.array([jnp.all(jnp.isfinite(l)) for l in jax.tree_util.tree_leaves(g)])
            )
            p_new = optax.apply_updates(p, upd)
            p = jax.tree_util.tree_map(lambda a, b: jnp.where(good, a, b), p_new, p)
            s = jax.tree_util.tree_map(lambda a, b: jnp.where(good, a, b), s_new, s)
            return (p, s), None

        (p, _), _ = jax.lax.scan(step, (p0, tx.init(p0)), None, length=num_steps)
        final = loss(p)
        return p, jnp.where(jnp.isfinite(final), final, jnp.inf)

    ps, losses = jax.vmap(run_one)(inits)
    best = jnp.argmin(losses)
    return jax.tree_util.tree_map(lambda a: a[best], ps)
