"""Synthetic safe-optimisation problems that carry their facts: a reward, a safety margin (safe iff
> 0), a safe seed point and the best safe value and point in closed form.

Both put the unconstrained optimum in the unsafe region, so the best safe point lies on the
boundary, as the best gains lie next to the stability limit.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax.numpy as jnp
import numpy as np

_F64 = jnp.float64


@dataclasses.dataclass(frozen=True)
class SafeTestProblem:
    """name; dims; bounds (2, d); reward X (k, d) -> (k,) (maximise); margin X (k, d) -> (k,);
    safe_seed (d,) with margin > 0; optimum_value: max reward over the safe set; optimizer (d,).

    __call__(X) -> (reward, margin), the objective form `safe_search.run_safe_bo` takes.
    """

    name: str
    dims: int
    bounds: np.ndarray
    reward: Callable = dataclasses.field(repr=False)
    margin: Callable = dataclasses.field(repr=False)
    safe_seed: np.ndarray
    optimum_value: float
    optimizer: np.ndarray
    safe_volume_fraction: float

    __test__ = False  # not a pytest class

    def __call__(self, X):
        X = jnp.atleast_2d(jnp.asarray(X, _F64))
        return self.reward(X), self.margin(X)

    def with_failures(self):
        """X -> (reward, failed): what plain BO sees of the same problem (`bo.run_bo`'s objective)."""
        return lambda X: (self.reward(jnp.atleast_2d(jnp.asarray(X, _F64))),
                          ~(self.margin(jnp.atleast_2d(jnp.asarray(X, _F64))) > 0.0))


def _ball_volume(d: int) -> float:
    from math import gamma, pi
    return pi ** (d / 2) / gamma(d / 2 + 1)


def safe_disk_bowl(centre=(0.3, 0.3), radius=0.3, peak=(0.8, 0.85)) -> SafeTestProblem:
    """2-D: reward -||x - peak||^2, safe iff ||x - centre|| < radius (margin = 1 - ||x - c|| / r).

    Best safe point c + r (peak - c) / ||peak - c||, value -(||peak - c|| - r)^2.
    """
    c = np.asarray(centre, np.float64)
    p = np.asarray(peak, np.float64)
    dist = float(np.linalg.norm(p - c))
    if dist <= radius:
        raise ValueError("peak must lie outside the safe disk")
    opt = c + radius * (p - c) / dist
    cj, pj = jnp.asarray(c), jnp.asarray(p)
    return SafeTestProblem(
        name="safe_disk_bowl", dims=2, bounds=np.array([[0.0, 0.0], [1.0, 1.0]]),
        reward=lambda X: -jnp.sum((X - pj) ** 2, axis=1),
        margin=lambda X: 1.0 - jnp.linalg.norm(X - cj, axis=1) / radius,
        safe_seed=c.copy(), optimum_value=-((dist - radius) ** 2), optimizer=opt,
        safe_volume_fraction=np.pi * radius**2,
    )


def safe_ellipsoid_linear(centre=(0.4,) * 6, radii=(0.35, 0.3, 0.3, 0.25, 0.25, 0.2),
                          weights=(1.0, 0.8, 0.6, 0.5, 0.4, 0.3)) -> SafeTestProblem:
    """d-D (6 by default): reward w . x, safe iff sum(((x - c) / r)^2) < 1 (margin = 1 - that sum).

    Best safe point c + r^2 w / ||r w||, value w . c + ||r w|| (Cauchy-Schwarz).
    """
    c = np.asarray(centre, np.float64)
    r = np.asarray(radii, np.float64)
    w = np.asarray(weights, np.float64)
    if not (c.shape == r.shape == w.shape) or np.any(c - r < 0) or np.any(c + r > 1):
        raise ValueError("centre, radii, weights must share one shape and the ellipsoid must fit the unit cube")
    d = c.shape[0]
    norm = float(np.linalg.norm(r * w))
    cj, rj, wj = jnp.asarray(c), jnp.asarray(r), jnp.asarray(w)
    return SafeTestProblem(
        name=f"safe_ellipsoid_linear{d}", dims=d, bounds=np.stack([np.zeros(d), np.ones(d)]),
        reward=lambda X: X @ wj,
        margin=lambda X: 1.0 - jnp.sum(((X - cj) / rj) ** 2, axis=1),
        safe_seed=c.copy(), optimum_value=float(w @ c) + norm, optimizer=c + r**2 * w / norm,
        safe_volume_fraction=_ball_volume(d) * float(np.prod(r)),
    )
