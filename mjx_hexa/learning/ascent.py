"""Gradient ascent on an objective's reward: optax Adam on the log of the learned values, from a
start point per run, `steps` sequential episodes (or batches of episodes) a run, vmapped over runs.

Two estimates of the gradient:
- "exact": forward mode through the rollout (`jax.jacfwd`, d tangents, one episode a step). Through
  the converged solver only forward mode works (MJX's while loop is not reverse-differentiable),
  and contact needs a float64 scene (float32 gave NaN at contact onset; mjx_hexa/sim/gradients.py).
- "smoothed": the antithetic estimate of `pairs` random directions of scale `sigma` in log space,
  2 pairs + 1 episodes a step (the centre gives the step's observation).

A step's observation is the one at the iterate it starts from: the first is the start point. A
non-finite gradient component counts as zero (a failed iterate; for the smoothed estimate one
non-finite perturbed episode makes every component non-finite, so the whole step is zero);
Adam's momentum carries on. z is not projected onto the box: a coordinate pushed past a bound is
flown at the bound, where its gradient is zero, so it stays there while the momentum lasts.

Uses: the study's gradient phase (experiments/hexarotor, both estimates) and the gradient start of
the safe learners (their initial design begins with an exact ascent path from the default gains,
which halves the defaults' E_t within 10 episodes on the reference task).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .objective import Observation

ESTIMATES = ("exact", "smoothed")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class AscentPath:
    """x: (R, steps, d) the iterate each step starts from (x[:, 0] the start, clipped to the
    bounds), obs: Observation with (R, steps) leaves at those iterates, last: (R, d) the iterate
    after the last step."""

    x: jax.Array
    obs: Observation
    last: jax.Array


def check(estimate: str, steps: int, lr: float, pairs: int = 1, sigma: float = 0.1) -> None:
    """Clear errors for bad settings, before any trace."""
    if estimate not in ESTIMATES:
        raise ValueError(f"ascent estimate: must be one of {ESTIMATES}, got {estimate!r}")
    if not (isinstance(steps, int) and steps >= 1):
        raise ValueError(f"ascent steps: must be an integer >= 1, got {steps!r}")
    if not lr > 0:
        raise ValueError(f"ascent lr: must be > 0, got {lr!r}")
    if estimate == "smoothed" and not (pairs >= 1 and sigma > 0):
        raise ValueError(f"ascent pairs, sigma: need pairs >= 1 and sigma > 0, got {pairs}, {sigma}")


def ascent(objective, scene, x0, tasks, keys, *, steps: int, lr: float, estimate: str = "exact",
           pairs: int = 2, sigma: float = 0.1, episode_dtype=None) -> AscentPath:
    """Adam ascent of objective's reward from x0 (R, d) learned values, on each run's task (tasks
    with (R,) leaves; keys (R, 2), used by the smoothed estimate). Pure: jit it at the top with
    the objective and settings static. The iterates are exp(z) clipped to the objective's bounds;
    z and Adam's state are in x0's dtype (float64 for the exact estimate through contact), the
    episodes' learned values in episode_dtype (None: the same; float32 for a float32 scene)."""
    check(estimate, steps, lr, pairs, sigma)
    lo, hi = (jnp.asarray(b, x0.dtype) for b in objective.bounds)
    opt = optax.adam(lr)

    def at(z):
        return jnp.clip(jnp.exp(z), lo, hi)

    def episode(sc, z, task):
        """(reward, Observation of one episode at exp(z))."""
        x = at(z) if episode_dtype is None else at(z).astype(episode_dtype)
        o = objective(sc, x[None, None], jax.tree_util.tree_map(lambda a: a[None], task))
        return o.y[0, 0], jax.tree_util.tree_map(lambda a: a[0, 0], o)

    def exact(z, _key, sc, task):
        grad, o = jax.jacfwd(lambda zi: episode(sc, zi, task), has_aux=True)(z)
        return grad, o

    def smoothed(z, key, sc, task):
        eps = jax.random.normal(key, (pairs, z.shape[0]), z.dtype)
        zz = jnp.concatenate([z + sigma * eps, z - sigma * eps, z[None]])
        vals, obs = jax.vmap(lambda zi: episode(sc, zi, task))(zz)
        grad = jnp.mean(0.5 * (vals[:pairs] - vals[pairs:2 * pairs])[:, None] * eps, 0) / sigma
        return grad, jax.tree_util.tree_map(lambda a: a[-1], obs)

    grad_fn = exact if estimate == "exact" else smoothed

    def one(z0, task, key):
        def step(carry, k):
            z, st = carry
            grad, o = grad_fn(z, k, scene, task)
            upd, st = opt.update(-jnp.where(jnp.isfinite(grad), grad, 0.0), st, z)
            return (optax.apply_updates(z, upd), st), (at(z), o)

        (z, _), (xs, obs) = jax.lax.scan(step, (z0, opt.init(z0)), jax.random.split(key, steps))
        return xs, obs, at(z)

    z0 = jnp.log(jnp.clip(x0, lo, hi))
    xs, obs, last = jax.vmap(one)(z0, tasks, jnp.asarray(keys))
    return AscentPath(xs, obs, last)


def start_design(objective, scene, x0, tasks, keys, *, steps: int, lr: float) -> np.ndarray:
    """The gradient start of a learner's initial design: each run's exact ascent path of `steps`
    episodes from x0 (d,) (e.g. the default gains' learned values), as `driver.run`'s `designs`
    entry (R, steps, d), numpy. One jitted program; call it inside `gp_jax.float64()` with a float64
    scene (the exact estimate through contact)."""
    dtype = np.dtype(getattr(scene, "dtype", np.float64))
    if dtype != np.float64:
        raise ValueError(f"start_design: scene dtype {dtype.name}; the exact gradient through contact needs a "
                         "float64 scene (make_scene(params, jnp.float64) inside gp_jax.float64())")
    x0 = jnp.broadcast_to(jnp.asarray(x0, jnp.float64), (np.shape(keys)[0], np.shape(x0)[-1]))
    run = jax.jit(functools.partial(ascent, objective, steps=steps, lr=lr))
    return np.asarray(run(scene, x0, tasks, keys).x)
