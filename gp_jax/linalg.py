"""Cholesky factor and triangular solve that never call jaxlib's batched LAPACK kernels on CPU.

jaxlib 0.10's CPU LAPACK kernels (potrf, trsm, ...) split a batch of matrices over XLA's
intra-op thread pool and block the calling pool thread until the pieces are done. Two such
calls in flight at once, on a pool of two threads (a 2-core machine), wait for each other
forever: the hang of a vmapped GP fit (issue 15). A batch of one runs inline, without the pool,
so under vmap these functions factor one matrix at a time on CPU (`lax.map`) and stay batched
on other platforms. Derivatives are those of `jnp.linalg.cholesky` / `triangular_solve`.

The BLAS those kernels call (scipy's OpenBLAS) runs its own thread pool beside XLA's: on a loaded
2-core machine a 32 x 32 or 40 x 40 triangular inverse took 16 ms with it and 0.04-0.05 ms on one
thread, a vmapped n = 50 LML step 320 ms against 3.9 ms (docs/bench/blas_threads.json).
`limit_blas_threads` (entered by `gp_jax.float64()`) keeps it on one thread for a block; the
results are the same to the bit.
"""

from __future__ import annotations

import contextlib
import functools
import os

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


@functools.cache
def _scipy_blas():
    """threadpoolctl's controller of the BLAS libraries shipped inside scipy (what jaxlib's CPU
    LAPACK kernels call), or None when scipy brings none of its own (a system BLAS); found once."""
    import scipy
    import scipy.linalg.cython_blas  # noqa: F401  (loads the BLAS, as jaxlib's kernels do)
    import threadpoolctl

    root = os.path.dirname(os.path.realpath(scipy.__file__))
    ctl = threadpoolctl.ThreadpoolController()
    paths = [i["filepath"] for i in ctl.info() if i["user_api"] == "blas"
             and os.path.realpath(i["filepath"]).startswith((root + os.sep, root + ".libs" + os.sep))]
    return ctl.select(filepath=paths) if paths else None


@contextlib.contextmanager
def limit_blas_threads(num_threads: int | None = 1):
    """Context manager: scipy's BLAS (the one jaxlib's CPU LAPACK kernels call) uses at most
    `num_threads` threads in the block, restored on exit; None changes nothing. For the small
    matrices of a GP its threads only compete with XLA's for the cores (module docstring).
    Programs that enable jax_enable_x64 themselves instead of `gp_jax.float64()` may enter it.

    The BLAS setting is process-wide and each block restores what it found: nested blocks of one
    thread are fine, blocks that overlap in several threads are not supported (the one that exits
    last would leave the limit of another)."""
    if num_threads is not None and (isinstance(num_threads, bool) or not isinstance(num_threads, int)
                                    or num_threads < 1):
        raise ValueError(f"blas_threads: must be an integer >= 1 or None, got {num_threads!r}")
    blas = None if num_threads is None else _scipy_blas()
    if blas is None:
        yield
        return
    with blas.limit(limits=num_threads):
        yield
