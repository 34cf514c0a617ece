"""Cholesky factor and triangular solve that never call jaxlib's batched LAPACK kernels on CPU.

jaxlib 0.10's CPU LAPACK kernels (potrf, trsm, ...) split a batch of matrices over XLA's
intra-op thread pool and block the calling pool thread until the pieces are done. Two such
calls in flight at once, on a pool of two threads (a 2-core machine), wait for each other
forever: the hang of a vmapped GP fit (issue 15). A batch of one runs inline, without the pool,
so under vmap these functions factor one matrix at a time on CPU (`lax.map`) and stay batched
on other platforms. Derivatives are those of `jnp.linalg.cholesky` / `triangular_solve`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _one_at_a_time_on_cpu(axis_size, single, batched, *args):
    """`batched(*args)` except on CPU, where it is `lax.map(single)` over the leading axis
    (a batch of one is left as it is: it runs inline)."""
    if axis_size == 1:
        return batched(*args)
    return jax.lax.platform_dependent(
        *args, cpu=lambda *a: jax.lax.map(lambda t: single(*t), a), default=batched)


def _with_plain_derivatives(fn, plain):
    """fn, differentiated as `plain` (custom_vmap alone has no reverse mode)."""
    wrapped = jax.custom_jvp(fn)

    @wrapped.defjvp
    def _jvp(primals, tangents):
        return wrapped(*primals), jax.jvp(plain, primals, tangents)[1]

    return wrapped


def _plain_cholesky(K):
    return jnp.linalg.cholesky(K)


@jax.custom_batching.custom_vmap
def _cholesky(K):
    return _plain_cholesky(K)


@_cholesky.def_vmap
def _cholesky_vmap(axis_size, in_batched, K):
    return _one_at_a_time_on_cpu(axis_size, _cholesky, _plain_cholesky, K), True


cholesky = _with_plain_derivatives(_cholesky, _plain_cholesky)
cholesky.__doc__ = """Lower Cholesky factor of K: (n, n) (NaN where K is not positive definite)."""


def _plain_inverse(L):
    # Right-side, untransposed: on CPU this variant of XLA's triangular solve is ~100x faster
    # than the left-side/transposed ones.
    eye = jnp.broadcast_to(jnp.eye(L.shape[-1], dtype=L.dtype), L.shape)
    return jax.lax.linalg.triangular_solve(L, eye, left_side=False, lower=True, transpose_a=False)


@jax.custom_batching.custom_vmap
def _lower_triangular_inverse(L):
    return _plain_inverse(L)


@_lower_triangular_inverse.def_vmap
def _inverse_vmap(axis_size, in_batched, L):
    return _one_at_a_time_on_cpu(axis_size, _lower_triangular_inverse, _plain_inverse, L), True


lower_triangular_inverse = _with_plain_derivatives(_lower_triangular_inverse, _plain_inverse)
lower_triangular_inverse.__doc__ = """L^-1 for a lower-triangular L: (n, n)."""
