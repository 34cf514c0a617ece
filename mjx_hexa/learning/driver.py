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

A replayed round costs its ask (the GP fits and acquisition searches), about half of a round on
the GPU. A `Checkpoint` (the states after a round, `state_leaves`) restores the rounds it covers
instead: no ask, no simulation, checked against the log (row counts, candidates, shapes).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import gp_jax
from gp_jax import bo, safe_search
from gp_jax import design as designm

from . import program_store
from .objective import Observation, evaluate_jointly
from .program_store import ProgramStore

F64 = jnp.float64
KINDS = ("bo", "random", "safe")
# True: the later rounds' program compiles in a thread beside round 0's compile and run. False:
# after the first round's program, before round 0, as before 2026-12-25 (the baseline of
# benchmarks/bench_warm_start.py's "serial" setting)
BACKGROUND_COMPILE = True
MARGIN_FIELD = "safety_margin"  # the Observation aux field the safe method's safety GP learns


@dataclasses.dataclass(frozen=True)
class Method:
    """One learning method: its BO settings and objective. kind "random": uniform random search
    with the same bookkeeping (and the same initial design). kind "safe": a GP on the reward and a
    GP on the episode's safety margin (aux "safety_margin"), proposals only where P(safe) >= 1 -
    delta (`gp_jax.safe_search`, settings `safe`, default SafeSearchConfig()), the safe set seeded
    by the first initial point; its state is a `safe_search.SafeState`. initial_points: learned
    values placed first in the initial design, e.g. the default gains. The GP is told the
    objective's failure score (config.failure_value is set from it: the reward defines it, once)."""

    name: str
    config: bo.BOConfig
    objective: Any
    kind: str = "bo"
    initial_points: tuple | None = None
    safe: safe_search.SafeSearchConfig | None = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"method {self.name}: kind must be one of {KINDS}, got {self.kind!r}")
        if self.kind == "safe" and self.safe is None:
            object.__setattr__(self, "safe", safe_search.SafeSearchConfig())
        if self.kind != "safe" and self.safe is not None:
            raise ValueError(f"method {self.name}: safe settings are for kind 'safe', not {self.kind!r}")
        if self.config.dims != self.objective.bounds.shape[1]:
            raise ValueError(f"method {self.name}: config.dims = {self.config.dims} but the objective's "
                             f"search space has {self.objective.bounds.shape[1]} dimensions")
        if self.kind == "safe":  # a per-dimension margin lengthscale of the wrong length, before any compile
            safe_search.check_lengthscale(self.safe, self.config.dims)
        object.__setattr__(self, "config", dataclasses.replace(
            self.config, failure_value=self.objective.failure_value))


@dataclasses.dataclass(frozen=True)
class Round:
    """What `on_round` receives after each round (one entry per method): index 0 for the initial
    designs, then 1..num_rounds; x (R, k, d) candidates and obs their Observation (R, k), numpy;
    first_row: the budget row of the round's first candidate (rows past config.budget are dropped);
    states: the BOStates after the round (None for a round restored from a `Checkpoint`, whose
    intermediate states were not kept); replayed: the observations came from `replay`."""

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
    """The outcome: final states (numpy), every method's observations over its budget (Observation
    with (R, budget) leaves; NaN aux where a replay carried none), the round count and timings."""

    states: tuple
    history: tuple
    rounds: int
    compile_s: float
    run_s: float
    # the round programs: "traced", "stored" (traced, then stored), "loaded"; "none" for a Run
    # rebuilt from stored rounds (no program ran)
    programs: str = "traced"
    # compile_s in parts: initial_states_s (their program), programs_s (tracing, or loading them
    # from the store), first_round_compile_s and later_rounds_compile_s (XLA, or the cache; 0 when
    # no later round ran), later_rounds_wait_s (how long round 1 waited for the later rounds'
    # program). With BACKGROUND_COMPILE that program compiles beside round 0, and compile_s holds
    # only the wait for it; serially, compile_s holds its compile and the wait is 0.
    compile_parts: dict = dataclasses.field(default_factory=dict)


class ReplayMismatch(ValueError):
    """A replayed round asked for other candidates than the logged ones, or a checkpoint's states
    hold other candidates than the log's rounds."""


@dataclasses.dataclass(frozen=True)
class Checkpoint:
    """The states after the first `rounds` rounds of a run, as `state_leaves` wrote them ({path:
    array}, one group of paths per method). `run` restores those rounds from it instead of
    replaying them through the round program."""

    rounds: int
    leaves: dict


def state_leaves(states) -> dict:
    """The states of a Round (one per method) as {"<method index><leaf path>": numpy array}, what
    `Checkpoint.leaves` holds. Keys must be raw uint32 PRNG keys (as `jax.random.PRNGKey` makes)."""
    flat = jax.tree_util.tree_flatten_with_path(tuple(states))[0]
    return {jax.tree_util.keystr(path): np.asarray(leaf) for path, leaf in flat}


# ----------------------------------------------------------------------------- one round (pure)
def _ask(methods, states):
    """Every method's next candidates, vmapped over runs: (xs, states with new keys and fits).
    Through `_ask_jit` (see `_traced_once`), so that `_compile`'s shape pass and the round program
    share one trace of the GP side."""
    return _traced_once(_ask_jit, _ask_batch, methods, states)


def _ask_batch(methods, states):
    return tuple(zip(*(_ask_one(m, s) for m, s in zip(methods, states))))


def _ask_one(m, s):
    if m.kind == "random":
        ks = jax.vmap(jax.random.split)(s.key)
        b = jnp.asarray(m.objective.bounds, F64)
        x = jax.vmap(lambda k: designm.uniform(k, m.config.q, b))(ks[:, 1])
        return x, dataclasses.replace(s, key=ks[:, 0])
    if m.kind == "safe":
        return jax.vmap(functools.partial(safe_search.next_safe_candidates, m.config, m.safe))(s)
    return jax.vmap(functools.partial(bo.next_candidates, m.config))(s)


def _simulate(methods, data, xs):
    """Observations of every method's candidates: one joint batch of episodes when the objectives
    are the simulator's (GainObjective, Robust), else each objective called on its own. Through
    `_simulate_jit` (inlined into the round programs) when the methods are hashable, so that JAX
    traces the simulator once per batch shape and methods, not once per use in `_compile`. The
    trace is reused for methods that compare equal, so an objective must hash and compare by value
    (the frozen dataclasses GainObjective and Robust do); one hashed by identity whose behaviour
    depends on mutable attributes would get a stale trace."""
    return _traced_once(_simulate_jit, _simulate_batch, methods, data, xs)


def _traced_once(jitted, plain, methods, *args):
    """`jitted` (a jit of `plain` with the methods static: a trace cache, inlined into the round
    programs) when the methods are hashable, else `plain`, traced at every use."""
    try:
        hash(methods)
    except TypeError:
        return plain(methods, *args)
    return jitted(methods, *args)


def _simulate_batch(methods, data, xs):
    scene, tasks = data
    objectives = tuple(m.objective for m in methods)
    if len(objectives) > 1 and all(hasattr(o, "episodes") for o in objectives):
        return evaluate_jointly(scene, objectives, xs, tasks)
    return tuple(o(scene, x, tasks) for o, x in zip(objectives, xs))


_simulate_jit = jax.jit(_simulate_batch, static_argnums=0)
_ask_jit = jax.jit(_ask_batch, static_argnums=0)


def _tell_round(methods, data, states, xs, logged, use_logged):
    """Simulate xs and tell them, or (replay) tell the logged candidates and observations."""
    logged_xs, logged_obs = logged
    obs = jax.lax.cond(use_logged, lambda: logged_obs, lambda: _simulate(methods, data, xs))
    told = tuple(jnp.where(use_logged, lx, x) for lx, x in zip(logged_xs, xs))
    states = tuple(_tell(m, s, x, o) for m, s, x, o in zip(methods, states, told, obs))
    return states, xs, obs


def _tell(m, s, x, o):
    if m.kind != "safe":
        return jax.vmap(functools.partial(bo.tell, m.config))(s, x, o.y, o.failed)
    if MARGIN_FIELD not in o.aux:
        raise ValueError(f"method {m.name}: kind 'safe' needs the objective's observations to carry "
                         f"aux[{MARGIN_FIELD!r}] (the simulator's objectives do)")
    return jax.vmap(functools.partial(safe_search.tell_safe, m.config, m.safe))(
        s, x, o.y, o.failed, o.aux[MARGIN_FIELD])


def _initial_states(methods, keys):
    """Every method's initial states, vmapped over runs: one jitted program (run op by op, the
    initial design's small ops cost seconds of dispatch and compiling at a learn's start). The
    settings that only seed the states' live values (`_live_settings`) are its arguments, not
    constants: a sweep over them compiles the program once."""
    return _traced_once(_init_jit, _init_batch, methods, keys, tuple(_live_settings(m) for m in methods))


def _live_settings(m) -> dict:
    """The method's settings that its states carry as data (the configs' DATA_DEFAULTS), as arrays."""
    values = {f: getattr(m.config, f) for f in bo.BOConfig.DATA_DEFAULTS}
    if m.kind == "safe":
        values.update({f: getattr(m.safe, f) for f in safe_search.SafeSearchConfig.DATA_DEFAULTS})
    return {k: jnp.asarray(v, F64) for k, v in values.items()}


def _init_batch(methods, keys, live):
    return tuple(jax.vmap(functools.partial(_init, m, live=v))(keys) for m, v in zip(methods, live))


_init_jit = jax.jit(_init_batch, static_argnums=0)


def _init(m, key, live):
    """The initial state of one run of method m (bo.init; safe_search.init_safe for kind 'safe'),
    with live: its `_live_settings`."""
    bounds = jnp.asarray(m.objective.bounds, F64)
    first = None if m.initial_points is None else jnp.asarray(m.initial_points, F64)
    if m.kind == "safe":
        return safe_search.init_safe(m.config, m.safe, bounds, key, first, **live)
    return bo.init(m.config, bounds, key, first, **live)


def _initial_round(methods, data, states, logged, use_logged):
    xs = tuple(s.X[:, : m.config.n_init] for m, s in zip(methods, states))
    return _tell_round(methods, data, states, xs, logged, use_logged)


def _bo_round(methods, data, states, logged, use_logged):
    xs, states = _ask(methods, states)
    return _tell_round(methods, data, states, xs, logged, use_logged)


# ----------------------------------------------------------------------------- the host loop
def run(methods: Sequence[Method], scene, tasks, keys, *,
        on_round: Callable[[Round], None] | None = None, replay: Sequence = (),
        check_replay: bool = True, checkpoint: Checkpoint | None = None, device=None,
        designs: Sequence | None = None, programs: ProgramStore | None = None) -> Run:
    """All methods on all runs in lock-step rounds (see the module docstring).

    Args:
      methods: the methods; they share q and the round count.
      scene: the simulation scene (data); tasks: Task with (R,) leaves, one per run; keys: (R, 2),
        shared by the methods, so that methods of one space and design start from the same points.
      on_round: called with a `Round` after every round, replayed ones included (progress, the
        durable log, interrupts: an exception raised there stops the run after that round).
      replay: the first rounds, from a log, in order: per round, one (x (R, k, d), obs) pair per
        method, obs an Observation-like with y, failed (R, k) and optional aux. k may fall short of
        q in the last round of the budget (the rows past the budget are dropped by tell anyway).
      check_replay: raise ReplayMismatch when a replayed round asks for other candidates than the
        logged ones (a log of another seed or program); False tells the log regardless (a log of
        another backend, whose arithmetic differs in the last bits).
      checkpoint: the states after the first checkpoint.rounds rounds of `replay`: those rounds are
        restored (their observations from `replay`, the states from here), the rest of `replay` is
        replayed as usual. Refused (ReplayMismatch) when its states do not hold the log's
        candidates, ValueError when its leaves do not fit the methods' states.
      device: the jax device every round runs on (the scene, tasks and states are put there);
        None: JAX's default. `sim.placement.Placement.device_for` picks the CPU for rounds of few
        episodes on an accelerator host, where the CPU's step has less latency.
      designs: per method, None or (R, k, d) learned values, k <= n_init: the first k points of
        each run's initial design (data, e.g. an `ascent` path from the default gains), in place of
        the method's own (its initial_points and drawn design); the rest of the design stays. A
        resume must pass the same designs (a replay checks round 0 against the log).
      programs: a `ProgramStore` (its folder): the two round programs are loaded from it when a
        process has stored them for these methods, shapes, code and platform, instead of being
        traced, and stored there after their trace otherwise (a warm start: `program_store`).
        None traces them, as do methods the store cannot key (`program_store.Unstorable`).
    """
    methods = tuple(methods)
    if len({(m.config.num_rounds, m.config.q) for m in methods}) != 1:
        raise ValueError("methods: a lock-step run needs one round count and q, got "
                         f"{[(m.name, m.config.num_rounds, m.config.q) for m in methods]}")
    n = methods[0].config.num_rounds
    if len(replay) > n + 1:
        raise ValueError(f"replay: {len(replay)} rounds given, the run has {n + 1}")
    with gp_jax.float64(), (contextlib.nullcontext() if device is None else jax.default_device(device)):
        t0 = time.perf_counter()
        if device is not None:
            scene, tasks, keys = jax.device_put((scene, tasks, jnp.asarray(keys)), device)
        data = (scene, tasks)
        states = jax.block_until_ready(_initial_states(methods, jnp.asarray(keys)))
        states = _with_designs(methods, states, designs, int(np.shape(keys)[0]))
        parts = dict(initial_states_s=time.perf_counter() - t0)
        compilers, templates, like, source = _prepare(methods, data, states, programs, device)
        parts["programs_s"] = time.perf_counter() - t0 - parts["initial_states_s"]
        restored = ()
        if checkpoint is not None:  # checked before the compile: a refused checkpoint costs no compile
            states, restored = _restore(methods, checkpoint, replay, templates, like)
        # The later rounds' program compiles (or loads from the cache) in a thread while the first
        # round's compiles and runs (BACKGROUND_COMPILE; XLA releases the GIL): the loop waits at
        # round 1 for what is left of it. Serial: after the first round's, before round 0. Not
        # compiled when no later round runs here (num_rounds 0, or every round restored).
        compile_later = functools.partial(_in_run_context, compilers[1], device)
        needed = 1 <= n and len(restored) <= n
        later = _Background(compile_later) if needed and BACKGROUND_COMPILE else None
        t1 = time.perf_counter()
        compiled = [compilers[0](), None]
        parts["first_round_compile_s"] = time.perf_counter() - t1
        parts["later_rounds_compile_s"] = parts["later_rounds_wait_s"] = 0.0
        if needed and later is None:
            t1 = time.perf_counter()
            compiled[1] = compile_later()
            parts["later_rounds_compile_s"] = time.perf_counter() - t1
        compile_s, t_run = time.perf_counter() - t0, time.perf_counter()
        history = []
        try:
            for i, (xs, obs, first) in enumerate(restored):
                history.append(obs)
                if on_round is not None:
                    on_round(Round(i, n, xs, obs, first, None, 0.0, True))
            for i in range(len(restored), n + 1):
                if i >= 1 and compiled[1] is None:
                    t1 = time.perf_counter()
                    compiled[1] = later.result()
                    parts["later_rounds_wait_s"] = time.perf_counter() - t1
                    parts["later_rounds_compile_s"] = later.seconds
                t1 = time.perf_counter()
                first = tuple(int(np.asarray(s.count)[0]) for s in states)
                replayed = i < len(replay)
                logged = (_logged(methods, replay[i], templates[min(i, 1)], first, i) if replayed else
                          jax.tree_util.tree_map(lambda t: jnp.zeros(t.shape, t.dtype), templates[min(i, 1)]))
                states, xs, obs = compiled[min(i, 1)](data, states, logged, replayed)
                xs, obs = jax.tree_util.tree_map(np.asarray, (xs, obs))
                if replayed:
                    if check_replay:
                        _check_replayed_x(methods, xs, replay[i], i)
                    xs = jax.tree_util.tree_map(np.asarray, logged[0])
                history.append(obs)
                if on_round is not None:
                    on_round(Round(i, n, xs, obs, first, states, time.perf_counter() - t1, replayed))
        except BaseException as err:
            # an error before round 1 (a refused replay, a hook's): XLA finishes first, so that an
            # interpreter exit does not tear the backend down under a running compile (Ctrl-C
            # leaves at once: mjx_hexa.app.interrupts exits the process without that teardown)
            if later is not None and not isinstance(err, KeyboardInterrupt):
                later.wait()
            raise
        waited = parts["later_rounds_wait_s"]
        compile_s, run_s = compile_s + waited, time.perf_counter() - t_run - waited
    hist = tuple(jax.tree_util.tree_map(lambda *a, b=m.config.budget: np.concatenate(a, 1)[:, :b],
                                        *[h[j] for h in history]) for j, m in enumerate(methods))
    return Run(jax.tree_util.tree_map(np.asarray, states), hist, n, compile_s, run_s, source, parts)


def _in_run_context(fn, device):
    """fn() under the contexts `run` sets (64-bit mode, the device), which JAX keeps per thread."""
    with jax.enable_x64(True), (contextlib.nullcontext() if device is None else jax.default_device(device)):
        return fn()


class _Background:
    """fn() run in a daemon thread from construction (a daemon: an interrupted run does not wait
    for a compile at exit); result() joins it and returns fn's value or raises its exception;
    seconds: how long fn took."""

    def __init__(self, fn):
        self._value, self._error, self.seconds = None, None, 0.0

        def work():
            t0 = time.perf_counter()
            try:
                self._value = fn()
            except BaseException as err:  # noqa: BLE001  (re-raised in result(), in the caller's thread)
                self._error = err
            self.seconds = time.perf_counter() - t0

        self._thread = threading.Thread(target=work, name="mjx-hexa-compile", daemon=True)
        self._thread.start()

    def wait(self):
        """Join the thread (fn's outcome stays for result())."""
        self._thread.join()

    def result(self):
        self.wait()
        if self._error is not None:
            raise self._error
        return self._value


def _with_designs(methods, states, designs, runs):
    """The states with each given design in the first rows of its initial design (`run`)."""
    if designs is None:
        return states
    if len(designs) != len(methods):
        raise ValueError(f"designs: {len(designs)} entries for {len(methods)} methods (None for a method's own design)")
    out = []
    for m, s, dz in zip(methods, states, designs):
        if dz is None:
            out.append(s)
            continue
        dz = jnp.asarray(dz, F64)
        if dz.ndim != 3 or dz.shape[0] != runs or dz.shape[2] != m.config.dims or not 1 <= dz.shape[1] <= m.config.n_init:
            raise ValueError(f"designs[{m.name}]: shape must be (runs {runs}, k in [1, n_init {m.config.n_init}], "
                             f"dims {m.config.dims}), got {tuple(dz.shape)}")
        lo, hi = (np.asarray(b, np.float64) for b in m.objective.bounds)
        inside = np.all((np.asarray(dz) >= lo) & (np.asarray(dz) <= hi))
        if not inside or not np.all(np.isfinite(np.asarray(dz))):
            raise ValueError(f"designs[{m.name}]: points must be finite and inside the method's bounds "
                             f"[{lo.tolist()}, {hi.tolist()}]")
        out.append(dataclasses.replace(s, X=s.X.at[:, : dz.shape[1]].set(dz)))
    return tuple(out)


def _prepare(methods, data, states, store, device):
    """(compile thunks of the two round programs, templates, like) as `_lower` gives them, through
    the program store where one is given and the methods can be keyed (`run`'s programs), and where
    the programs came from (`Run.programs`)."""
    found = None if store is None else _through_store(methods, data, states, store, _platform(device))
    if found is not None:
        return found
    lowered, templates, like = _lower(methods, data, states)
    return tuple(p.compile for p in lowered), templates, like, "traced"


def _through_store(methods, data, states, store, platform):
    """`_prepare`'s answer from the store (loaded, or exported and stored), or None: methods the
    store cannot key, or programs JAX cannot export, are traced as before."""
    try:
        key = store.key("rounds", methods, (data, states), platform)
    except program_store.Unstorable:
        return None
    entry, source = store.load(key), "loaded"
    compilers = None if entry is None else _from_entry(entry, data, states)
    if compilers is None:  # none stored, or one that does not deserialize: trace and store
        entry, source = _export(methods, data, states, platform), "stored"
        if entry is None:
            return None
        try:
            store.save(key, entry)
        except OSError as err:  # an unwritable folder costs the next process a trace, no more
            warnings.warn(f"program store: could not write to {store.folder} ({err}); the round "
                          "programs are traced in every process", stacklevel=4)
            source = "traced"
        compilers = _from_entry(entry, data, states)
    return None if compilers is None else (compilers, entry["templates"], entry["like"], source)


def _platform(device) -> str:
    """The platform the round programs run on: `device`'s, else the default device's."""
    if device is None:
        device = getattr(jax.config, "jax_default_device", None) or jax.devices()[0]
    if isinstance(device, str):
        device = jax.devices(device)[0]
    return "cpu" if device.platform == "cpu" else jax.export.default_export_platform()


def _export(methods, data, states, platform):
    """The two round programs traced once each and exported (flat leaves in, flat leaves out), with
    what `_lower` returns beside them; None (and a warning) when JAX cannot export them."""
    try:
        (first, out0), (later, out1), templates, states1 = _trace_rounds(
            methods, data, states, functools.partial(_export_flat, platform=platform))
        blobs = (first.serialize(), later.serialize())  # needs flatbuffers (a dependency)
    except Exception as err:  # noqa: BLE001  (e.g. a custom call JAX does not export: trace as before)
        warnings.warn(f"program store: the round programs could not be exported ({type(err).__name__}: "
                      f"{err}); they are traced in every process", stacklevel=4)
        return None
    return dict(programs=blobs, outputs=(out0, out1), templates=templates, like=states1)


def _export_flat(fn, args, platform):
    """jax.export of fn over args' leaves (the trees stay in this process: the exported program
    takes and returns flat lists), and fn's outputs as ShapeDtypeStructs."""
    tree = jax.tree_util.tree_structure(args)
    seen = []

    def flat(*leaves):
        out = fn(*jax.tree_util.tree_unflatten(tree, leaves))
        seen.append(jax.tree_util.tree_map(_as_shape, out))
        return jax.tree_util.tree_leaves(out)

    leaves = [_as_shape(leaf) for leaf in jax.tree_util.tree_leaves(args)]
    exported = jax.export.export(jax.jit(flat), platforms=(platform,))(*leaves)
    return exported, seen[0]


def _as_shape(x, sharding=None):
    """x's shape, dtype and weak type, on `sharding` (None: unplaced)."""
    shape, dtype = (x.shape, x.dtype) if hasattr(x, "dtype") else (np.shape(x), jnp.result_type(x))
    return jax.ShapeDtypeStruct(shape, dtype, weak_type=getattr(x, "weak_type", False), sharding=sharding)


def _from_entry(entry, data, states):
    """Compile thunks of a stored entry's two programs, each compiled for the devices of the
    arrays it is given and taking and returning the trees that the traced ones do; None when
    the entry does not deserialize (another JAX's format: a miss)."""
    try:
        exported = tuple(jax.export.deserialize(b) for b in entry["programs"])
    except Exception:  # noqa: BLE001
        return None
    told0, told1 = entry["templates"]
    flag = jax.ShapeDtypeStruct((), bool)
    args = ((data, states, told0, flag), (data, entry["like"], told1, flag))

    def compiler(program, out, a):
        def compile_():  # on the device of the arrays given (as jit places the traced programs)
            leaves = jax.tree_util.tree_leaves(a)
            home = next((x.sharding for x in leaves if isinstance(x, jax.Array)), None)
            shapes = [_as_shape(x, home) for x in leaves]
            return _FlatProgram(jax.jit(program.call).lower(*shapes).compile(), jax.tree_util.tree_structure(out))
        return compile_

    return tuple(compiler(p, o, a) for p, o, a in zip(exported, entry["outputs"], args))


@dataclasses.dataclass(frozen=True)
class _FlatProgram:
    """A compiled exported round program called with and returning trees."""

    compiled: Any
    out_tree: Any

    def __call__(self, *args):
        return jax.tree_util.tree_unflatten(self.out_tree, self.compiled(*jax.tree_util.tree_leaves(args)))


def _lower(methods, data, states):
    """The two round programs (initial designs; later rounds), lowered ahead of time (`run`
    compiles them once each), the shapes of what each is told (a replayed round's log is cast to
    them), and the shapes of the states a later round takes (a checkpoint's leaves must have them)."""
    (first, _), (later, _), templates, states1 = _trace_rounds(methods, data, states, _lower_one)
    return (first, later), templates, states1


def _lower_one(fn, args):
    lowered = jax.jit(fn).lower(*args)
    return lowered, jax.tree_util.tree_map(_as_shape, lowered.out_info)


def _trace_rounds(methods, data, states, trace):
    """The two round programs, each through trace(fn, args) -> (program, its outputs' shapes), and
    what each is told ((told0, told1): their candidates' and observations' shapes) and the states
    a later round takes (the first round's output, traced once, by the first trace)."""
    shape = lambda f, *a: jax.eval_shape(functools.partial(f, methods), *a)  # noqa: E731
    flag = jax.ShapeDtypeStruct((), bool)
    xs0 = jax.eval_shape(lambda s: tuple(s_.X[:, : m.config.n_init] for m, s_ in zip(methods, s)), states)
    told0 = (xs0, shape(_simulate, data, xs0))
    first = trace(functools.partial(_initial_round, methods), (data, states, told0, flag))
    states1 = first[1][0]
    xs1, _ = shape(_ask, states1)
    told1 = (xs1, shape(_simulate, data, xs1))
    later = trace(functools.partial(_bo_round, methods), (data, states1, told1, flag))
    return first, later, (told0, told1), states1


def _restore(methods, checkpoint, replay, templates, like):
    """(states, [(xs, obs, first_row) per restored round]) from a Checkpoint of the first
    checkpoint.rounds rounds of `replay`, checked against the log and `like` (the shapes and dtypes
    of the states a later round takes)."""
    k = checkpoint.rounds
    if not 1 <= k <= len(replay):
        raise ValueError(f"checkpoint: covers {k} rounds, the replay has {len(replay)}")
    flat, treedef = jax.tree_util.tree_flatten_with_path(like)
    leaves = []
    for path, t in flat:
        name = jax.tree_util.keystr(path)
        a = checkpoint.leaves.get(name)
        if a is None or np.shape(a) != t.shape or np.asarray(a).dtype != t.dtype:
            got = "missing" if a is None else f"{np.asarray(a).dtype}{list(np.shape(a))}"
            raise ValueError(f"checkpoint: leaf {name} is {got}, the methods' states need "
                             f"{t.dtype}{list(t.shape)} (a checkpoint of other methods or runs)")
        leaves.append(jnp.asarray(a))
    states = jax.tree_util.tree_unflatten(treedef, leaves)
    restored, first = [], tuple(0 for _ in methods)
    for i in range(k):
        xs, obs = jax.tree_util.tree_map(np.asarray, _logged(methods, replay[i], templates[min(i, 1)], first, i))
        restored.append((xs, obs, first))
        first = tuple(min(f + np.shape(o.y)[1], m.config.budget)
                      for m, f, (_, o) in zip(methods, first, replay[i]))
    for m, s, f in zip(methods, states, first):
        count = np.asarray(s.count)
        if np.any(count != f):
            raise ReplayMismatch(f"checkpoint: {m.name} holds {count.tolist()} rows per run, the log's "
                                 f"first {k} rounds {f}")
        logged = np.concatenate([np.asarray(replay[i][methods.index(m)][0], np.float64) for i in range(k)], 1)
        logged = logged[:, : m.config.budget]
        if not np.array_equal(np.asarray(s.X)[:, :f], logged):
            raise ReplayMismatch(f"checkpoint: {m.name}'s states hold other candidates than the log's "
                                 f"first {k} rounds (a checkpoint of another run)")
    return states, restored


def _logged(methods, entry, template, first, i):
    """A logged round as (xs, observations) of the template's shapes and dtypes: missing aux is NaN,
    and a last round cut by the budget is padded (tell drops those rows)."""
    if len(entry) != len(methods):
        raise ValueError(f"replay[{i}]: {len(entry)} entries for {len(methods)} methods")
    for m, (_, o), f in zip(methods, entry, first):
        k, q = np.shape(o.y)[1], template[0][methods.index(m)].shape[1]
        if k != q and not (k < q and f + k >= m.config.budget):
            raise ValueError(f"replay[{i}] {m.name}: {k} observations per run, the round has {q}")

    def fit(a, like):
        a = np.asarray(a, like.dtype)
        pad = [(0, 0), (0, like.shape[1] - a.shape[1])] + [(0, 0)] * (a.ndim - 2)
        return jnp.asarray(np.pad(a, pad))

    def fill(have, want, shape):
        """The logged aux `have` with the fields of `want` it lacks (an older log, or one that
        keeps only some) as NaN (0 for an integer field)."""
        if isinstance(want, dict):
            have = have if isinstance(have, dict) else {}
            return {k: fill(have.get(k), v, shape) for k, v in want.items()}
        if have is not None:
            return have
        return np.full(shape, np.nan if jnp.issubdtype(want.dtype, jnp.floating) else 0, want.dtype)

    obs = tuple(Observation(o.y, o.failed, fill(getattr(o, "aux", None), t.aux, np.shape(o.y)))
                for (_, o), t in zip(entry, template[1]))
    return jax.tree_util.tree_map(fit, (tuple(x for x, _ in entry), obs), template)


# A replayed candidate may differ from the logged one by rounding (another XLA fusion of the same
# arithmetic, e.g. the initial design jitted since 2026-12-25 where it ran op by op): the state is
# told the logged value either way, so the replay stays the log's run; another seed or program
# differs by far more.
REPLAY_RTOL = 1e-12


def same_candidates(a, b):
    """Elementwise: whether replayed candidates a are the logged b, up to rounding (REPLAY_RTOL)."""
    return np.isclose(a, b, rtol=REPLAY_RTOL, atol=REPLAY_RTOL)


def _check_replayed_x(methods, xs, entry, i):
    for m, x, (lx, _) in zip(methods, xs, entry):
        lx = np.asarray(lx, np.float64)
        bad = np.argwhere(np.any(~same_candidates(x[:, : lx.shape[1]], lx), axis=-1))
        if len(bad):
            r, j = bad[0]
            raise ReplayMismatch(f"round {i}, {m.name}, run {r}: logged candidate {lx[r, j].tolist()} "
                                 f"!= replayed {x[r, j].tolist()} (the log was written by another "
                                 "backend, seed or program version)")
