"""Batch proposals of q points per round: greedy fantasies (Kriging believer / constant liar) and
Thompson sampling through random-Fourier-feature priors with pathwise conditioning.

Everything here is model space: unit-cube inputs, standardised outputs.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import acquisition as acqm
from . import design, validation
from . import gp as gpm
from . import kernels as kern
from . import optimize as opt

_F64 = jnp.float64
LIARS = ("believer", "min", "mean", "max")


def make_distinct(key, Xq, X_obs, mask, tol=1e-9):
    """Move any row of Xq: (q, d) that repeats an earlier row (inf-norm < tol) a random fraction
    (5%..50%) of the way towards its nearest observed point (rows of X_obs with mask).

    Convex combinations with an observed point stay inside the bounds and inside that point's
    local box, so the optimisers' guarantees survive. Returns (q, d).
    """
    q = Xq.shape[0]
    D = jnp.max(jnp.abs(Xq[:, None, :] - Xq[None, :, :]), axis=-1)
    earlier = jnp.tril(jnp.ones((q, q), bool), k=-1)
    dup = jnp.any((D < tol) & earlier, axis=1)
    Do = jnp.max(jnp.abs(Xq[:, None, :] - X_obs[None, :, :]), axis=-1)
    Do = jnp.where(mask[None, :], Do, jnp.inf)
    nearest = X_obs[jnp.argmin(Do, axis=1)]
    frac = jax.random.uniform(key, (q, 1), _F64, 0.05, 0.5)
    moved = Xq + frac * (nearest - Xq)
    return jnp.where(dup[:, None], moved, Xq)


def propose_batch_greedy(
    key,
    params: gpm.GPParams,
    X,
    y,
    mask,
    q: int,
    maximize,
    acquisition: str = "ei",
    param=0.0,
    liar: str = "believer",
):
    """Sequential greedy batch: pick a point, fantasise its value, condition, repeat (lax.scan over q).

    Args:
      params: fitted hyperparameters (kept fixed over the batch). X: (n, d), y: (n,), mask: (n,).
      maximize: (key, acq_fn, X_buf, mask_buf) -> (x (d,), value); e.g. a partial of
        optimize_global / optimize_local over the unit cube.
      liar: "believer" (fantasy = posterior mean, Kriging believer) or a constant liar
        "min" | "mean" | "max" of the observed values.
    The fantasies are written into q extra padded rows of the buffer, so shapes stay static.
    Returns: (q, d) distinct points.
    """
    validation.check_choice(liar, "liar", LIARS)
    X = jnp.asarray(X, _F64)
    y = jnp.asarray(y, _F64)
    mask = jnp.asarray(mask, bool)
    n, d = X.shape
    Xb = jnp.concatenate([X, jnp.zeros((q, d), _F64)])
    yb = jnp.concatenate([y, jnp.zeros((q,), _F64)])
    mb = jnp.concatenate([mask, jnp.zeros((q,), bool)])
    y_obs_max = jnp.max(jnp.where(mask, y, -jnp.inf))
    lie = {
        "min": jnp.min(jnp.where(mask, y, jnp.inf)),
        "max": y_obs_max,
        "mean": jnp.sum(jnp.where(mask, y, 0.0)) / jnp.maximum(jnp.sum(mask), 1),
        "believer": jnp.zeros((), _F64),
    }[liar]

    def step(carry, i):
        Xb, yb, mb = carry
        post = gpm.posterior(params, Xb, yb, mb)
        y_best = jnp.max(jnp.where(mb, yb, -jnp.inf))
        acq = acqm.make_acquisition(acquisition, post, y_best, param)
        x, _ = maximize(jax.random.fold_in(key, i), acq, Xb, mb)
        y_f = gpm.mean_and_var(post, x)[0] if liar == "believer" else lie
        j = n + i
        return (Xb.at[j].set(x), yb.at[j].set(y_f), mb.at[j].set(True)), x

    _, Xq = jax.lax.scan(step, (Xb, yb, mb), jnp.arange(q))
    return make_distinct(jax.random.fold_in(key, q), Xq, X, mask)


def rff_features(key, kernel: kern.Stationary, num_features: int):
    """Random Fourier features phi(x) = sqrt(2 variance / M) cos(W x + b) of a stationary kernel.

    W ~ spectral density (num_features, d), b ~ U(0, 2 pi). Returns phi: x (d,) -> (M,);
    phi(x) . phi(x') approximates k(x, x').
    """
    kw, kb = jax.random.split(key)
    W = kern.sample_spectral_frequencies(kw, kernel, num_features)
    b = jax.random.uniform(kb, (num_features,), _F64, 0.0, 2.0 * jnp.pi)
    scale = jnp.sqrt(2.0 * kernel.variance / num_features)

    def phi(x):
        return scale * jnp.cos(W @ jnp.asarray(x, _F64) + b)

    return phi


def pathwise_posterior_samples(key, post: gpm.Posterior, y, num_samples: int, num_features: int = 1024):
    """Posterior function draws by pathwise conditioning (Matheron's rule) of RFF prior draws.

    f_j(x) = m + phi(x) . w_j + k(x, X) v_j, with v_j = K_noisy^-1 (y - m - phi(X) w_j - eps_j),
    w_j ~ N(0, I), eps_j ~ N(0, noise). Kernel must be stationary (RBF / Matern).
    Args: post: posterior on (X, y, mask); y: (n,) the same outputs.
    Returns (sample_fn, w (M, S), v (n, S)) where sample_fn(x, w_j (M,), v_j (n,)) -> scalar
    evaluates one draw; pass the full matrices to get all draws at x as (S,).
    """
    params = post.params
    kf, kw, ke = jax.random.split(key, 3)
    phi = rff_features(kf, params.kernel, num_features)
    w = jax.random.normal(kw, (num_features, num_samples), _F64)
    fX = jax.vmap(phi)(post.X) @ w  # (n, S)
    eps = jnp.sqrt(params.noise) * jax.random.normal(ke, fX.shape, _F64)
    r = jnp.asarray(y, _F64)[:, None] - params.mean_value - fX - eps
    r = jnp.where(post.mask[:, None], r, 0.0)
    v = jnp.where(post.mask[:, None], post.L_inv.T @ (post.L_inv @ r), 0.0)  # (n, S)

    def sample_fn(x, w_j, v_j):
        kx = jnp.where(post.mask, jax.vmap(lambda xi: params.kernel.evaluate(x, xi))(post.X), 0.0)
        return params.mean_value + phi(x) @ w_j + kx @ v_j

    return sample_fn, w, v


def propose_batch_thompson(
    key,
    params: gpm.GPParams,
    X,
    y,
    mask,
    q: int,
    num_features: int = 1024,
    num_candidates: int = 2048,
    num_steps: int = 20,
    learning_rate=0.02,
    perturb_scale=0.05,
):
    """Thompson sampling batch: q posterior draws, each maximised over shared candidates + refinement.

    Candidates: `num_candidates` Sobol points of the unit cube plus as many Gaussian
    perturbations (std perturb_scale) of observed points, clipped. Each draw's best candidate
    is refined by projected ascent on that draw (vmap over q). Scales to q in the thousands.
    Returns: (q, d) distinct points in the unit cube.
    """
    X = jnp.asarray(X, _F64)
    mask = jnp.asarray(mask, bool)
    n, d = X.shape
    ks, kc, kp, ki, kd = jax.random.split(key, 5)
    post = gpm.posterior(params, X, y, mask)
    g, w, v = pathwise_posterior_samples(ks, post, y, q, num_features)
    unit = jnp.stack([jnp.zeros(d, _F64), jnp.ones(d, _F64)])
    C1 = design.sobol(kc, num_candidates, unit)
    p = mask / jnp.maximum(jnp.sum(mask), 1)
    idx = jax.random.choice(ki, n, (num_candidates,), p=p)
    C2 = jnp.clip(X[idx] + perturb_scale * jax.random.normal(kp, (num_candidates, d), _F64), 0.0, 1.0)
    C = jnp.concatenate([C1, C2])
    F = jax.lax.map(lambda c: g(c, w, v), C, batch_size=256)  # (2 num_candidates, q)
    x0 = C[jnp.argmax(F, axis=0)]  # (q, d)

    def refine(w_j, v_j, x_start):
        f = lambda x: g(x, w_j, v_j)  # noqa: E731
        return opt.projected_ascent(f, x_start, unit[0], unit[1], num_steps, learning_rate)[0]

    Xq = jax.vmap(refine, in_axes=(1, 1, 0))(w, v, x0)
    return make_distinct(kd, Xq, X, mask)
