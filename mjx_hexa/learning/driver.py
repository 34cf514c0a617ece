"""The BO driver: a host loop over one jitted round (ask -> simulate one batch -> tell) for one or
many methods in lock-step, each over many runs, with an `on_round` hook and resume by replay.

Why lock-step: an MJX batch costs about the same for 10 and 10^4 episodes, so every round simulates
the candidates of every method and run as ONE batch (`objective.evaluate_jointly`). Methods are
static (a BOConfig and an objective each); runs (one task and PRNG key each) are vmapped. Round 0
simulates the initial designs; rounds 1..num_rounds ask, simulate and tell.

Resume is a replay through the same loop: for a round whose candidates and observations are given
(from a log), the same compiled round asks as usual, skips the simulation (a `lax.cond` on a flag)
and tells the logged candidates and observations; the driver checks that what it asked for equals
what was logged. One program serves both, so the replayed state is bit for bit the state of the
original run, and the rounds after it continue as an uninterrupted run would. (A log from another
backend asks for other last bits; `check_replay=False` then tells the log as it is.)
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import gp_jax
from gp_jax import bo
from gp_jax import design as designm

from .objective import Observation, evaluate_jointly

F64 = jnp.float64
KINDS = ("bo", "random")


@dataclasses.dataclass(frozen=True)
class Method:
    """One learning method: its BO settings and objective. kind "random": uniform random search
    with the same bookkeeping (and the same initial design). initial_points: learned values placed
    first in the initial design, e.g. the default gains."""

    name: str
    config: bo.BOConfig
    objective: Any
    kind: str = "bo"
    initial_points: tuple | None = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"method {self.name}: kind must be one of {KINDS}, got {self.kind!r}")
        if self.config.dims != self.objective.bounds.shape[1]:
            raise ValueError(f"method {self.name}: config.dims = {self.config.dims} but the objective's "
                             f"search space has {self.objective.bounds.shape[1]} dimensions")
        # The GP is told the objective's failure score: it is defined once, by the reward.
        if self.config.failure_value != self.objective.failure_value:
            object.__setattr__(self, "config", dataclasses.replace(
                self.config, failure_value=self.objective.failure_value))


@dataclasses.dataclass(frozen=True)
class Round:
    """What `on_round` receives after each round (numpy arrays, one entry per method).

    index: 0 for the initial designs, then 1..num_rounds. x: (R, k, d) candidates; obs: their
    Observation (R, k); first_row: index into the budget of the round's first candidate (rows at
    or past config.budget are dropped by tell); states: the BOStates after the round; replayed:
    True when the observations came from `replay`.
    """

    index: int
    num_rounds: int
    x: tuple
    obs: tuple
    first_row: tuple
    states: tuple
    seconds: float
    replayed: bool


@dataclasses.dataclass
class Run:
    """The outcome: final states, every method's observations over its budget (Observation with
    (R, budget) leaves; NaN aux where a replay carried none), and timings."""

    states: tuple
    history: tuple
    rounds: int
    compile_s: float
    run_s: float


def num_rounds(methods: Sequence[Method]) -> int:
    rounds = {m.config.num_rounds for m in methods}
    qs = {m.config.q for m in methods}
    if len(rounds) != 1 or len(qs) != 1:
        raise ValueError(f"methods: a lock-step run needs one round count and q, got rounds {rounds}, "
                         f"q {qs}")
    return rounds.pop()


# ----------------------------------------------------------------------------- one round (pure)
def _ask(methods, states):
    """Every method's next candidates, vmapped over runs: (xs, states with new keys and fits)."""
    xs, out = [], []
    for m, s in zip(methods, states):
        if m.kind == "random":
            ks = jax.vmap(jax.random.split)(s.key)
            b = jnp.asarray(m.objective.bounds, F64)
            x = jax.vmap(lambda k, b=b, q=m.config.q: designm.uniform(k, q, b))(ks[:, 1])
            s = dataclasses.replace(s, key=ks[:, 0])
        else:
            x, s = jax.vmap(functools.partial(bo.next_candidates, m.config))(s)
        xs.append(x)
        out.append(s)
    return tuple(xs), tuple(out)


def _tell(methods, states, xs, obs):
    return tuple(jax.vmap(functools.partial(bo.tell, m.config))(s, x, o.y, o.failed)
                 for m, s, x, o in zip(methods, states, xs, obs))


def _simulate(methods, data, xs):
    """Observations of every method's candidates: one joint batch of episodes when the objectives
    are the simulator's (GainObjective, Robust), else each objective called on its own."""
    scene, tasks = data
    objectives = tuple(m.objective for m in methods)
    if len(objectives) > 1 and all(hasattr(o, "episodes") for o in objectives):
        return evaluate_jointly(scene, objectives, xs, tasks)
    return tuple(o(scene, x, tasks) for o, x in zip(objectives, xs))


def _observe(methods, data, xs, logged, use_logged):
    """(candidates told, their observations): the asked ones, simulated; or (replay) the logged ones,
    not simulated. Returns the asked candidates too, for the replay check."""
    logged_xs, logged_obs = logged
    obs = jax.lax.cond(use_logged, lambda: logged_obs, lambda: _simulate(methods, data, xs))
    told = tuple(jnp.where(use_logged, lx, x) for lx, x in zip(logged_xs, xs))
    return told, obs


def _initial_round(methods, data, states, logged, use_logged):
    xs = tuple(s.X[:, : m.config.n_init] for m, s in zip(methods, states))
    told, obs = _observe(methods, data, xs, logged, use_logged)
    return _tell(methods, states, told, obs), xs, obs


def _bo_round(methods, data, states, logged, use_logged):
    xs, states = _ask(methods, states)
    told, obs = _observe(methods, data, xs, logged, use_logged)
    return _tell(methods, states, told, obs), xs, obs


def init_states(methods: Sequence[Method], keys) -> tuple:
    """BOState per method (leading axis: runs) with its initial design; keys (R, 2) are shared by the
    methods, so methods with the same space and design start from the same points (paired runs)."""
    out = []
    for m in methods:
        b = jnp.asarray(m.objective.bounds, F64)
        p = None if m.initial_points is None else jnp.asarray(m.initial_points, F64)
        out.append(jax.vmap(lambda k, m=m, b=b, p=p: bo.init(m.config, b, k, p))(keys))
    return tuple(out)


# ----------------------------------------------------------------------------- the host loop
def run(methods: Sequence[Method], scene, tasks, keys, *,
        on_round: Callable[[Round], None] | None = None, replay: Sequence = (),
        check_replay: bool = True) -> Run:
    """All methods on all runs in lock-step rounds (see the module docstring).

    Args:
      methods: the methods; they share q and the round count.
      scene: the simulation scene (data); tasks: Task with (R,) leaves, one per run; keys: (R, 2).
      on_round: called with a `Round` after every round, replayed ones included (progress, the
        durable log, interrupts: an exception raised there stops the run after that round).
      replay: the first rounds, from a log, in order: per round, one (x (R, k, d), obs) pair per
        method, obs an Observation-like with y, failed (R, k) and optional aux. k may fall short of
        q in the last round of the budget (the rows past the budget are dropped by tell anyway).
      check_replay: raise ReplayMismatch when a replayed round asks for other candidates than the
        logged ones (a log of another seed or program); False tells the log regardless (a log of
        another backend, whose arithmetic differs in the last bits).
    Returns:
      Run.
    """
    methods = tuple(methods)
    n = num_rounds(methods)
    if len(replay) > n + 1:
        raise ValueError(f"replay: {len(replay)} rounds given, the run has {n + 1}")
    with gp_jax.float64():
        keys = jnp.asarray(keys)
        data = (scene, tasks)
        states = init_states(methods, keys)
        t0 = time.perf_counter()
        compiled = _compile(methods, data, states, replay)
        compile_s = time.perf_counter() - t0
        history = [[] for _ in methods]
        t_run = time.perf_counter()
        for i in range(n + 1):
            t1 = time.perf_counter()
            first = tuple(int(np.asarray(s.count)[0]) for s in states)
            template = compiled["template"][0 if i == 0 else 1]
            fn = compiled["round0" if i == 0 else "round"]
            if i < len(replay):
                logged = _replay_entry(methods, states, replay[i], template, i)
                states, xs, obs = fn(data, states, logged, True)
                xs, obs = jax.tree_util.tree_map(np.asarray, (xs, obs))
                if check_replay:
                    _check_replayed_x(methods, xs, replay[i], i)
                xs = jax.tree_util.tree_map(np.asarray, logged[0])
            else:
                zeros = jax.tree_util.tree_map(lambda t: jnp.zeros(t.shape, t.dtype), template)
                states, xs, obs = fn(data, states, zeros, False)
                xs, obs = jax.tree_util.tree_map(np.asarray, (xs, obs))
            for h, o in zip(history, obs):
                h.append(o)
            if on_round is not None:
                on_round(Round(index=i, num_rounds=n, x=xs, obs=obs, first_row=first, states=states,
                               seconds=time.perf_counter() - t1, replayed=i < len(replay)))
        run_s = time.perf_counter() - t_run
        states = jax.tree_util.tree_map(np.asarray, states)
    hist = tuple(_stack_history(m, h) for m, h in zip(methods, history))
    return Run(states=states, history=hist, rounds=n, compile_s=compile_s, run_s=run_s)


def _compile(methods, data, states, replay):
    """The two round programs (initial designs; later rounds), compiled ahead of time, once each,
    and the shapes of what a round is told (the template a replayed round's log is cast to)."""
    xs0 = jax.eval_shape(lambda s: tuple(s_.X[:, : m.config.n_init] for m, s_ in zip(methods, s)),
                         states)
    obs0 = jax.eval_shape(functools.partial(_simulate, methods), data, xs0)
    flag = jax.ShapeDtypeStruct((), bool)
    round0 = jax.jit(functools.partial(_initial_round, methods)).lower(data, states, (xs0, obs0), flag)
    states1, _, _ = jax.eval_shape(functools.partial(_initial_round, methods), data, states,
                                   (xs0, obs0), flag)
    xs1, _ = jax.eval_shape(functools.partial(_ask, methods), states1)
    obs1 = jax.eval_shape(functools.partial(_simulate, methods), data, xs1)
    round1 = jax.jit(functools.partial(_bo_round, methods)).lower(data, states1, (xs1, obs1), flag)
    return dict(round0=round0.compile(), round=round1.compile(),
                template=((xs0, obs0), (xs1, obs1)))


def _replay_entry(methods, states, entry, template, i):
    """(xs, observations) of a logged round in the template's shapes and dtypes (padded past the
    budget: those rows are dropped by tell)."""
    if len(entry) != len(methods):
        raise ValueError(f"replay[{i}]: {len(entry)} entries for {len(methods)} methods")
    xs, out = [], []
    for m, s, (x, o), tx, t in zip(methods, states, entry, *template):
        k_full = t.y.shape[1]
        y = np.asarray(o.y, np.float64)
        k = y.shape[1]
        count = int(np.asarray(s.count)[0])
        if k != k_full and not (k < k_full and count + k >= m.config.budget):
            raise ValueError(f"replay[{i}] {m.name}: {k} observations per run, the round has {k_full}")

        def fit(a, like):
            a = np.asarray(a, like.dtype)
            if a.shape[1] < k_full:  # past the budget: dropped by tell
                a = np.concatenate([a, np.zeros((a.shape[0], k_full - a.shape[1]), a.dtype)], 1)
            return jnp.asarray(a)

        aux = getattr(o, "aux", None)
        aux_t = jax.tree_util.tree_map(
            lambda leaf: np.full((y.shape[0], k), np.nan if jnp.issubdtype(leaf.dtype, jnp.floating)
                                 else 0, leaf.dtype), t.aux) if aux is None else aux
        obs = Observation(y=fit(y, t.y), failed=fit(o.failed, t.failed),
                          aux=jax.tree_util.tree_map(fit, aux_t, t.aux))
        x = np.asarray(x, np.float64)
        if x.shape[1] < k_full:
            lo = np.broadcast_to(m.objective.bounds[0], (x.shape[0], k_full - x.shape[1], x.shape[2]))
            x = np.concatenate([x, lo], axis=1)
        xs.append(jnp.asarray(x, tx.dtype))
        out.append(obs)
    return tuple(xs), tuple(out)


def _check_replayed_x(methods, xs, entry, i):
    for m, x, (lx, _) in zip(methods, xs, entry):
        lx = np.asarray(lx, np.float64)
        k = lx.shape[1]
        if not np.array_equal(x[:, :k], lx):
            r, j = np.argwhere(np.any(x[:, :k] != lx, axis=-1))[0]
            raise ReplayMismatch(f"round {i}, {m.name}, run {r}: logged candidate {lx[r, j].tolist()} "
                                 f"!= replayed {x[r, j].tolist()} (the log was written by another "
                                 "backend, seed or program version)")


class ReplayMismatch(ValueError):
    """A replayed round asked for other candidates than the logged ones."""


def _stack_history(m, rounds):
    """Per-round observations (R, k_i) -> (R, budget) (rows past the budget dropped)."""
    b = m.config.budget
    return jax.tree_util.tree_map(lambda *a: np.concatenate(a, axis=1)[:, :b], *rounds)
