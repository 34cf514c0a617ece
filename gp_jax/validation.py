"""Host-side input checks for the public entry points; skipped for traced values (inside jit/vmap)."""

from __future__ import annotations

import jax
import numpy as np


class FieldError(ValueError):
    """A bad setting: `field` names it, `reason` says what is allowed ("must be >= 1, got 0")."""

    def __init__(self, field: str, reason: str):
        super().__init__(f"{field} {reason}")
        self.field, self.reason = field, reason


def check_float64(where: str):
    """GP algebra is float64: refuse to run (or trace) it while JAX is in 32-bit mode."""
    if not jax.config.read("jax_enable_x64"):
        raise RuntimeError(f"{where}: gp_jax runs in float64; call it inside `with gp_jax.float64():` "
                           "(or enable jax_enable_x64 for the whole program)")


def is_traced(*xs) -> bool:
    """True when any argument is a JAX tracer (checks must then be skipped)."""
    return any(isinstance(leaf, jax.core.Tracer) for x in xs for leaf in jax.tree_util.tree_leaves(x))


def check_bounds(bounds, dims: int | None = None, name: str = "bounds"):
    """bounds: (2, d) with lower < upper, finite."""
    if is_traced(bounds):
        return
    b = np.asarray(bounds, dtype=np.float64)
    if b.ndim != 2 or b.shape[0] != 2:
        raise ValueError(f"{name} must have shape (2, d) = (lower, upper), got shape {b.shape}")
    if dims is not None and b.shape[1] != dims:
        raise ValueError(f"{name} must have shape (2, {dims}), got shape {b.shape}")
    if not np.all(np.isfinite(b)):
        raise ValueError(f"{name} must be finite")
    bad = np.nonzero(~(b[0] < b[1]))[0]
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"{name}: lower must be < upper in every dimension; dimension {i} has "
            f"lower={b[0, i]} >= upper={b[1, i]}"
        )


def check_matrix(x, name: str, dims: int | None = None, rows: int | None = None):
    """x: (n, d) finite."""
    if is_traced(x):
        return
    a = np.asarray(x)
    if a.ndim != 2:
        raise ValueError(f"{name} must be 2-D (n, d), got shape {a.shape}")
    if dims is not None and a.shape[1] != dims:
        raise ValueError(f"{name} must have {dims} columns (n, {dims}), got shape {a.shape}")
    if rows is not None and a.shape[0] != rows:
        raise ValueError(f"{name} must have {rows} rows, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite (found NaN or inf)")


def check_vector(y, name: str, length: int | None = None, finite: bool = True, mask=None):
    """y: (n,), finite where mask (if given) is True."""
    if is_traced(y, mask):
        return
    a = np.asarray(y)
    if a.ndim != 1:
        raise ValueError(f"{name} must be 1-D (n,), got shape {a.shape}")
    if length is not None and a.shape[0] != length:
        raise ValueError(f"{name} must have length {length}, got shape {a.shape}")
    if finite:
        m = np.ones(a.shape, bool) if mask is None else np.asarray(mask, bool)
        if not np.all(np.isfinite(a[m])):
            raise ValueError(f"{name} must be finite where observed (found NaN or inf)")


def check_in_bounds(x, bounds, name: str = "x", tol: float = 1e-9):
    """Every row of x: (n, d) lies inside bounds: (2, d)."""
    if is_traced(x, bounds):
        return
    a = np.asarray(x, np.float64)
    b = np.asarray(bounds, np.float64)
    span = b[1] - b[0]
    lo = a < b[0] - tol * span
    hi = a > b[1] + tol * span
    if np.any(lo | hi):
        r, c = np.argwhere(lo | hi)[0]
        raise ValueError(
            f"{name}[{r}, {c}] = {a[r, c]} is outside bounds: allowed range "
            f"[{b[0, c]}, {b[1, c]}]"
        )


def check_data(X, y, mask, name_prefix: str = ""):
    """A masked data buffer X: (n, d), y: (n,), mask: (n,) of matching length, y finite where observed
    (and JAX in 64-bit mode, which the GP algebra that consumes the buffer needs)."""
    check_float64("GP data")
    if is_traced(X, y, mask):
        return
    check_matrix(X, name_prefix + "X")
    n = np.asarray(X).shape[0]
    m = np.asarray(mask)
    if m.shape != (n,):
        raise ValueError(f"{name_prefix}mask must have shape ({n},) to match X, got {m.shape}")
    check_vector(y, name_prefix + "y", length=n, mask=m.astype(bool))


def check_choice(value, name: str, allowed):
    if value not in allowed:
        raise FieldError(name, f"must be one of {sorted(allowed)}, got {value!r}")
