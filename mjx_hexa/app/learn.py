"""`mjx-hexa learn`: one BO learning run on one task from a resolved config, with a durable log.

The run is the learning driver with one method and one run; its `on_round` hook appends every
round's evaluations to out/log.jsonl (fsynced) before the next round starts. Resume replays the
logged rounds through the same driver (`learning.driver`: ask is re-run and checked against the
logged candidates, the logged observations are told) and continues; so a resumed run's history
equals an uninterrupted one with the same seed on the same backend.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import gp_jax
from gp_jax import bo, safe_search

from ..learning import ascent, driver, runlock, runlog
from ..learning.objective import AUX_FIELDS, GainObjective, Observation
from ..learning.runlog import atomic_write, device_info
from ..sim.failure import FAILURE_NAMES
from ..sim.gains import DEFAULT_GAINS, EXPERT_GAINS, SearchSpace, search_space
from ..sim.model import HexaParams
from ..sim.placement import Placement
from ..sim.rollout import RolloutOptions
from ..sim.scene import make_scene, rebuilt_in
from ..sim.task import SHAPES, EpisodeSpec, Task, broadcast_task, make_task
from ..sim.trajectories import TRACE_TOLERANCE, spec_for
from . import compile_cache, interrupts, outdir, progress
from . import config as cfgm

LOG_NAME = "log.jsonl"
# The episode figures an evaluation record holds (its "failure_reason" is logged by name).
METRIC_KEYS = tuple(k for k in AUX_FIELDS if k != "failure_reason")


# --------------------------------------------------------------------------- config -> objects
def build_task(cfg: dict) -> Task:
    """The validated Task of the config's [task] section."""
    t = cfg["task"]
    extra = {k: t[k] for k in ("radius_m", "speed_mps", "depth_m", "center_y_m", "center_z_m")
             if t[k] is not None}
    return make_task(t["shape"], t["surface"], preset=t["preset"], **extra)


def build_spec(cfg: dict, task: Task, record_every: int = 0) -> EpisodeSpec:
    """EpisodeSpec of [episode]: `spec_for(task, phases)` with the set keys as overrides."""
    e = cfg["episode"]
    over = {k: v for k, v in e.items() if k not in ("phases", "trace_s") and v is not None}
    try:
        phases = e["phases"] if e["phases"] is not None else cfg["task"]["preset"]
        spec = spec_for(task, phases=phases, record_every=record_every, **over)
    except ValueError as err:
        raise cfgm.ConfigError(f"episode: {err}") from None
    if e["trace_s"] is not None:
        need = spec.trace_s  # spec_for's window: the task's path
        if float(e["trace_s"]) < need * (1 - TRACE_TOLERANCE):
            raise cfgm.ConfigError(
                f"episode.trace_s: {e['trace_s']} s is shorter than the task's path ({need:.6g} s); "
                f"the trace window must cover the whole path: leave it unset (default: the path's "
                f"length) or set it >= {need:.6g}")
        spec = dataclasses.replace(spec, trace_s=float(e["trace_s"]))
    return spec


def base_gains(cfg: dict) -> np.ndarray:
    """The 12 gains of [gains] (values, else base: "default", "expert" or 12 numbers), a new array."""
    g = cfg["gains"]
    named = dict(default=DEFAULT_GAINS, expert=EXPERT_GAINS)
    base = named[g["base"]] if isinstance(g["base"], str) else g["base"]
    return np.array(base if g["values"] is None else g["values"], np.float64)


def build_space(cfg: dict) -> SearchSpace:
    """The learned gains of learn.space, with [gains] as the fixed values and learn.bounds."""
    space = search_space(cfg["learn"]["space"])
    bounds = space.bounds if cfg["learn"]["bounds"] is None else tuple(cfg["learn"]["bounds"])
    return dataclasses.replace(space, base=tuple(float(x) for x in base_gains(cfg)), bounds=bounds)


def build_bo_config(cfg: dict, dims: int) -> bo.BOConfig:
    """gp_jax BOConfig of [learn] (validated already by `config.validate`)."""
    return bo.BOConfig(dims=dims, **{k: cfg["learn"][k] for k in cfgm.BO_KEYS})


def build_method(cfg: dict, config: bo.BOConfig, objective, initial_points) -> driver.Method:
    """The run's learner: plain BO, or the safe method when safe.enabled ([safe]'s SafeSearchConfig)."""
    if not cfg["safe"]["enabled"]:
        return driver.Method("learn", config, objective, initial_points=initial_points)
    safe = safe_search.SafeSearchConfig(**{k: v for k, v in cfg["safe"].items() if k in cfgm.SAFE_KEYS})
    return driver.Method("learn", config, objective, kind="safe", initial_points=initial_points, safe=safe)


def _gradient_start(cfg: dict, method: driver.Method, scene, tasks, keys, echo, logged=()):
    """The driver's designs for [safe] gradient_start = k > 0: the exact ascent path of k episodes
    from the default gains (`learning.ascent.start_design`, on a float64 twin of the scene); on a
    resume whose log holds them, the logged first k points (the log's config is this one's); else
    None."""
    k = cfg["safe"]["gradient_start"]
    if method.kind != "safe" or k == 0:
        return None
    first = [r for r in logged if r["round"] == 0][:k]
    if len(first) == k:
        return (np.asarray([r["x"] for r in first], np.float64)[None],)
    echo(f"gradient start: {k} exact ascent episodes from the default gains (float64)")
    with gp_jax.float64():
        return (ascent.start_design(method.objective, rebuilt_in(scene, jnp.float64), method.initial_points[0],
                                    tasks, keys, steps=k, lr=cfg["safe"]["gradient_lr"]),)


def build_objective(cfg: dict, space: SearchSpace, spec: EpisodeSpec) -> GainObjective:
    return GainObjective(space, spec, RolloutOptions(physics=cfg["evaluate"]["physics"]),
                         chunk_size=cfg["evaluate"]["chunk_size"])


def airframe_record(scene=None, options: RolloutOptions = RolloutOptions()) -> dict:
    """JSON-ready physical description of a run's robot: the simulated airframe (`HexaParams`) and
    what the controller assumed (mass, inertia, gain parameterisation); the gains export reads it."""
    params = HexaParams() if scene is None else scene.params
    mass = params.total_mass_kg if scene is None else scene.controller_mass_kg
    inertia = params.airframe_inertia_kgm2 if scene is None else scene.controller_inertia_kgm2
    return dict(airframe=dict(dataclasses.asdict(params), total_mass_kg=params.total_mass_kg),
                controller=dict(mass_kg=float(mass), inertia_kgm2=[float(v) for v in inertia],
                                parameterisation=options.parameterisation))


def task_record(cfg: dict, task: Task) -> dict:
    values = {f.name: float(np.asarray(getattr(task, f.name))) for f in dataclasses.fields(Task)
              if f.name != "shape_id"}
    return dict(values, shape=SHAPES[int(np.asarray(task.shape_id))], surface=cfg["task"]["surface"])


def _finite_or_none(v):
    v = float(v)
    return v if math.isfinite(v) else None


def observation_records(obs: Observation, n: int) -> list[dict]:
    """Per-candidate JSON-ready dicts from an Observation of one run ((k,) leaves, k >= n); non-finite
    or missing metrics become None, and a non-finite reward is logged as a failure."""
    out = []
    for i in range(n):
        reward = float(obs.y[i])
        code = int(obs.aux["failure_reason"][i])
        finite = math.isfinite(reward)  # never hand a NaN to the GP: flag it as a failure
        failed = bool(obs.failed[i]) or not finite
        reason = FAILURE_NAMES.get(code, f"code{code}") if finite else "nonfinite_reward"
        # an objective of the user's may leave out metrics (e.g. the safety margins): None then
        metrics = {k: _finite_or_none(obs.aux[k][i]) if k in obs.aux else None for k in METRIC_KEYS}
        metrics["terms"] = {k: _finite_or_none(v[i]) for k, v in obs.aux["terms"].items()}
        out.append(dict(reward=_finite_or_none(reward), failed=failed, failure_reason=reason,
                        metrics=metrics))
    return out


# --------------------------------------------------------------------------- the run
@dataclasses.dataclass
class LearnResult:
    """Outcome of `learn`: the final BO state, the log records, and a JSON-ready summary."""

    state: bo.BOState
    records: list
    summary: dict


def _replay(logged: list[dict], config: bo.BOConfig) -> list:
    """The complete rounds of a log as driver replay entries ((x, Observation) of one method)."""
    rounds, count = [], 0
    for r in itertools.count():
        recs = [e for e in logged if e["round"] == r]
        want = config.n_init if r == 0 else min(config.q, config.budget - count)
        if want <= 0 or len(recs) < want:
            return rounds
        x = np.asarray([[e["x"] for e in recs]], np.float64)
        y = np.asarray([[np.nan if e["reward"] is None else e["reward"] for e in recs]])
        failed = np.asarray([[e["failed"] for e in recs]])
        margin = [e["metrics"].get("safety_margin") for e in recs]  # the safe method's GP learns it
        aux = {"safety_margin": np.asarray([[np.nan if v is None else v for v in margin]])}
        rounds.append(((x, Observation(y=y, failed=failed, aux=aux)),))
        count += len(recs)


def _open_log(cfg, header, log_path, out_dir, resume, repair_log, echo):
    """(RunLog, logged evaluation records, whether the replay must be checked against the log): a
    new log (created exclusively), or the checked log of a run to resume. echo: where warnings go."""
    if not resume:
        try:
            return runlog.create(log_path, header), [], True
        except FileExistsError:
            raise FileExistsError(f"run.out: {log_path} exists; pass --resume to continue it or "
                                  "choose another run.out") from None
    old_header, logged, deduplicated = _read_for_resume(log_path, repair_log, echo)
    changed = cfgm.diff(old_header["config"], cfg, ("run.seed", "task", "episode", "gains", "learn", "safe"))
    if changed:
        raise cfgm.ConfigError("--resume: the config differs from the log's: " + "; ".join(changed))
    same_backend = old_header["device"]["platform"] == header["device"]["platform"]
    if not same_backend:
        echo(f"warning: log written on {old_header['device']['platform']}, resuming on "
             f"{header['device']['platform']}: later rounds will not match an uninterrupted run")
    # After duplicates were cut, every kept point must equal its replay, whatever the backend.
    return runlog.RunLog(log_path), logged, same_backend or deduplicated


def _read_for_resume(log_path, repair_log, echo):
    """(header, records, deduplicated) of a log to resume. With repair_log a truncated last line is
    moved aside and evaluations logged twice are cut to their first copy (each repair announced on
    echo); deduplicated says whether the latter happened."""
    deduplicated = False
    for _ in range(2 if repair_log else 0):  # a repair each; without repair_log the read below raises
        try:
            return (*runlog.read(log_path), deduplicated)
        except runlog.TruncatedLogError as err:
            tail = runlog.repair_truncated_tail(err)
            echo(f"warning: {err.path} line {err.line_no} was truncated; moved it to {tail} "
                 f"(original kept as {err.path}.bak)")
        except runlog.DuplicateEvaluationsError as err:
            dup_path, differing = runlog.repair_duplicates(err)
            deduplicated = True
            echo(f"warning: {err.path}: {len(err.duplicates)} evaluations were logged twice; kept "
                 f"the first copy of each, moved the later copies to {dup_path} ({differing} of "
                 f"them differ from the kept copy beyond timing; original kept as "
                 f"{err.path}{runlog.DEDUP_BACKUP}); every kept point is checked against "
                 "its replay")
    return (*runlog.read(log_path), deduplicated)


def learn(cfg: dict, out_dir: str | None = None, resume: bool = False, repair_log: bool = False,
          show_progress: str = "auto", objective=None, scene=None, echo=print,
          on_progress=None) -> LearnResult:
    """Run (or resume) one learning run described by a resolved config (see `config.load`).

    Args:
      cfg: resolved config dict; its [task], [episode], [gains], [learn] and [evaluate] sections
        are used.
      out_dir: folder of the log and results (default cfg["run"]["out"]).
      resume: continue from out_dir/log.jsonl; the log's config must equal cfg.
      repair_log: on resume, move a truncated last line aside and cut evaluations logged twice
        to their first copy (the kept points are checked against the replay) instead of refusing.
      show_progress: "auto" | "always" | "never" (bar with rate/ETA and a line per round).
      objective: stand-in for the simulator objective (bounds, failure_value and
        `__call__(scene, x (1, k, d), tasks) -> Observation`); used by tests.
      echo: where warnings go (None: nowhere).
      on_progress: optional callback `on_progress(out_dir, finished)`, called once the log exists,
        after every logged round (finished=False) and once result.json is written (finished=True);
        the CLI refreshes report.html with it.
    The run folder is created and checked writable first, then locked for the whole run
    (`runlock`): a second process on the same folder, resuming or not, is refused. Inside
    `interrupts.stop_at_safe_points` a Ctrl-C stops the run once the round in flight is logged
    (raising `interrupts.Interrupted`); `resume=True` continues it.
    Returns:
      LearnResult.
    Raises:
      ConfigError, outdir.OutDirError, runlock.RunLockedError, runlog.CorruptLogError,
      FileExistsError (a log exists and resume is False), interrupts.Interrupted.
    """
    out_dir = cfg["run"]["out"] if out_dir is None else out_dir
    echo = echo or (lambda s: None)
    task = build_task(cfg)
    spec = build_spec(cfg, task)
    space = build_space(cfg)
    config = build_bo_config(cfg, space.dim)
    objective = build_objective(cfg, space, spec) if objective is None else objective
    log_path = os.path.join(out_dir, LOG_NAME)
    if resume and not os.path.exists(log_path):
        raise cfgm.ConfigError(f"--resume: no log at {log_path}")
    outdir.prepare(out_dir)
    with runlock.acquire(out_dir):  # the run folder is locked from here to the end
        scene = make_scene() if scene is None else scene
        robot = airframe_record(scene)
        header = dict(config=cfg, device=device_info(), space=space.name, dims=space.dim,
                      gain_names_learned=list(space.names), **robot)
        log, logged, check_replay = _open_log(cfg, header, log_path, out_dir, resume, repair_log, echo)
        atomic_write(os.path.join(out_dir, "config.toml"), cfgm.to_toml(cfg))
        atomic_write(os.path.join(out_dir, "config.json"), json.dumps(cfg, indent=1))
        if on_progress is not None:  # the report exists from the start (0 evaluations, compiling)
            on_progress(out_dir, False)

        first = tuple(map(tuple, np.clip(space.project(np.asarray(space.base)), *space.lower_upper())[None]))
        method = build_method(cfg, config, objective, first if cfg["learn"]["first_point_default"] else None)
        expand, base = space.expansion()
        t_record = task_record(cfg, task)
        on = progress.enabled(show_progress)
        pbar = progress.bar(config.budget, initial=min(len(logged), config.budget), desc="learn", on=on)
        # Per-round lines only with the bar: under CI or a non-TTY the run stays quiet (the log has it all).
        say = pbar.write if on else (lambda s: None)
        records = list(logged)

        def on_round(rnd: driver.Round):
            state = rnd.states[0]
            k = min(rnd.x[0].shape[1], config.budget - rnd.first_row[0])
            key_now = [int(v) for v in np.asarray(jax.random.key_data(state.key[0])).ravel()]  # raw or typed
            xs = rnd.x[0][0, :k]
            obs = jax.tree_util.tree_map(lambda a: a[0], rnd.obs[0])
            for j, r in enumerate(r for r in logged if r["round"] == rnd.index):
                if r["rng_key"] != key_now:
                    raise runlog.CorruptLogError(
                        f"{log_path}: evaluation {r['index']}: its PRNG key does not match the replay "
                        "(a different seed or program wrote this log)")
                if not rnd.replayed and not np.all(driver.same_candidates(xs[j], np.asarray(r["x"], np.float64))):
                    raise runlog.CorruptLogError(
                        f"{log_path}: evaluation {r['index']}: logged point {r['x']} != replayed "
                        f"{xs[j].tolist()} (log written by another backend or program version)")
            if rnd.replayed:
                interrupts.check()  # a safe point: every finished evaluation is in the log
                return
            start = rnd.first_row[0]
            new = observation_records(obs, k)
            for j in range(len(records) - start, k):  # a partly logged round keeps its logged lines
                gains = base + xs[j] @ expand.T
                full = dict(type="eval", index=start + j, round=rnd.index, slot=j,
                            x=[float(v) for v in xs[j]], gains=[float(v) for v in gains],
                            task=t_record, **new[j], rng_key=key_now, elapsed_s=rnd.seconds / k)
                if method.kind == "safe":  # P(safe) it was proposed with (None: the initial design)
                    full["p_safe"] = _finite_or_none(np.asarray(state.p_safe)[0, start + j])
                log.append(full)
                records.append(full)
                pbar.update(1)
            y = np.asarray(state.y[0])[np.asarray(state.mask[0])]
            nf = int(np.sum(np.asarray(state.failed[0]) & np.asarray(state.mask[0])))
            best = float(np.max(y))
            pbar.set_postfix_str(f"best {best:.3f}, failures {nf}")
            say(f"round {rnd.index:3d}: {k} eval{'s' if k != 1 else ''}, reward "
                f"{max(float(v) for v in obs.y[:k]):9.4f}, best so far {best:9.4f}, "
                f"failures {nf}/{int(state.count[0])}")
            if on_progress is not None:
                on_progress(out_dir, False)
            interrupts.check()  # a safe point: the round in flight is logged

        tasks = broadcast_task(task, 1)
        keys = jax.random.PRNGKey(cfg["run"]["seed"])[None]
        t0 = time.perf_counter()
        try:
            # A round of few episodes runs where a step has the least latency (the CPU, on a GPU host).
            device = Placement(cfg["evaluate"]["cpu_max_batch"]).device_for(max(config.n_init, config.q))
            designs = _gradient_start(cfg, method, scene, tasks, keys, echo, logged)
            result = driver.run([method], scene, tasks, keys, on_round=on_round, device=device,
                                replay=_replay(logged, config), check_replay=check_replay, designs=designs,
                                programs=compile_cache.program_store())
        except driver.ReplayMismatch as err:  # a logged point this run would not have asked
            raise runlog.CorruptLogError(f"{log_path}: {err}") from None
        finally:
            pbar.close()
            log.close()

        state = jax.tree_util.tree_map(lambda a: a[0], result.states[0])
        with_y = np.where(state.mask, state.y, -np.inf)
        ib = int(np.argmax(with_y))
        summary = dict(
            evaluations=int(state.count), rounds=result.rounds + 1, best_index=ib,
            best_reward=float(state.y[ib]), best_x=[float(v) for v in state.X[ib]],
            best_gains=records[ib]["gains"], learned=list(space.names),
            failures=int(np.sum(state.failed & state.mask)),
            best_so_far=[float(v) for v in np.maximum.accumulate(with_y)],
            y=[float(v) for v in state.y], resumed_from=len(logged),
            best_tracking_error_m=records[ib]["metrics"]["tracking_error_m"],
            wall_s=time.perf_counter() - t0, compile_s=result.compile_s, run_s=result.run_s, programs=result.programs,
            compile_parts=result.compile_parts,
            device=device_info(), **robot)
        atomic_write(os.path.join(out_dir, "result.json"), json.dumps(summary, indent=1))
        if on_progress is not None:
            on_progress(out_dir, True)
        return LearnResult(state=state, records=records, summary=summary)


def history(records: list[dict]) -> list[dict]:
    """Log records without their timing fields: what two runs of one config must agree on."""
    return [runlog.history_record(r) for r in records]


def read_history(out_dir: str) -> list[dict]:
    """`history` of the log in out_dir (checked by `runlog.read`)."""
    return history(runlog.read(os.path.join(out_dir, LOG_NAME))[1])
