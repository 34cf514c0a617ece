"""The objective of gain learning: candidates x (runs, k, d) of a search space -> observations
(y, failed, aux), one simulated episode per candidate on its run's task.

The reward is the simulator's (`sim.rewards.episode_reward`, with the gains term over the learned
values); this module only lays candidates out as episodes and episodes back as observations. Robust
scoring over several surfaces is a wrapper (`Robust`), as Brax wraps an environment, and
`evaluate_jointly` simulates the candidates of several objectives as ONE batch (lock-step methods).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..sim.gains import SearchSpace
from ..sim.rollout import Metrics, RolloutOptions, batch_rollout
from ..sim.scene import Scene
from ..sim.task import EpisodeSpec, Task

F64 = jnp.float64
# Metrics fields an observation carries beside y and failed, and how Robust folds them over surfaces.
AUX_FIELDS = ("tracking_error_m", "rotation_error_rad", "failure_reason", "failure_time_s",
              "peak_contact_force_n", "mean_contact_force_n", "contact_fraction",
              "saturation_fraction", "safety_margin", "longest_no_contact_s", "longest_saturation_s",
              "peak_tilt_rad", "onset_force_n")
# How Robust folds a field over surfaces: the worst case (max; min for the margin), else the mean.
_FOLD_OVER_SURFACES = {**dict.fromkeys(("failure_reason", "peak_contact_force_n", "longest_no_contact_s",
                                        "longest_saturation_s", "peak_tilt_rad"), jnp.max),
                       "safety_margin": jnp.min, "onset_force_n": jnp.min}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Observation:
    """What BO is told about candidates: y (runs, k) float64, the reward (the failure reward for a
    failed episode); failed (runs, k) bool; aux: dict of (runs, k) episode figures (AUX_FIELDS and
    `terms`, the named reward terms), floats in float64."""

    y: Any
    failed: Any
    aux: dict


def observation(m: Metrics, shape) -> Observation:
    """Metrics of one episode per candidate ((prod(shape),) leaves) -> Observation of `shape`."""
    def f(a):
        a = jnp.reshape(a, shape)
        return a.astype(F64) if jnp.issubdtype(a.dtype, jnp.floating) else a

    aux = {name: f(getattr(m, name)) for name in AUX_FIELDS}
    aux["terms"] = {name: f(v) for name, v in m.terms.items()}
    return Observation(y=f(m.reward), failed=jnp.reshape(m.failed, shape), aux=aux)


# The least margin the onset cap gives a safe episode (GainObjective.onset_margin_n).
ONSET_MARGIN_FLOOR = 1e-3


@dataclasses.dataclass(frozen=True)
class GainObjective:
    """One episode per candidate: x (runs, k, d) learned values of `space` -> gains -> rollout on the
    run's task -> Observation. Static configuration only (hashable); the scene and tasks are data.
    chunk_size: episodes per vmapped chunk of a batch (None: all at once). onset_margin_n: None
    (default): aux["safety_margin"] is the rollout's (`failure.episode_margin`); a force F > 0: a
    safe episode's margin is at most its onset_force_n / F (clipped to [ONSET_MARGIN_FLOOR, 1], so
    that it stays > 0), so that the safe
    learner's margin GP sees the contact weaken before it is lost (a failed episode keeps its
    negative margin)."""

    space: SearchSpace
    spec: EpisodeSpec
    options: RolloutOptions = RolloutOptions()
    chunk_size: int | None = None
    onset_margin_n: float | None = None

    def __post_init__(self):
        if self.onset_margin_n is not None and not (np.isfinite(self.onset_margin_n) and self.onset_margin_n > 0):
            raise ValueError(f"GainObjective.onset_margin_n: must be None or a force > 0 (N), got {self.onset_margin_n}")

    @property
    def bounds(self) -> np.ndarray:
        """(2, d) box of the learned values."""
        return np.stack(self.space.lower_upper())

    @property
    def failure_value(self) -> float:
        """The score of a failed episode: what BO must tell the GP for a failure."""
        return self.options.weights.failure_reward

    def episodes(self, x, tasks: Task):
        """x (R, k, d), tasks with (R,) leaves -> (gains (E, 12), tasks (E,), learned mask (12,) as a
        tuple): E = R k episodes, run-major."""
        r, k, d = x.shape
        tasks = jax.tree_util.tree_map(lambda a: jnp.repeat(a, k), tasks)
        return self.space.expand(x.reshape(r * k, d)), tasks, tuple(self.space.learned_mask().tolist())

    def observe(self, m: Metrics, shape) -> Observation:
        obs = observation(m, shape)
        if self.onset_margin_n is None:
            return obs
        margin, onset = obs.aux["safety_margin"], obs.aux["onset_force_n"]
        # from ONSET_MARGIN_FLOOR, not 0: a safe episode keeps a margin > 0 (the safe set's rows)
        capped = jnp.minimum(margin, jnp.clip(onset / self.onset_margin_n, ONSET_MARGIN_FLOOR, 1.0))
        return dataclasses.replace(obs, aux={**obs.aux, "safety_margin": jnp.where(obs.failed, margin, capped)})

    def __call__(self, scene: Scene, x, tasks: Task) -> Observation:
        return evaluate_jointly(scene, (self,), (x,), tasks)[0]


@dataclasses.dataclass(frozen=True)
class Robust:
    """Robust scoring: each candidate is simulated on every friction of `frictions` (the run's task
    otherwise) and scored by its mean reward; it fails if any episode fails. Everything else is the
    wrapped objective's. Its safety margin is the least over the surfaces (the candidate fails if
    any surface fails)."""

    objective: GainObjective
    frictions: tuple[float, ...]

    def __getattr__(self, name):  # bounds, failure_value, spec, options, chunk_size, space
        if name.startswith("__") or name == "objective":
            raise AttributeError(name)
        return getattr(self.objective, name)

    def episodes(self, x, tasks: Task):
        gains, tasks, mask = self.objective.episodes(x, tasks)
        f = len(self.frictions)
        tasks = jax.tree_util.tree_map(lambda a: jnp.repeat(a, f), tasks)
        mu = jnp.tile(jnp.asarray(self.frictions, tasks.friction.dtype), gains.shape[0])
        return jnp.repeat(gains, f, axis=0), dataclasses.replace(tasks, friction=mu), mask

    def observe(self, m: Metrics, shape) -> Observation:
        per_surface = self.objective.observe(m, tuple(shape) + (len(self.frictions),))
        aux = {k: _FOLD_OVER_SURFACES.get(k, jnp.mean)(v, -1) for k, v in per_surface.aux.items()
               if k != "terms"}
        aux["terms"] = {k: jnp.mean(v, -1) for k, v in per_surface.aux["terms"].items()}
        return Observation(y=jnp.mean(per_surface.y, -1), failed=jnp.any(per_surface.failed, -1), aux=aux)

    def __call__(self, scene: Scene, x, tasks: Task) -> Observation:
        return evaluate_jointly(scene, (self,), (x,), tasks)[0]


def evaluate_jointly(scene: Scene, objectives, xs, tasks: Task) -> tuple[Observation, ...]:
    """The candidates of several objectives (one x (R, k_i, d_i) each, same runs and tasks) as ONE
    batch of episodes: an MJX batch costs about the same for 10 and 10^4 episodes. The objectives
    must share the episode spec, rollout options and chunk size. Pure; jit from outside."""
    first = objectives[0]
    if len({(o.spec, o.options, o.chunk_size) for o in objectives}) > 1:
        raise ValueError("objectives: a joint batch needs one episode spec, rollout options and chunk size")
    parts = [o.episodes(x, tasks) for o, x in zip(objectives, xs)]
    sizes = [g.shape[0] for g, _, _ in parts]
    gains = jnp.concatenate([g for g, _, _ in parts]).astype(scene.dtype)
    batch = jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *[t for _, t, _ in parts])
    masks = [jnp.asarray(m, scene.dtype) for _, _, m in parts]
    if len({m for _, _, m in parts}) > 1:  # several search spaces in one batch: one mask per episode
        masks = [jnp.concatenate([jnp.broadcast_to(m, (n, m.shape[0])) for m, n in zip(masks, sizes)])]
    m = batch_rollout(scene, gains, batch, first.spec, first.options, masks[0], first.chunk_size)
    ends = np.cumsum([0] + sizes)
    return tuple(o.observe(jax.tree_util.tree_map(lambda a, i=i: a[ends[i]:ends[i + 1]], m), x.shape[:2])
                 for i, (o, x) in enumerate(zip(objectives, xs)))
