"""CMA-ES baseline: an evolution strategy on the same objective, runs and budget as the BO driver.

The strategy is pycma (`cma`, N. Hansen's reference implementation of CMA-ES, the de-facto standard
Python package for it): its ask/tell state lives on the host, one `CMAEvolutionStrategy` per run,
and every round simulates the populations of all runs as ONE jitted batch through the objective,
as the driver does for BO. The search runs in the unit box of the objective's bounds, started at
`x0` (e.g. the default gains' learned values) with step size `sigma0` (a fraction of the box).

Each run draws its normal samples from its own numpy Generator seeded from its key (pycma's own
`seed` option would reseed numpy's global state), so a run is reproducible and independent of the
others. Resume is a replay, as in the driver: a logged round is asked for again, checked against the
log and told the logged observations without simulating.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence

import jax
import numpy as np

import gp_jax

from .driver import ReplayMismatch
from .objective import Observation


@dataclasses.dataclass(frozen=True)
class CMAESConfig:
    """popsize: episodes per run and round (CMA-ES's lambda, >= 2); num_rounds: generations;
    sigma0: initial step size as a fraction of each bound's width, in (0, 1]."""

    popsize: int = 8
    num_rounds: int = 6
    sigma0: float = 0.25

    def __post_init__(self):
        if not (isinstance(self.popsize, int) and self.popsize >= 2):
            raise ValueError(f"popsize must be an integer >= 2, got {self.popsize!r}")
        if not (isinstance(self.num_rounds, int) and self.num_rounds >= 1):
            raise ValueError(f"num_rounds must be an integer >= 1, got {self.num_rounds!r}")
        if not (isinstance(self.sigma0, (int, float)) and 0.0 < self.sigma0 <= 1.0):
            raise ValueError(f"sigma0 must be in (0, 1], got {self.sigma0!r}")

    @property
    def budget(self) -> int:
        return self.popsize * self.num_rounds


@dataclasses.dataclass(frozen=True)
class ESRound:
    """What `on_round` receives: index 1..num_rounds, x (R, popsize, d) and obs (numpy); seconds:
    the round's wall time without the compile of the first simulated round."""

    index: int
    num_rounds: int
    x: np.ndarray
    obs: Observation
    seconds: float
    replayed: bool


@dataclasses.dataclass
class ESRun:
    """x (R, budget, d) every evaluated candidate, history its Observation (R, budget) leaves,
    best_x (R, d) / best_y (R,) the best unfailed candidate of each run (x0 where none)."""

    x: np.ndarray
    history: Observation
    best_x: np.ndarray
    best_y: np.ndarray
    compile_s: float
    run_s: float


def _strategy(cma, x0_unit, sigma0, popsize, key):
    rng = np.random.default_rng([int(v) for v in np.asarray(key, np.uint32).ravel()])
    opts = dict(popsize=popsize, bounds=[0.0, 1.0], seed=math.nan, verbose=-9,
                randn=lambda *shape: rng.standard_normal(shape))
    return cma.CMAEvolutionStrategy(list(x0_unit), sigma0, opts)


def run(config: CMAESConfig, objective, scene, tasks, keys, x0, *,
        on_round: Callable[[ESRound], None] | None = None, replay: Sequence = ()) -> ESRun:
    """CMA-ES on R runs in lock-step rounds.

    Args:
      config: the strategy's settings; objective: as the driver takes it (bounds (2, d),
        failure_value, `__call__(scene, x (R, k, d), tasks) -> Observation`, jittable).
      scene, tasks: data (tasks with (R,) leaves); keys: (R, 2) uint32, one per run.
      x0: (d,) or (R, d) learned values of the start points, inside the bounds.
      on_round: called after each round (progress, a durable log; an exception stops the run).
      replay: the first rounds from a log, per round (x (R, popsize, d), obs with y, failed).
    """
    import cma  # the baseline's only use of pycma: not a dependency of the BO side

    lower, upper = (np.asarray(b, np.float64) for b in objective.bounds)
    keys = np.asarray(keys)
    r, d = keys.shape[0], lower.shape[0]
    x0 = np.broadcast_to(np.asarray(x0, np.float64), (r, d))
    if np.any(x0 < lower) or np.any(x0 > upper):
        raise ValueError(f"x0: start points must lie inside the bounds [{lower.tolist()}, {upper.tolist()}]")
    if len(replay) > config.num_rounds:
        raise ValueError(f"replay: {len(replay)} rounds given, the run has {config.num_rounds}")
    width = upper - lower
    strategies = [_strategy(cma, (x0[i] - lower) / width, config.sigma0, config.popsize, keys[i])
                  for i in range(r)]
    evaluate, program = jax.jit(lambda scene, x, tasks: objective(scene, x, tasks)), None
    xs, obs_all, compile_s = [], [], 0.0
    t_run = time.perf_counter()
    with gp_jax.float64():  # observations in float64, as the driver tells them
        for i in range(config.num_rounds):
            t1, compiled_s = time.perf_counter(), 0.0
            unit = np.stack([np.asarray(es.ask(), np.float64) for es in strategies])  # (R, popsize, d)
            x = lower + unit * width
            replayed = i < len(replay)
            if replayed:
                logged_x, logged = replay[i]
                if not np.array_equal(np.asarray(logged_x), x):
                    raise ReplayMismatch(f"round {i + 1}: CMA-ES asked for other candidates than the logged ones "
                                         "(a log of another seed or configuration)")
                obs = Observation(y=np.asarray(logged.y, np.float64), failed=np.asarray(logged.failed, bool),
                                  aux=dict(getattr(logged, "aux", None) or {}))
            else:
                if program is None:  # the first simulated round compiles the batch's program
                    t0 = time.perf_counter()
                    program = evaluate.lower(scene, x, tasks).compile()
                    compile_s = compiled_s = time.perf_counter() - t0
                obs = jax.tree_util.tree_map(np.asarray, program(scene, x, tasks))
            y = np.where(np.asarray(obs.failed), objective.failure_value, np.asarray(obs.y, np.float64))
            for es, u, yi in zip(strategies, unit, y):
                es.tell(list(u), list(-yi))  # CMA-ES minimises
            xs.append(x)
            obs_all.append(obs)
            if on_round is not None:
                seconds = time.perf_counter() - t1 - compiled_s  # the compile is not the round's
                on_round(ESRound(i + 1, config.num_rounds, x, obs, seconds, replayed))
    run_s = time.perf_counter() - t_run - compile_s
    x_all = np.concatenate(xs, 1)
    hist = _concatenate(obs_all)
    y_all = np.where(hist.failed, -np.inf, hist.y)
    best = np.argmax(y_all, 1)
    none = ~np.isfinite(y_all[np.arange(r), best])
    best_x = np.where(none[:, None], x0, x_all[np.arange(r), best])
    best_y = np.where(none, objective.failure_value, y_all[np.arange(r), best])
    return ESRun(x_all, hist, best_x, best_y, compile_s, run_s)


def _concatenate(observations):
    """Observations of the rounds -> one with (R, budget) leaves; NaN aux for replayed rounds whose
    log carried none (the aux of a simulated round sets the fields)."""
    template = next((o.aux for o in observations if o.aux), {})
    filled = [o if o.aux or not template else dataclasses.replace(
        o, aux=jax.tree_util.tree_map(lambda a, o=o: np.full(o.y.shape, np.nan), template))
        for o in observations]
    return jax.tree_util.tree_map(lambda *a: np.concatenate(a, 1), *filled)
