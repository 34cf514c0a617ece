"""Type-II maximum likelihood for GP hyperparameters: vmapped random restarts of bounded L-BFGS in
log space, or of Adam on the unconstrained (softplus-raw) leaves."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

from . import gp as gpm
from . import kernels as kern
from . import lbfgs, validation

_F64 = jnp.float64
PRIORS = ("none", "lognormal", "gamma")
OPTIMIZERS = ("adam", "lbfgs")
# Box of the L-BFGS fit (positive values; scikit-learn's defaults for lengthscale and variance).
LENGTHSCALE_BOUNDS = (1e-5, 1e5)
VARIANCE_BOUNDS = (1e-5, 1e5)
# Bounds on the noise variance above noise_floor (total noise = noise_floor + this).
NOISE_BOUNDS = (1e-10, 1e5)


@dataclasses.dataclass(frozen=True)
class FitInfo:
    """What a fit did, as arrays (so it survives jit and vmap).

    ok: bool, the returned hyperparameters have a finite objective (False when every restart
    failed: the start of restart 0 is returned). data_finite: bool, X and y are finite on the
    observed rows. log_posterior: LML + log prior of the returned hyperparameters (-inf when
    not ok). num_finite: int, restarts that ended finite. num_iterations: int, optimiser
    iterations of the returned restart; num_evaluations: int, its objective-and-gradient
    evaluations (the cost: Adam's num_steps + 1; L-BFGS's one per line-search trial, plus the
    start). converged: bool, its L-BFGS tolerance was met (always False for Adam, which runs
    its fixed number of steps).
    """

    ok: jax.Array
    data_finite: jax.Array
    log_posterior: jax.Array
    num_finite: jax.Array
    num_iterations: jax.Array
    num_evaluations: jax.Array
    converged: jax.Array

    @classmethod
    def empty(cls):
        """The info of no fit yet (ok, nothing run)."""
        return cls(jnp.ones((), bool), jnp.ones((), bool), jnp.full((), -jnp.inf, _F64),
                   jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32),
                   jnp.zeros((), bool))


jax.tree_util.register_dataclass(
    FitInfo, data_fields=[f.name for f in dataclasses.fields(FitInfo)], meta_fields=[]
)


def data_finite(X, y, mask):
    """True (a bool array, jittable) when X: (n, d) and y: (n,) are finite on the rows where mask."""
    m = jnp.asarray(mask, bool)
    X = jnp.asarray(X)
    y = jnp.asarray(y)
    rows = jnp.all(jnp.isfinite(X), axis=-1) & jnp.isfinite(y)
    return jnp.all(rows | ~m)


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


# --------------------------------------------------------------------------- log-space view
def _map_base_kernels(k, fn):
    """The kernel with each base kernel's leaves replaced by fn(name, leaf), name in
    {"lengthscale", "variance"}."""
    if isinstance(k, (kern.Sum, kern.Product)):
        return type(k)(_map_base_kernels(k.k1, fn), _map_base_kernels(k.k2, fn))
    return dataclasses.replace(k, raw_lengthscale=fn("lengthscale", k.raw_lengthscale),
                               raw_variance=fn("variance", k.raw_variance))


def to_log_space(params: gpm.GPParams):
    """(kernel with log lengthscales / log variances as leaves, log(noise - noise_floor), mean)."""
    log_pos = lambda r: jnp.log(kern.softplus(r))  # noqa: E731
    return (jax.tree_util.tree_map(log_pos, params.kernel), log_pos(params.raw_noise), params.mean)


def from_log_space(log_params, mean_kind: str = "constant", noise_floor: float = gpm.NOISE_FLOOR):
    """Inverse of `to_log_space`: a GPParams."""
    kernel_log, noise_log, mean = log_params
    raw = lambda t: kern.inverse_softplus(jnp.exp(t))  # noqa: E731
    return gpm.GPParams(jax.tree_util.tree_map(raw, kernel_log), raw(noise_log), jnp.asarray(mean, _F64),
                        mean_kind, noise_floor)


def log_space_bounds(params: gpm.GPParams, lengthscale_bounds, variance_bounds, noise_bounds):
    """(lower, upper) pytrees shaped like `to_log_space(params)`; the mean is unbounded."""
    bounds = {"lengthscale": lengthscale_bounds, "variance": variance_bounds}

    def side(i, inf):
        fill = lambda name, leaf: jnp.full(jnp.shape(leaf), jnp.log(jnp.asarray(bounds[name][i], _F64)))  # noqa: E731
        return (_map_base_kernels(params.kernel, fill),
                jnp.full(jnp.shape(params.raw_noise), jnp.log(jnp.asarray(noise_bounds[i], _F64))),
                jnp.full(jnp.shape(params.mean), inf, _F64))

    return side(0, -jnp.inf), side(1, jnp.inf)


def _check_bounds(value, name):
    if validation.is_traced(value):
        return
    lo, hi = (float(v) for v in value)
    if not 0.0 < lo <= hi:
        raise ValueError(f"{name} must be (lower, upper) with 0 < lower <= upper, got {tuple(value)}")


# --------------------------------------------------------------------------- the fit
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
    optimizer: str = "lbfgs",
    prior: str = "none",
    prior_params=(0.0, 1.0),
    noise_floor: float = gpm.NOISE_FLOOR,
    init_params: gpm.GPParams | None = None,
    lengthscale_bounds=LENGTHSCALE_BOUNDS,
    variance_bounds=VARIANCE_BOUNDS,
    noise_bounds=NOISE_BOUNDS,
    gtol: float = 1e-5,
    ftol: float = 2.2e-9,
    return_info: bool = False,
):
    """Maximise the (penalised) LML from `num_restarts` starts at once; return the best.

    Args:
      key: PRNG key. X: (n, d) unit-cube inputs; y: (n,) standardised outputs; mask: (n,).
      kernel_kind, mean_kind, optimizer, prior, counts, return_info: static.
      optimizer: "lbfgs" (default): projected L-BFGS (`gp_jax.lbfgs.minimize`) on the log
        lengthscales, log variance and log(noise - noise_floor) within the bounds (and the
        free mean), at most `num_steps` + 1 objective-and-gradient evaluations per restart
        (Adam's cost for `num_steps` steps), stopping earlier at `gtol` (max |projected
        gradient| of the total -LML) or `ftol` (relative decrease, SciPy's rule). "adam":
        `num_steps` Adam steps at `learning_rate` on -LML / n of the softplus-raw leaves,
        unbounded (the fit of earlier versions).
      learning_rate, prior_params, bounds, gtol, ftol: data.
      init_params: optional GPParams (data) to start restart 0 from instead of
        `default_init`, e.g. the previous round's fit (a warm start).
    Restart 0 is `init_params` or the deterministic `default_init`; the others are
    `random_init` draws. Non-finite objectives never win; a non-finite step is never taken.
    Returns: GPParams (a pytree; jittable and vmappable); with return_info=True the pair
    (GPParams, FitInfo). When every restart ends non-finite (NaN/inf data, for instance)
    FitInfo.ok is False and the start of restart 0 is returned.
    """
    validation.check_choice(kernel_kind, "kernel_kind", kern.KERNELS)
    validation.check_choice(optimizer, "optimizer", OPTIMIZERS)
    validation.check_choice(prior, "prior", PRIORS)
    validation.check_choice(mean_kind, "mean_kind", gpm.MEAN_KINDS)
    validation.check_data(X, y, mask)
    for value, name in ((lengthscale_bounds, "lengthscale_bounds"), (variance_bounds, "variance_bounds"),
                        (noise_bounds, "noise_bounds")):
        _check_bounds(value, name)
    X = jnp.asarray(X, _F64)
    y = jnp.asarray(y, _F64)
    mask = jnp.asarray(mask, bool)
    dims = X.shape[1]
    n_obs = jnp.maximum(jnp.sum(mask), 1).astype(_F64)

    keys = jax.random.split(key, num_restarts)
    inits = jax.vmap(lambda k: random_init(k, dims, kernel_kind, mean_kind, noise_floor))(keys)
    first = default_init(dims, kernel_kind, mean_kind, noise_floor) if init_params is None else init_params
    inits = jax.tree_util.tree_map(lambda a, b: a.at[0].set(b), inits, first)

    def neg_log_posterior(p):
        return -log_posterior_objective(p, X, y, mask, prior, prior_params)

    if optimizer == "adam":
        ps, losses, iters, evals, converged = _fit_adam(neg_log_posterior, inits, n_obs, num_steps, learning_rate)
    else:
        ps, losses, iters, evals, converged = _fit_lbfgs(
            neg_log_posterior, inits, num_steps, (lengthscale_bounds, variance_bounds, noise_bounds), gtol, ftol)
    best = jnp.argmin(losses)
    params = jax.tree_util.tree_map(lambda a: a[best], ps)
    if not return_info:
        return params
    ok = jnp.isfinite(losses[best])
    info = FitInfo(
        ok=ok,
        data_finite=data_finite(X, y, mask),
        log_posterior=jnp.where(ok, -losses[best], -jnp.inf),
        num_finite=jnp.sum(jnp.isfinite(losses)).astype(jnp.int32),
        num_iterations=iters[best].astype(jnp.int32),
        num_evaluations=evals[best].astype(jnp.int32),
        converged=converged[best] & ok,
    )
    return params, info


def _fit_adam(neg_log_posterior, inits, n_obs, num_steps, learning_rate):
    """Adam on the softplus-raw leaves from each start. Returns (params, total losses (+inf
    where not finite), iterations, evaluations, converged) over the restarts."""
    def loss(p):
        # Per-observation scale keeps one learning rate sensible for any n.
        return neg_log_posterior(p) / n_obs

    tx = optax.adam(learning_rate)
    value_and_grad = jax.value_and_grad(loss)

    def run_one(p0):
        def step(carry, _):
            p, s = carry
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
        final = loss(p) * n_obs
        return p, jnp.where(jnp.isfinite(final), final, jnp.inf)

    ps, losses = jax.vmap(run_one)(inits)
    r = losses.shape[0]
    return (ps, losses, jnp.full((r,), num_steps, jnp.int32), jnp.full((r,), num_steps + 1, jnp.int32),
            jnp.zeros((r,), bool))


def _fit_lbfgs(neg_log_posterior, inits, num_steps, bounds, gtol, ftol):
    """Bounded L-BFGS in log space from each start (vmapped). Same returns as `_fit_adam`."""
    template = jax.tree_util.tree_map(lambda a: a[0], inits)
    mean_kind, noise_floor = template.mean_kind, template.noise_floor
    lower, upper = log_space_bounds(template, *bounds)
    lo, unravel = ravel_pytree(lower)
    hi, _ = ravel_pytree(upper)

    def objective(theta):
        return neg_log_posterior(from_log_space(unravel(theta), mean_kind, noise_floor))

    value_and_grad = jax.value_and_grad(objective)

    def run_one(p0):
        theta0, _ = ravel_pytree(to_log_space(p0))
        # As many objective evaluations as Adam's num_steps at most (and so as many iterations).
        res = lbfgs.minimize(value_and_grad, theta0, lo, hi, max_iterations=num_steps, gtol=gtol, ftol=ftol,
                             max_evaluations=num_steps + 1)
        ok = jnp.isfinite(res.value)
        # A start that is not finite returns itself (unprojected), as Adam's skipped steps do.
        p = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b),
                                   from_log_space(unravel(res.x), mean_kind, noise_floor), p0)
        return p, jnp.where(ok, res.value, jnp.inf), res.num_iterations, res.num_evaluations, res.converged

    return jax.vmap(run_one)(inits)
