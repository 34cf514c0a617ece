"""Gradients of the episode reward with respect to the gains: exact (reverse mode through MJX),
central finite differences and a smoothed antithetic estimate, each as one batched computation.

Differentiable mode: the scene's constraint solver runs `solver_iterations=1` (MJX then skips its
while loop) and the line search is MJX's scan-based loop, so `jax.grad` flows through every step.
These are the default settings of HexaParams, i.e. the same physics the studies use. In free flight
the exact gradient matches finite differences to float64 precision; through the sliding contact it
does not (docs/simulation.md gives the measurements), so prefer `smoothed_gradient` there.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .rollout import RolloutOptions, batch_rollout, rollout
from .scene import Scene
from .task import EpisodeSpec, Task


def reward_and_grad(scene: Scene, gains, task: Task, spec: EpisodeSpec,
                    options: RolloutOptions = RolloutOptions(), learned_mask=None,
                    objective: str = "reward"):
    """(value, d value / d gains (12,)) of one episode by reverse-mode autodiff through MJX.

    objective: "reward" (the total reward) or "tracking_error_m" (E_t). Pure; jit from outside.
    """

    def f(g):
        m = rollout(scene, g, task, spec, options, learned_mask)
        return getattr(m, objective)

    return jax.value_and_grad(f)(jnp.asarray(gains, scene.dtype))


def finite_difference_gradient(scene: Scene, gains, task: Task, spec: EpisodeSpec, step,
                               options: RolloutOptions = RolloutOptions(), learned_mask=None,
                               objective: str = "reward", relative: bool = True):
    """Central differences along each of the 12 gains, all 24 episodes in one batch.

    step: scalar; a relative step (h * |g_i|) if `relative`, else absolute. Returns (12,).
    """
    g = jnp.asarray(gains, scene.dtype)
    n = g.shape[0]
    h = step * jnp.abs(g) if relative else jnp.full_like(g, step)
    eye = jnp.eye(n, dtype=g.dtype) * h[None, :]
    batch = jnp.concatenate([g[None] + eye, g[None] - eye])
    tasks = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (2 * n,) + jnp.shape(x)), task)
    vals = getattr(batch_rollout(scene, batch, tasks, spec, options, learned_mask), objective)
    return (vals[:n] - vals[n:]) / (2.0 * h)


def smoothed_gradient(key, scene: Scene, gains, task: Task, spec: EpisodeSpec, sigma,
                      num_pairs: int = 64, options: RolloutOptions = RolloutOptions(),
                      learned_mask=None, objective: str = "reward", relative: bool = True):
    """Antithetic Gaussian-smoothing estimate of the gradient, one batch of 2 * num_pairs episodes.

    Estimates grad of E[f(g + s * eps)], eps ~ N(0, I), s = sigma * |g| (relative) or sigma:
      (1 / (2 N)) sum_k (f(g + s eps_k) - f(g - s eps_k)) eps_k / s.
    Returns:
      (gradient (12,), standard error (12,)) of the estimate.
    """
    g = jnp.asarray(gains, scene.dtype)
    s = sigma * jnp.abs(g) if relative else jnp.full_like(g, sigma)
    eps = jax.random.normal(key, (num_pairs, g.shape[0]), g.dtype)
    batch = jnp.concatenate([g[None] + s * eps, g[None] - s * eps])
    tasks = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (2 * num_pairs,) + jnp.shape(x)), task)
    vals = getattr(batch_rollout(scene, batch, tasks, spec, options, learned_mask), objective)
    per_pair = 0.5 * (vals[:num_pairs] - vals[num_pairs:])[:, None] * eps / s[None, :]
    return jnp.mean(per_pair, axis=0), jnp.std(per_pair, axis=0) / jnp.sqrt(num_pairs)
