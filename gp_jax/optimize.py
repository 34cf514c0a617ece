"""Box-bounded acquisition maximisers: global (raw samples + projected-Adam restarts) and local boxes.

Each takes `acq_fn: x (d,) -> scalar` in the units of `bounds` and works internally in
the unit cube. Refinement is projected Adam (clip to the box after every step), lax.scan
over steps and vmap over restarts; the best iterate of every restart is kept.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax

from . import design, validation

_F64 = jnp.float64


def _finite_or(v, fill):
    return jnp.where(jnp.isfinite(v), v, fill)


def evaluate_batch(acq_fn, X, chunk_size=None):
    """acq_fn over rows of X: (n, d) -> (n,), non-finite -> -inf. chunk_size bounds memory.

    An acq_fn with a `batch` attribute (X (m, d) -> (m,); `acquisition.make_acquisition`'s has
    one) is called on whole chunks: the posterior of m points is then one matrix product, not a
    vmap of m small ones (14x faster at 100,000 points on a 2-core CPU, equal to 4e-14:
    benchmarks/bench_acquisition.py)."""
    batch = getattr(acq_fn, "batch", None)
    n = X.shape[0]
    if batch is None:
        if chunk_size is None or chunk_size >= n:
            v = jax.vmap(acq_fn)(X)
        else:
            v = jax.lax.map(acq_fn, X, batch_size=chunk_size)
    elif chunk_size is None or chunk_size >= n:
        v = batch(X)
    else:
        pad = (-n) % chunk_size
        Xp = jnp.concatenate([X, jnp.broadcast_to(X[-1:], (pad, X.shape[1]))]) if pad else X
        v = jax.lax.map(batch, Xp.reshape(-1, chunk_size, X.shape[1])).reshape(-1)[:n]
    return _finite_or(v, -jnp.inf)


def projected_ascent(f, u0, lo, hi, num_steps: int, learning_rate=0.02):
    """Maximise f over the box [lo, hi] from u0 (all (d,)) with projected Adam.

    Adam's (roughly unit-size) steps are scaled by learning_rate * (hi - lo) and decayed
    by a cosine schedule. Returns the best iterate seen (u_best (d,), f(u_best)).
    """
    tx = optax.scale_by_adam()
    width = hi - lo
    value_and_grad = jax.value_and_grad(f)

    def step(carry, t):
        u, s, ub, vb = carry
        v, g = value_and_grad(u)
        v = _finite_or(v, -jnp.inf)
        better = v > vb
        ub = jnp.where(better, u, ub)
        vb = jnp.where(better, v, vb)
        g = jnp.where(jnp.isfinite(g), g, 0.0)
        d, s = tx.update(g, s)
        lr = learning_rate * 0.5 * (1.0 + jnp.cos(jnp.pi * t / num_steps))
        u = jnp.clip(u + lr * width * d, lo, hi)
        return (u, s, ub, vb), None

    init = (u0, tx.init(u0), u0, jnp.asarray(-jnp.inf, _F64))
    (u, _, ub, vb), _ = jax.lax.scan(step, init, jnp.arange(num_steps, dtype=_F64))
    v = _finite_or(f(u), -jnp.inf)
    better = v > vb
    return jnp.where(better, u, ub), jnp.where(better, v, vb)


def optimize_global(
    key,
    acq_fn,
    bounds,
    num_raw_samples: int = 10_000,
    num_restarts: int = 20,
    num_steps: int = 100,
    learning_rate=0.02,
    sampler: str = "sobol",
    chunk_size: int | None = None,
):
    """Global maximiser: raw samples over the box, top `num_restarts` refined, best returned.

    Args: acq_fn: x (d,) -> scalar; bounds: (2, d); sampler: "sobol" | "uniform" (static).
    SPEC reference counts are num_raw_samples=100_000, num_restarts=250.
    Returns: (x_best (d,), value ()).
    """
    validation.check_bounds(bounds)
    validation.check_choice(sampler, "sampler", ("sobol", "uniform"))
    bounds = jnp.asarray(bounds, _F64)
    lo, hi = bounds[0], bounds[1]
    d = bounds.shape[1]
    unit = jnp.stack([jnp.zeros(d, _F64), jnp.ones(d, _F64)])
    if sampler == "sobol":
        U = design.sobol(key, num_raw_samples, unit)
    else:
        U = jax.random.uniform(key, (num_raw_samples, d), _F64)

    def f(u):
        return acq_fn(lo + u * (hi - lo))

    if hasattr(acq_fn, "batch"):
        f.batch = lambda U: acq_fn.batch(lo + U * (hi - lo))

    vals = evaluate_batch(f, U, chunk_size)
    k = min(num_restarts, num_raw_samples)
    _, idx = jax.lax.top_k(vals, k)
    zeros, ones = unit[0], unit[1]
    ub, vb = jax.vmap(lambda u0: projected_ascent(f, u0, zeros, ones, num_steps, learning_rate))(U[idx])
    i = jnp.argmax(vb)
    return lo + ub[i] * (hi - lo), vb[i]


def local_boxes(X_obs, bounds, box_frac=0.1):
    """Boxes of side box_frac * (upper - lower) centred on each row of X_obs: (n, d), clipped.

    Returns (lo (n, d), hi (n, d)).
    """
    bounds = jnp.asarray(bounds, _F64)
    half = 0.5 * jnp.asarray(box_frac, _F64) * (bounds[1] - bounds[0])
    X = jnp.clip(jnp.asarray(X_obs, _F64), bounds[0], bounds[1])
    return jnp.maximum(X - half, bounds[0]), jnp.minimum(X + half, bounds[1])


def optimize_local(
    key,
    acq_fn,
    X_obs,
    mask,
    bounds,
    box_frac=0.1,
    num_samples_per_box: int = 2000,
    num_restarts_per_box: int = 5,
    num_steps: int = 50,
    learning_rate=0.05,
    chunk_size: int | None = None,
):
    """Local maximiser (the source's method): search only inside boxes around observed points.

    Around every observed row of X_obs: (n, d) (mask: (n,) True) a box of side
    box_frac * (upper - lower), clipped to bounds: (2, d); uniform samples in each box,
    the best `num_restarts_per_box` refined by projected ascent inside that box; all boxes
    at once (vmap). Masked rows make no box. box_frac is data.
    Returns: (x_best (d,), value ()).
    """
    validation.check_bounds(bounds)
    validation.check_matrix(X_obs, "X_obs")
    if not validation.is_traced(mask) and not np.any(np.asarray(mask)):
        raise ValueError("mask must mark at least one observed point for optimize_local")
    bounds = jnp.asarray(bounds, _F64)
    mask = jnp.asarray(mask, bool)
    lo, hi = local_boxes(X_obs, bounds, box_frac)
    n, d = lo.shape
    U = jax.random.uniform(key, (n, num_samples_per_box, d), _F64)
    P = lo[:, None, :] + U * (hi - lo)[:, None, :]
    vals = evaluate_batch(acq_fn, P.reshape(-1, d), chunk_size).reshape(n, num_samples_per_box)
    k = min(num_restarts_per_box, num_samples_per_box)
    _, idx = jax.lax.top_k(vals, k)  # (n, k)
    starts = jnp.take_along_axis(P, idx[..., None], axis=1)  # (n, k, d)

    def refine_box(starts_b, lo_b, hi_b):
        return jax.vmap(lambda x0: projected_ascent(acq_fn, x0, lo_b, hi_b, num_steps, learning_rate))(
            starts_b
        )

    xb, vb = jax.vmap(refine_box)(starts, lo, hi)  # (n, k, d), (n, k)
    vb = jnp.where(mask[:, None], vb, -jnp.inf)
    flat = jnp.argmax(vb.reshape(-1))
    # Clip again into the owning box: guards against any rounding at the box faces.
    b = flat // k
    x = jnp.clip(xb.reshape(-1, d)[flat], lo[b], hi[b])
    return x, vb.reshape(-1)[flat]
