"""Gradients of the episode reward with respect to the gains: exact (forward or reverse mode through
MJX), central finite differences and a smoothed antithetic estimate, each as one batched computation.

Two exact modes (docs/simulation.md, "Differentiable mode", gives their measured agreement with finite
differences of the converged model):
- "forward" (jax.jacfwd, 12 tangents in one vmapped pass): works through the converged solver
  (`HexaParams.solver_iterations` > 1 runs MJX's while loop, which forward mode differentiates), so
  it is the derivative of the same physics the studies score. The default for such scenes.
- "reverse" (jax.grad): MJX's solver is reverse-differentiable only at one Newton iteration (no while
  loop), i.e. on `reverse_mode_scene()`, whose sliding contact bounces: a different model. Cheaper
  per gradient for many parameters; the default for scenes with solver_iterations == 1.
Use float64 scenes for exact gradients through contact (float32 gave NaN at contact onset).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .model import DIFFERENTIABLE_ITERATIONS, HexaParams
from .rollout import RolloutOptions, batch_rollout, rollout
from .scene import Scene, make_scene
from .task import EpisodeSpec, Task

MODES = ("auto", "forward", "reverse")


def reverse_mode_scene(params: HexaParams = HexaParams(), dtype=jnp.float64) -> Scene:
    """`params` with the one-iteration solver that reverse mode needs (its contact bounces)."""
    return make_scene(dataclasses.replace(params, solver_iterations=DIFFERENTIABLE_ITERATIONS), dtype)


def reward_and_grad(scene: Scene, gains, task: Task, spec: EpisodeSpec,
                    options: RolloutOptions = RolloutOptions(), learned_mask=None,
                    objective: str = "reward", mode: str = "auto"):
    """(value, d value / d gains (12,)) of one episode, exact, through MJX.

    objective: "reward" (the total reward) or "tracking_error_m" (E_t).
    mode: "forward" (any scene), "reverse" (only scenes with solver_iterations == 1, see
      `reverse_mode_scene`), or "auto" (reverse there, forward otherwise). Pure; jit from outside.
    """
    if mode not in MODES:
        raise ValueError(f"mode: allowed {list(MODES)}, got {mode!r}")
    iterations = scene.params.solver_iterations
    if mode == "auto":
        mode = "reverse" if iterations == DIFFERENTIABLE_ITERATIONS else "forward"
    if mode == "reverse" and iterations != DIFFERENTIABLE_ITERATIONS:
        raise ValueError(f"mode: 'reverse' needs a scene with solver_iterations = "
                         f"{DIFFERENTIABLE_ITERATIONS} (mh.reverse_mode_scene()); this scene has "
                         f"{iterations}: use mode='forward' to differentiate the converged solver")

    def f(g):
        m = rollout(scene, g, task, spec, options, learned_mask)
        return getattr(m, objective)

    g = jnp.asarray(gains, scene.dtype)
    if mode == "reverse":
        return jax.value_and_grad(f)(g)
    grad, value = jax.jacfwd(lambda x: (f(x), f(x)), has_aux=True)(g)
    return value, grad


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
