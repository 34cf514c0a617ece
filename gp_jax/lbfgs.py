"""Box-constrained L-BFGS that always terminates: at most `max_iterations` iterations, each with
at most `max_linesearch` objective evaluations, and at most `max_evaluations` in all, in
`lax.while_loop`s (eager, jit and vmap alike).

Projected L-BFGS: a variable on a bound whose gradient points out of the box is held fixed for
the step, the two-loop direction is taken on the free ones, and trial points are projected back
into the box. One objective evaluation per line-search trial and no `lax.cond`, so a vmapped
call never has two objective evaluations (two batched Cholesky factorisations, for a GP) in
flight at once.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

_F64 = jnp.float64
_EPS = float(jnp.finfo(jnp.float64).eps)

# status codes of LBFGSResult.status
(RUNNING, CONVERGED_GRADIENT, CONVERGED_VALUE, MAX_ITERATIONS, LINESEARCH_FAILED, NONFINITE_START,
 MAX_EVALUATIONS) = range(7)
STATUS_NAMES = ("running", "gradient_tolerance", "value_tolerance", "max_iterations",
                "linesearch_failed", "nonfinite_start", "max_evaluations")


@dataclasses.dataclass(frozen=True)
class LBFGSResult:
    """Outcome of `minimize`. x: (p,) best point found (inside the box); value, grad: the
    objective and its gradient there (value = +inf when the start was not finite);
    num_iterations, num_evaluations: int scalars; status: int (see STATUS_NAMES);
    converged: bool, a tolerance was met (gradient or relative decrease)."""

    x: jax.Array
    value: jax.Array
    grad: jax.Array
    num_iterations: jax.Array
    num_evaluations: jax.Array
    status: jax.Array

    @property
    def converged(self):
        return (self.status == CONVERGED_GRADIENT) | (self.status == CONVERGED_VALUE)


jax.tree_util.register_dataclass(
    LBFGSResult, data_fields=[f.name for f in dataclasses.fields(LBFGSResult)], meta_fields=[]
)


def _finite(v, g):
    return jnp.isfinite(v) & jnp.all(jnp.isfinite(g))


def _free(x, g, lower, upper):
    """Variables that may move: not on a bound with the gradient pushing out of the box."""
    return ~(((x <= lower) & (g > 0)) | ((x >= upper) & (g < 0)))


def _two_loop(q, S, Y, rho):
    """-H q for the L-BFGS inverse-Hessian approximation; memory rows newest last, rho = 0 on
    empty rows (which then change nothing)."""
    m = S.shape[0]

    def backward(q, i):
        a = rho[i] * jnp.dot(S[i], q)
        return q - a * Y[i], a

    q, alphas = jax.lax.scan(backward, q, jnp.arange(m - 1, -1, -1))
    yy = jnp.dot(Y[-1], Y[-1])
    gamma = jnp.where(rho[-1] > 0, jnp.dot(S[-1], Y[-1]) / jnp.where(yy > 0, yy, 1.0), 1.0)

    def forward(r, i_a):
        i, a = i_a
        b = rho[i] * jnp.dot(Y[i], r)
        return r + (a - b) * S[i], None

    r, _ = jax.lax.scan(forward, gamma * q, (jnp.arange(m), alphas[::-1]))
    return -r


def minimize(value_and_grad, x0, lower, upper, max_iterations: int = 100, memory: int = 10,
             max_linesearch: int = 20, gtol: float = 1e-5, ftol: float = 2.2e-9,
             max_evaluations: int | None = None) -> LBFGSResult:
    """Minimise f over the box [lower, upper] from x0.

    Args:
      value_and_grad: x (p,) -> (f scalar, grad (p,)); non-finite values are rejected trials.
      x0, lower, upper: (p,) float64; bounds may be +-inf; x0 is projected into the box.
      max_iterations, memory, max_linesearch: static ints (the caps that bound the work).
      max_evaluations: cap on all calls of value_and_grad, the one at x0 included (None: only
        the caps above, so at most 1 + max_iterations * max_linesearch).
      gtol: stop when max |projected gradient| <= gtol.
      ftol: stop when (f_k - f_{k+1}) / max(|f_k|, |f_{k+1}|, 1) <= ftol (SciPy's L-BFGS-B rule).
    Returns: LBFGSResult. Every accepted step lowered f (Armijo), so `value` is the lowest seen.
    A failed line search drops the memory and retries along the projected steepest descent;
    if that fails too the run stops with status LINESEARCH_FAILED.
    """
    if max_evaluations is None:
        max_evaluations = 1 + max_iterations * max_linesearch
    lower = jnp.asarray(lower, _F64)
    upper = jnp.asarray(upper, _F64)
    x0 = jnp.clip(jnp.asarray(x0, _F64), lower, upper)
    p = x0.shape[0]
    f0, g0 = value_and_grad(x0)
    ok0 = _finite(f0, g0)
    f0 = jnp.where(ok0, f0, jnp.inf)
    g0 = jnp.where(ok0, g0, 0.0)
    pg0 = jnp.where(_free(x0, g0, lower, upper), g0, 0.0)
    status0 = jnp.where(ok0, jnp.where(jnp.max(jnp.abs(pg0)) <= gtol, CONVERGED_GRADIENT, RUNNING),
                        NONFINITE_START)
    zeros_m = jnp.zeros((memory, p), _F64)
    init = (x0, f0, g0, zeros_m, zeros_m, jnp.zeros((memory,), _F64),
            jnp.zeros((), jnp.int32), jnp.ones((), jnp.int32), status0.astype(jnp.int32))

    def cond(state):
        *_, it, nfev, status = state
        return (status == RUNNING) & (it < max_iterations) & (nfev < max_evaluations)

    def body(state):
        x, f, g, S, Y, rho, it, nfev, _ = state
        free = _free(x, g, lower, upper)
        gf = jnp.where(free, g, 0.0)
        have_memory = rho[-1] > 0
        d = jnp.where(free, _two_loop(gf, S, Y, rho), 0.0)
        slope = jnp.dot(d, gf)
        steepest = ~have_memory | ~(slope < 0) | ~jnp.isfinite(slope)
        d = jnp.where(steepest, -gf, d)
        # Without curvature information, the first trial moves the largest component by 1.
        step0 = jnp.where(steepest, jnp.minimum(1.0, 1.0 / jnp.maximum(jnp.max(jnp.abs(d)), 1e-300)), 1.0)
        slope_used = jnp.where(steepest, -jnp.dot(gf, gf), slope)

        def ls_cond(ls):
            _, k, accepted, *_ = ls
            return ~accepted & (k < max_linesearch) & (nfev + k < max_evaluations)

        def ls_body(ls):
            step, k, _, _, _, _ = ls
            xt = jnp.clip(x + step * d, lower, upper)
            ft, gt = value_and_grad(xt)
            # Armijo on the projected step; never a rise, even if projection spoiled the slope.
            decrease = jnp.minimum(jnp.dot(g, xt - x), 0.0)
            good = _finite(ft, gt) & (ft <= f + 1e-4 * decrease)
            # Backtrack by a safeguarded quadratic fit when f is finite, else halve.
            denom = 2.0 * (ft - f - step * slope_used)
            quad = jnp.where((denom > 0) & jnp.isfinite(ft), -slope_used * step**2 / denom, 0.5 * step)
            new_step = jnp.clip(quad, 0.1 * step, 0.5 * step)
            return (jnp.where(good, step, new_step), k + 1, good, xt, jnp.where(good, ft, f),
                    jnp.where(good, gt, g))

        ls0 = (step0, jnp.zeros((), jnp.int32), jnp.zeros((), bool), x, f, g)
        _, k, accepted, xt, ft, gt = jax.lax.while_loop(ls_cond, ls_body, ls0)
        moved = accepted & jnp.any(xt != x)

        s, yv = xt - x, gt - g
        sy = jnp.dot(s, yv)
        store = moved & (sy > _EPS * jnp.dot(yv, yv))
        roll = lambda M, v: jnp.where(store, jnp.roll(M, -1, axis=0).at[-1].set(v), M)  # noqa: E731
        S_new, Y_new = roll(S, s), roll(Y, yv)
        rho_new = jnp.where(store, jnp.roll(rho, -1).at[-1].set(1.0 / jnp.where(store, sy, 1.0)), rho)
        # A quasi-Newton step that failed (or that the box cancelled) forgets the memory: the
        # next iteration is projected steepest descent.
        forget = ~moved & ~steepest
        S_new = jnp.where(forget, 0.0, S_new)
        Y_new = jnp.where(forget, 0.0, Y_new)
        rho_new = jnp.where(forget, 0.0, rho_new)

        x_new = jnp.where(moved, xt, x)
        f_new = jnp.where(moved, ft, f)
        g_new = jnp.where(moved, gt, g)
        pg = jnp.where(_free(x_new, g_new, lower, upper), g_new, 0.0)
        rel = (f - f_new) / jnp.maximum(jnp.maximum(jnp.abs(f), jnp.abs(f_new)), 1.0)
        status = jnp.where(
            moved,
            jnp.where(jnp.max(jnp.abs(pg)) <= gtol, CONVERGED_GRADIENT,
                      jnp.where(rel <= ftol, CONVERGED_VALUE, RUNNING)),
            # Steepest descent that cannot move: failed search, or a step below rounding.
            jnp.where(steepest, jnp.where(accepted, CONVERGED_GRADIENT, LINESEARCH_FAILED), RUNNING))
        # Out of evaluations (a search cut short by the budget has not failed).
        out_of_budget = nfev + k >= max_evaluations
        status = jnp.where(out_of_budget & ((status == RUNNING) | (status == LINESEARCH_FAILED)),
                           MAX_EVALUATIONS, status)
        return (x_new, f_new, g_new, S_new, Y_new, rho_new, it + 1, nfev + k, status.astype(jnp.int32))

    x, f, g, _, _, _, it, nfev, status = jax.lax.while_loop(cond, body, init)
    status = jnp.where(status == RUNNING, MAX_ITERATIONS, status).astype(jnp.int32)
    return LBFGSResult(x, f, g, it, nfev, status)
