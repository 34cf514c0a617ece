"""Lock-step BO of many methods and runs on the simulator: every round, the candidates of every
method and run are simulated as ONE MJX batch, then each method's GP state is told its results.

Why lock-step: an MJX step costs about the same at B = 1 and B = 10^4, so a round costs one
episode's wall time whatever it holds. All methods of a phase share the round count; methods are
static (their BOConfig), runs (task x seed) are vmapped.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

import gp_jax.bo as bo
from gp_jax import design
from mjx_hexa.sim import rewards
from mjx_hexa.sim.gains import DEFAULT_GAINS, SearchSpace
from mjx_hexa.sim.rollout import RolloutOptions, batch_rollout
from mjx_hexa.sim.scene import Scene
from mjx_hexa.sim.task import EpisodeSpec, Task

F64 = jnp.float64


@dataclasses.dataclass(frozen=True)
class Method:
    """One learning method of a phase.

    kind: "bo" (config used) or "random" (uniform random search with the same bookkeeping).
    robust: each candidate is scored by its mean reward over `robust_frictions` (same shape).
    """

    name: str
    space: SearchSpace
    config: bo.BOConfig
    kind: str = "bo"
    robust: bool = False


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Aux:
    """Per-observation simulator figures kept beside the BO history: (R, budget) each."""

    tracking_error_m: jax.Array
    failure_reason: jax.Array
    peak_force_n: jax.Array


def _bounds(space: SearchSpace):
    lo, hi = space.lower_upper()
    return jnp.asarray(np.stack([lo, hi]), F64)


def expand_episodes(method: Method, x, run_tasks: Task, robust_frictions):
    """Candidates x (R, k, d) -> gains (E, 12), tasks (E,), mean learned value (E,), E = R k F."""
    r, k, d = x.shape
    gains = method.space.expand(x.reshape(r * k, d))
    tasks = jax.tree_util.tree_map(lambda a: jnp.repeat(a, k), run_tasks)
    learned = jnp.mean(x.reshape(r * k, d), axis=-1)
    if method.robust:
        f = robust_frictions.shape[0]
        gains = jnp.repeat(gains, f, axis=0)
        learned = jnp.repeat(learned, f, axis=0)
        tasks = jax.tree_util.tree_map(lambda a: jnp.repeat(a, f), tasks)
        tasks = dataclasses.replace(tasks, friction=jnp.tile(robust_frictions, r * k).astype(
            tasks.friction.dtype))
    return gains, tasks, learned


def score(metrics, learned_mean, weights: rewards.RewardWeights):
    """Reward with the gains term over the learned values only (SPEC §4); failures keep -100."""
    gains_term = -weights.gains * learned_mean
    base = metrics.terms["position"] + metrics.terms["rotation"]
    r = (base + gains_term.astype(base.dtype))
    return jnp.where(metrics.failed, weights.failure_reward, r)


def simulate(scene: Scene, spec: EpisodeSpec, options: RolloutOptions, methods, xs, run_tasks,
             robust_frictions, chunk_size):
    """Simulate every method's candidates as one batch. xs: list of (R, k, d) per method.

    Returns per method: (reward (R, k), failed (R, k), Aux-like dict of (R, k)).
    """
    parts = [expand_episodes(m, x, run_tasks, robust_frictions) for m, x in zip(methods, xs)]
    gains = jnp.concatenate([p[0] for p in parts]).astype(scene.dtype)
    tasks = jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *[p[1] for p in parts])
    learned = jnp.concatenate([p[2] for p in parts])
    zero_mask = jnp.zeros(12, scene.dtype)  # gains term added per method below
    met = batch_rollout(scene, gains, tasks, spec, options, zero_mask, chunk_size)
    reward = score(met, learned, options.weights).astype(F64)
    out, start = [], 0
    for m, x in zip(methods, xs):
        r, k, _ = x.shape
        f = robust_frictions.shape[0] if m.robust else 1
        n = r * k * f
        sl = slice(start, start + n)
        start += n

        def take(a, reduce):
            a = a[sl].reshape(r, k, f)
            return reduce(a, axis=-1)

        fails = take(met.failed, jnp.any)
        out.append((take(reward, jnp.mean), fails,
                    dict(tracking_error_m=take(met.tracking_error_m.astype(F64), jnp.mean),
                         failure_reason=take(met.failure_reason, jnp.max),
                         peak_force_n=take(met.peak_contact_force_n.astype(F64), jnp.max))))
    return out


def _put_aux(aux: Aux, count, info, k):
    idx = count[:, None] + jnp.arange(k)[None, :]
    rows = jnp.arange(idx.shape[0])[:, None]

    def put(buf, v):
        return buf.at[rows, idx].set(v.astype(buf.dtype), mode="drop")

    return Aux(tracking_error_m=put(aux.tracking_error_m, info["tracking_error_m"]),
               failure_reason=put(aux.failure_reason, info["failure_reason"]),
               peak_force_n=put(aux.peak_force_n, info["peak_force_n"]))


def _check_phase(methods):
    rounds = {m.config.num_rounds for m in methods}
    qs = {m.config.q for m in methods}
    if len(rounds) != 1 or len(qs) != 1:
        raise ValueError(f"methods: a lock-step phase needs one round count and q, got {rounds}, {qs}")
    return rounds.pop(), qs.pop()


def _tell_all(scene, spec, options, methods, run_tasks, robust_frictions, chunk_size, states, auxs, xs):
    results = simulate(scene, spec, options, methods, xs, run_tasks, robust_frictions, chunk_size)
    new_states, new_auxs = [], []
    for m, s, a, x, (y, f, info) in zip(methods, states, auxs, xs, results):
        a = _put_aux(a, s.count, info, x.shape[1])
        s = jax.vmap(lambda s_, x_, y_, f_, m=m: bo.tell(m.config, s_, x_, y_, f_))(s, x, y, f)
        new_states.append(s)
        new_auxs.append(a)
    return tuple(new_states), tuple(new_auxs)


def lockstep_init(scene: Scene, spec: EpisodeSpec, options: RolloutOptions, methods: tuple[Method, ...],
                  run_tasks: Task, keys, robust_frictions, chunk_size=None, first_point_default=True):
    """Initial designs of all methods and runs, simulated as one batch. Pure; jit from outside.

    run_tasks: Task with (R,) leaves; keys: (R, 2) PRNG keys shared by the methods, so that methods
    with the same space and design start from the same initial points (paired comparisons).
    Returns (states, auxs): tuples with one BOState / Aux (leading axis R) per method.
    """
    _check_phase(methods)
    nrun = keys.shape[0]
    states, auxs = [], []
    for m in methods:
        b = _bounds(m.space)
        init_pts = jnp.asarray(m.space.project(DEFAULT_GAINS)[None], F64) if first_point_default else None
        states.append(jax.vmap(lambda k, b=b, m=m, p=init_pts: bo.init(m.config, b, k, p))(keys))
        budget = m.config.budget
        auxs.append(Aux(jnp.zeros((nrun, budget), F64), jnp.zeros((nrun, budget), jnp.int32),
                        jnp.zeros((nrun, budget), F64)))
    x0 = [s.X[:, : m.config.n_init] for m, s in zip(methods, states)]
    return _tell_all(scene, spec, options, methods, run_tasks, robust_frictions, chunk_size,
                     tuple(states), tuple(auxs), x0)


def lockstep_round(scene: Scene, spec: EpisodeSpec, options: RolloutOptions, methods: tuple[Method, ...],
                   run_tasks: Task, robust_frictions, states, auxs, chunk_size=None):
    """One round: every method asks (vmapped over runs), one MJX batch, every method is told."""
    _, q = _check_phase(methods)
    xs, new_states = [], []
    for m, s in zip(methods, states):
        ks = jax.vmap(jax.random.split)(s.key)  # (R, 2, 2)
        s = dataclasses.replace(s, key=ks[:, 0])
        if m.kind == "random":
            b = _bounds(m.space)
            x = jax.vmap(lambda k, b=b: design.uniform(k, q, b))(ks[:, 1])
        else:
            x, s = jax.vmap(lambda s_, k_, m=m: bo.propose(m.config, s_, k_))(s, ks[:, 1])
        xs.append(x)
        new_states.append(s)
    return _tell_all(scene, spec, options, methods, run_tasks, robust_frictions, chunk_size,
                     tuple(new_states), auxs, xs)


def run_lockstep(scene: Scene, spec: EpisodeSpec, options: RolloutOptions, methods: tuple[Method, ...],
                 run_tasks: Task, keys, robust_frictions, chunk_size=None, first_point_default=True,
                 on_round=None):
    """All methods on all runs, in lock-step rounds: a host loop over two jitted programs (the initial
    design and one round; each compiled once), so long phases report progress per round.

    on_round(i, num_rounds, seconds) is called after each round. Returns (results, compile_s, run_s)
    with results a tuple of (BOState, Aux) per method.
    """
    import time

    num_rounds, _ = _check_phase(methods)
    init_fn = jax.jit(lambda t, k: lockstep_init(scene, spec, options, methods, t, k, robust_frictions,
                                                  chunk_size, first_point_default))
    round_fn = jax.jit(lambda t, s, a: lockstep_round(scene, spec, options, methods, t, robust_frictions,
                                                       s, a, chunk_size))
    t0 = time.perf_counter()
    init_c = init_fn.lower(run_tasks, keys).compile()
    states, auxs = jax.eval_shape(lambda t, k: lockstep_init(scene, spec, options, methods, t, k,
                                                             robust_frictions, chunk_size,
                                                             first_point_default), run_tasks, keys)
    round_c = round_fn.lower(run_tasks, states, auxs).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    states, auxs = init_c(run_tasks, keys)
    for i in range(num_rounds):
        t1 = time.perf_counter()
        states, auxs = jax.block_until_ready(round_c(run_tasks, states, auxs))
        if on_round is not None:
            on_round(i + 1, num_rounds, time.perf_counter() - t1)
    run_s = time.perf_counter() - t0
    return tuple(zip(states, auxs)), compile_s, run_s
