"""Tiny dense algebra (3-, 4- and 6-vectors, 3x3 to 6x6 matrices) in a GPU form and a CPU form.

XLA's GPU backend gives every `dot`, every reduction and every gather its own kernel, and a kernel
costs about 1 us of launch latency at any size: the fused control step built from `@`, `jnp.sum`
and `x[argmin]` over arrays of 3 to 16 entries was a chain of 36 kernels on an H100
(`docs/latency.md` "Elementwise small algebra"). The same products written as sums of slices
multiplied elementwise, and selects instead of gathers, are loop fusions that XLA merges into few
kernels (26 for the whole step). The elementwise forms here keep the semantics of the jnp calls
they replace (leading dimensions broadcast; sums run over the small axis in index order). Used by
the controller, the allocation, the command paths, the failure checks, the episode's metrics and
the fused physics step.

On the CPU backend the elementwise forms are slower (the fused step takes 6.6 against 3.7 us a
step on a 2-core CPU, `docs/bench/profile_step_cpu_small.json`), so every function here is
`lax.platform_dependent`: the jnp form where the program is lowered for the CPU, the elementwise
form elsewhere. Both forms are tested on the CPU (`forced_forms`).
"""

from __future__ import annotations

import contextlib

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from mujoco.mjx._src.math import quat_integrate as mjx_quat_integrate
from mujoco.mjx._src.math import quat_to_mat as mjx_quat_to_mat

# --- The elementwise forms (the GPU's) ---------------------------------------------------------


def _ew_total(x):
    """Sum over the last axis, unrolled (x.shape[-1] small)."""
    out = x[..., 0]
    for i in range(1, x.shape[-1]):
        out = out + x[..., i]
    return out


def _ew_dot(a, b):
    """Inner product over the last axis (broadcasting the leading ones)."""
    return _ew_total(a * b)


def _ew_mv(m, v):
    """m @ v for m (..., r, c) and v (..., c)."""
    out = m[..., :, 0] * v[..., None, 0]
    for k in range(1, m.shape[-1]):
        out = out + m[..., :, k] * v[..., None, k]
    return out


def _ew_mtv(m, v):
    """m.T @ v for m (..., r, c) and v (..., r)."""
    out = m[..., 0, :] * v[..., 0, None]
    for k in range(1, m.shape[-2]):
        out = out + m[..., k, :] * v[..., k, None]
    return out


def _ew_mm(a, b):
    """a @ b for a (..., n, k) and b (..., k, m), as k rank-one updates."""
    out = a[..., :, 0, None] * b[..., None, 0, :]
    for k in range(1, a.shape[-1]):
        out = out + a[..., :, k, None] * b[..., None, k, :]
    return out


def cross(a, b):
    """a x b for 3-vectors (last axis), elementwise: one form on every backend."""
    return jnp.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                      a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                      a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def _ew_any_(x):
    """jnp.any over the last axis of a bool array."""
    out = x[..., 0]
    for i in range(1, x.shape[-1]):
        out = out | x[..., i]
    return out


def _ew_norm(x):
    """Euclidean norm over the last axis, with MJX's `math.norm` semantics: exactly 0 (and a zero
    gradient, not NaN) where every entry is within 1e-8 of 0."""
    is_zero = jnp.abs(x[..., 0]) <= 1e-8
    for i in range(1, x.shape[-1]):
        is_zero = is_zero & (jnp.abs(x[..., i]) <= 1e-8)
    safe = jnp.where(is_zero[..., None], jnp.ones_like(x), x)
    return jnp.where(is_zero, 0.0, jnp.sqrt(_ew_dot(safe, safe)))


def _ew_select(index, options):
    """options[index] for a traced integer index and a list of same-shaped arrays (or pytrees of
    arrays), as a chain of selects; an index outside the list is clamped, as jnp indexing does."""
    out = options[-1]
    for i in reversed(range(len(options) - 1)):
        out = jax.tree_util.tree_map(lambda a, b, i=i: jnp.where(index <= i, a, b), options[i], out)
    return out


def _ew_argmin_row(cost, rows):
    """rows[argmin(cost)] for cost (n,) and rows (n, m): the first row of least cost, found by a
    chain of selects."""
    best_c, best = cost[0], rows[0]
    for i in range(1, cost.shape[0]):  # the first NaN wins, as in jnp.argmin
        better = (cost[i] < best_c) | (jnp.isnan(cost[i]) & ~jnp.isnan(best_c))
        best = jnp.where(better, rows[i], best)
        best_c = jnp.where(better, cost[i], best_c)
    return best


def _ew_quat_integrate(q, v, dt):
    """MJX's `math.quat_integrate` (q (4,) advanced by body angular velocity v (3,) over dt, then
    normalised), with the norms and the quaternion product written elementwise."""
    n = _ew_norm(v)
    axis = v / (n + 1e-6 * (n == 0.0))
    half = 0.5 * dt * n
    s, c = jnp.sin(half), jnp.cos(half)
    d = jnp.concatenate([c[None], axis * s])
    r = jnp.stack([q[0] * d[0] - q[1] * d[1] - q[2] * d[2] - q[3] * d[3],
                   q[0] * d[1] + q[1] * d[0] + q[2] * d[3] - q[3] * d[2],
                   q[0] * d[2] - q[1] * d[3] + q[2] * d[0] + q[3] * d[1],
                   q[0] * d[3] + q[1] * d[2] - q[2] * d[1] + q[3] * d[0]])
    nr = _ew_norm(r)
    return r / (nr + 1e-6 * (nr == 0.0))


# Levi-Civita: skew(v) = sum_k v[k] * _LEVI_CIVITA[k] (constants, so no concatenate in the program).
_LEVI_CIVITA = np.array([[[0, 0, 0], [0, 0, -1], [0, 1, 0]],
                         [[0, 0, 1], [0, 0, 0], [-1, 0, 0]],
                         [[0, -1, 0], [1, 0, 0], [0, 0, 0]]], np.float64)


def _ew_quat_to_mat(q):
    """MJX's `math.quat_to_mat` (the rotation of q = (w, v), not normalised): (w^2 - v.v) I
    + 2 v v^T + 2 w skew(v), as broadcasts of constants: consumers fuse it instead of reading a
    concatenated matrix."""
    w, v = q[..., 0, None, None], q[..., 1:]
    eye, levi = jnp.asarray(np.eye(3), q.dtype), jnp.asarray(_LEVI_CIVITA, q.dtype)
    out = eye * (w * w - _ew_dot(v, v)[..., None, None]) + 2.0 * v[..., :, None] * v[..., None, :]
    for k in range(3):
        out = out + (2.0 * w * v[..., k, None, None]) * levi[k]
    return out


# --- The jnp forms (the CPU's) ----------------------------------------------------------------


def _np_total(x):
    return jnp.sum(x, axis=-1)


def _np_dot(a, b):
    return jnp.sum(a * b, axis=-1)


def _np_mv(m, v):
    return jnp.sum(m * v[..., None, :], axis=-1)


def _np_mtv(m, v):
    return jnp.sum(m * v[..., :, None], axis=-2)


def _np_mm(a, b):
    return jnp.matmul(a, b)


def _np_any(x):
    return jnp.any(x, axis=-1)


def _np_norm(x):
    is_zero = jnp.all(jnp.abs(x) <= 1e-8, axis=-1)
    safe = jnp.where(is_zero[..., None], jnp.ones_like(x), x)
    return jnp.where(is_zero, 0.0, jnp.linalg.norm(safe, axis=-1))


def _np_select(index, options):
    i = jnp.clip(index, 0, len(options) - 1)
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs)[i], *options)


def _np_argmin_row(cost, rows):
    return rows[jnp.argmin(cost)]


# --- The functions: one form per backend -------------------------------------------------------

FORMS = ("elementwise", "jnp")
_FORCED: list[str | None] = [None]


@contextlib.contextmanager
def forced_forms(forms: str):
    """Within the block, trace every function here in one form on every backend ("elementwise" or
    "jnp"), e.g. to test the GPU's form on the CPU. The form is not part of JAX's trace-cache key,
    so the block clears JAX's in-memory caches on entry and exit: nothing traced in one form is
    reused in another (the persistent compilation cache keys on the program, so it needs no
    clearing). For tests and benchmarks, not for library code."""
    if forms not in FORMS:
        raise ValueError(f"forms: must be one of {FORMS}, got {forms!r}")
    before, _FORCED[0] = _FORCED[0], forms
    jax.clear_caches()
    try:
        yield
    finally:
        _FORCED[0] = before
        jax.clear_caches()


def forced() -> str | None:
    """The form `forced_forms` imposes now (None: each backend's own)."""
    return _FORCED[0]


def _pick(jnp_form, elementwise_form, *args):
    forced = _FORCED[0]
    if forced is not None:
        return (elementwise_form if forced == "elementwise" else jnp_form)(*args)
    return lax.platform_dependent(*args, cpu=jnp_form, default=elementwise_form)


def total(x):
    """Sum over the last axis."""
    return _pick(_np_total, _ew_total, x)


def dot(a, b):
    """Inner product over the last axis (leading dimensions broadcast)."""
    return _pick(_np_dot, _ew_dot, a, b)


def mv(m, v):
    """m @ v for m (..., r, c) and v (..., c)."""
    return _pick(_np_mv, _ew_mv, m, v)


def mtv(m, v):
    """m.T @ v for m (..., r, c) and v (..., r)."""
    return _pick(_np_mtv, _ew_mtv, m, v)


def mm(a, b):
    """a @ b for a (..., n, k) and b (..., k, m)."""
    return _pick(_np_mm, _ew_mm, a, b)


def any_(x):
    """jnp.any over the last axis of a bool array."""
    return _pick(_np_any, _ew_any_, x)


def norm(x):
    """Euclidean norm over the last axis with MJX's `math.norm` semantics: exactly 0, with a zero
    gradient (not NaN), where every entry is within 1e-8 of 0."""
    return _pick(_np_norm, _ew_norm, x)


def select(index, options):
    """options[index] for a traced integer index and a list of same-shaped arrays (or pytrees);
    an index outside the list is clamped to it."""
    return _pick(_np_select, _ew_select, index, options)


def argmin_row(cost, rows):
    """rows[argmin(cost)] for cost (n,) and rows (n, m): the first row of least cost."""
    return _pick(_np_argmin_row, _ew_argmin_row, cost, rows)


def quat_to_mat(q):
    """MJX's `math.quat_to_mat`: the rotation matrix (3, 3) of the quaternion q (4,) (w, x, y, z)."""
    return _pick(mjx_quat_to_mat, _ew_quat_to_mat, q)


def quat_integrate(q, v, dt):
    """MJX's `math.quat_integrate`: q (4,) advanced by the body angular velocity v (3,) over dt,
    then normalised."""
    return _pick(mjx_quat_integrate, _ew_quat_integrate, q, v, dt)


__all__ = ["FORMS", "any_", "argmin_row", "cross", "dot", "forced_forms", "mm", "mtv", "mv", "norm",
           "quat_integrate", "quat_to_mat", "select", "total"]
