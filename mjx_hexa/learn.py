"""One BO learning run on one task: a host loop of jitted ask / evaluate / tell that appends every
finished evaluation to a durable log, and resumes from that log after a crash.

Resume replays the log: the BO state is rebuilt by telling the logged observations round by round
(tell is deterministic and the GP is only fitted inside ask), the PRNG key is advanced exactly as
the original run advanced it and checked against the key stored in the log, and only evaluations
missing from the log are simulated. So a resumed run's history equals an uninterrupted one with the
same seed on the same backend.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

import gp_jax.bo as bo

from . import config as cfgm
from . import interrupts, outdir, progress, runlock, runlog
from .evaluation import evaluate_in_chunks
from .gains import DEFAULT_GAINS, EXPERT_GAINS, SearchSpace, search_space
from .model import HexaParams
from .rewards import FAILURE_NAMES
from .rollout import RolloutOptions, make_scene
from .task import SHAPES, TRACE_TOLERANCE, EpisodeSpec, Task, make_task, spec_for

LOG_NAME = "log.jsonl"
# Test hook: seconds to sleep after each logged evaluation (lets a test kill a run mid-way).
_DELAY_ENV = "MJX_HEXA_TEST_DELAY_S"
# Keys of a log record that legitimately differ between two runs of the same config.
TIMING_KEYS = ("elapsed_s",)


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
    g = cfg["gains"]
    if g["values"] is not None:
        return np.asarray(g["values"], np.float64)
    base = g["base"]
    if isinstance(base, str):
        return (DEFAULT_GAINS if base == "default" else EXPERT_GAINS).astype(np.float64).copy()
    return np.asarray(base, np.float64)


def build_space(cfg: dict) -> SearchSpace:
    """The learned gains of learn.space, with [gains] as the fixed values and learn.bounds."""
    space = search_space(cfg["learn"]["space"])
    space = dataclasses.replace(space, base=tuple(float(x) for x in base_gains(cfg)))
    if cfg["learn"]["bounds"] is not None:
        space = dataclasses.replace(space, bounds=tuple(cfg["learn"]["bounds"]))
    return space


def build_bo_config(cfg: dict, dims: int) -> bo.BOConfig:
    """gp_jax BOConfig from [learn]; its errors come back as ConfigError("learn: ...")."""
    lc = cfg["learn"]
    keys = ("budget", "n_init", "q", "acquisition", "acq_param", "optimizer", "conditioning",
            "kernel", "design", "logistic_l", "box_frac", "fit_restarts", "fit_steps",
            "num_raw_samples", "num_restarts", "num_steps", "num_samples_per_box",
            "num_restarts_per_box")
    try:
        return bo.BOConfig(dims=dims, **{k: lc[k] for k in keys})
    except ValueError as err:
        raise cfgm.ConfigError(f"learn: {err}") from None


def learned_mask(space: SearchSpace) -> np.ndarray:
    """(12,) mask of the reward's gains term: the mean of the learned values (see SearchSpace)."""
    return space.learned_mask()


def task_record(cfg: dict, task: Task) -> dict:
    d = {f.name: float(np.asarray(getattr(task, f.name))) for f in dataclasses.fields(Task)
         if f.name != "shape_id"}
    d["shape"] = SHAPES[int(np.asarray(task.shape_id))]
    d["surface"] = cfg["task"]["surface"]
    return d


def _finite_or_none(v):
    v = float(v)
    return v if math.isfinite(v) else None


def metrics_records(m, n: int) -> list[dict]:
    """Per-episode JSON-ready dicts from Metrics with (>= n,) leaves; non-finite values -> None."""
    out = []
    for i in range(n):
        reward = float(m.reward[i])
        failed = bool(m.failed[i])
        code = int(m.failure_reason[i])
        reason = FAILURE_NAMES.get(code, f"code{code}")
        if not math.isfinite(reward):  # never hand a NaN to the GP: flag it as a failure
            failed, reason = True, "nonfinite_reward"
        out.append(dict(
            reward=_finite_or_none(reward), failed=failed, failure_reason=reason,
            metrics=dict(
                tracking_error_m=_finite_or_none(m.tracking_error_m[i]),
                rotation_error_rad=_finite_or_none(m.rotation_error_rad[i]),
                peak_contact_force_n=_finite_or_none(m.peak_contact_force_n[i]),
                mean_contact_force_n=_finite_or_none(m.mean_contact_force_n[i]),
                contact_fraction=_finite_or_none(m.contact_fraction[i]),
                saturation_fraction=_finite_or_none(m.saturation_fraction[i]),
                failure_time_s=_finite_or_none(m.failure_time_s[i]),
                terms={k: _finite_or_none(v[i]) for k, v in m.terms.items()})))
    return out


def device_info() -> dict:
    d = jax.devices()[0]
    return dict(platform=d.platform, device_kind=getattr(d, "device_kind", str(d)),
                jax=jax.__version__, python=platform.python_version())


# --------------------------------------------------------------------------- the run
@dataclasses.dataclass
class LearnResult:
    """Outcome of `learn`: the final BO state, the log records, and a JSON-ready summary."""

    state: bo.BOState
    records: list
    summary: dict


def _atomic_write(path, text):
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _key_list(key) -> list[int]:
    return [int(v) for v in np.asarray(jax.random.key_data(key) if jnp.issubdtype(
        key.dtype, jax.dtypes.prng_key) else key).ravel()]


@functools.lru_cache(maxsize=8)
def _jitted(config: bo.BOConfig):
    return (jax.jit(functools.partial(bo.ask, config)),
            jax.jit(functools.partial(bo.tell, config)))


def airframe_record(scene=None, options: RolloutOptions = RolloutOptions()) -> dict:
    """JSON-ready physical description of a run's robot: the simulated airframe (`HexaParams`) and
    what the controller assumed (mass, inertia, gain parameterisation); the gains export reads it."""
    params = HexaParams() if scene is None else scene.params
    mass = params.total_mass_kg if scene is None else scene.controller_mass_kg
    inertia = params.airframe_inertia_kgm2 if scene is None else scene.controller_inertia_kgm2
    return dict(airframe=dict(dataclasses.asdict(params), total_mass_kg=params.total_mass_kg),
                controller=dict(mass_kg=float(mass), inertia_kgm2=[float(v) for v in inertia],
                                parameterisation=options.parameterisation))


def learn(cfg: dict, out_dir: str | None = None, resume: bool = False, repair_log: bool = False,
          show_progress: str = "auto", evaluate_fn=None, scene=None, echo=print,
          on_progress=None) -> LearnResult:
    """Run (or resume) one learning run described by a resolved config (see `config.load`).

    Args:
      cfg: resolved config dict; its [task], [episode], [gains] and [learn] sections are used.
      out_dir: folder of the log and results (default cfg["run"]["out"]); None and no log: in memory.
      resume: continue from out_dir/log.jsonl; the log's config must equal cfg.
      repair_log: on resume, move a truncated last line aside instead of refusing.
      show_progress: "auto" | "always" | "never" (bar with rate/ETA and a line per round).
      evaluate_fn: optional stand-in for the simulator, (gains (k, 12)) -> Metrics-like with (k,)
        leaves; used by tests.
      echo: where warnings go (None: nowhere).
      on_progress: optional callback `on_progress(out_dir, finished)`, called after every logged
        batch of evaluations (finished=False) and once result.json is written (finished=True); the
        CLI refreshes report.html with it.
    The run folder is created and checked writable first, then locked for the whole run
    (`runlock`): a second process on the same folder, resuming or not, is refused. Inside
    `interrupts.stop_at_safe_points` a Ctrl-C stops the run after the evaluation in flight is logged
    (raising `interrupts.Interrupted`); `resume=True` continues it.

    Returns:
      LearnResult.
    Raises:
      ConfigError, outdir.OutDirError, runlock.RunLockedError, runlog.CorruptLogError,
      FileExistsError (a log exists and resume is False), interrupts.Interrupted.
    """
    out_dir = cfg["run"]["out"] if out_dir is None else out_dir
    task = build_task(cfg)
    spec = build_spec(cfg, task)
    space = build_space(cfg)
    config = build_bo_config(cfg, space.dim)
    log_path = os.path.join(out_dir, LOG_NAME)
    if resume and not os.path.exists(log_path):
        raise cfgm.ConfigError(f"--resume: no log at {log_path}")
    outdir.prepare(out_dir)
    with runlock.hold(out_dir):
        return _run(cfg, out_dir, task, spec, space, config, resume, repair_log, show_progress,
                    evaluate_fn, scene, echo, on_progress)


def _read_for_resume(log_path, repair_log, echo):
    """(header, records, deduplicated) of a log to resume. With repair_log a truncated last line is
    moved aside and evaluations logged twice are cut to their first copy (each repair announced on
    echo); deduplicated says whether the latter happened."""
    deduplicated = False
    for _ in range(2):
        try:
            return (*runlog.read(log_path), deduplicated)
        except runlog.TruncatedLogError as err:
            if not repair_log:
                raise
            tail = runlog.repair_truncated_tail(err)
            if echo:
                echo(f"warning: {err.path} line {err.line_no} was truncated; moved it to {tail} "
                     f"(original kept as {err.path}.bak)")
        except runlog.DuplicateEvaluationsError as err:
            if not repair_log:
                raise
            dup_path, differing = runlog.repair_duplicates(err)
            deduplicated = True
            if echo:
                echo(f"warning: {err.path}: {len(err.duplicates)} evaluations were logged twice; kept "
                     f"the first copy of each, moved the later copies to {dup_path} ({differing} of "
                     f"them differ from the kept copy beyond timing; original kept as "
                     f"{err.path}{runlog.DEDUP_BACKUP}); every kept point is checked against "
                     "its replay")
    return (*runlog.read(log_path), deduplicated)


def _run(cfg, out_dir, task, spec, space, config, resume, repair_log, show_progress, evaluate_fn,
         scene, echo, on_progress) -> LearnResult:
    """`learn` once its inputs are checked and the run folder is locked."""
    lc = cfg["learn"]
    lo, hi = space.lower_upper()
    bounds = np.stack([lo, hi])
    mask = learned_mask(space)
    eval_batch = lc["eval_batch"]
    log_path = os.path.join(out_dir, LOG_NAME)

    if evaluate_fn is None:
        scene = make_scene() if scene is None else scene
    robot = airframe_record(scene)
    header = dict(config=cfg, device=device_info(), space=space.name, dims=space.dim,
                  gain_names_learned=list(space.names), **robot)
    logged: list[dict] = []
    # Resume takes the points of a finished round from the log (an ask costs a GP fit). After
    # duplicates were cut, each round is asked again and the kept points must equal the replay.
    verify_points = False
    if resume:
        old_header, logged, verify_points = _read_for_resume(log_path, repair_log, echo)
        changed = cfgm.diff(old_header["config"], cfg, sections=("task", "episode", "gains", "learn"))
        if old_header["config"]["run"]["seed"] != cfg["run"]["seed"]:
            changed.append(f"run.seed: {old_header['config']['run']['seed']} != {cfg['run']['seed']}")
        if changed:
            raise cfgm.ConfigError("--resume: the config differs from the log's: " + "; ".join(changed))
        if old_header["device"]["platform"] != header["device"]["platform"] and echo:
            echo(f"warning: log written on {old_header['device']['platform']}, resuming on "
                 f"{header['device']['platform']}: later rounds will not match an uninterrupted run")
        log = runlog.RunLog(log_path)
    else:
        try:
            log = runlog.create(log_path, header)
        except FileExistsError:
            raise FileExistsError(f"run.out: {log_path} exists; pass --resume to continue it or "
                                  "choose another run.out") from None
    _atomic_write(os.path.join(out_dir, "config.toml"), cfgm.to_toml(cfg))
    _atomic_write(os.path.join(out_dir, "config.json"), json.dumps(cfg, indent=1))
    if on_progress is not None:  # the report exists from the start (0 evaluations, compiling)
        on_progress(out_dir, False)

    if evaluate_fn is None:
        options = RolloutOptions()

        def evaluate_fn(gains):
            return evaluate_in_chunks(scene, gains, task, spec, options, mask, chunk_size=len(gains))

    jask, jtell = _jitted(config)
    key = jax.random.PRNGKey(cfg["run"]["seed"])
    first = None
    if lc["first_point_default"]:
        first = np.clip(space.project(np.asarray(space.base)), lo, hi)[None]
    state = bo.init(config, bounds, key, first)
    t_record = task_record(cfg, task)
    delay = float(os.environ.get(_DELAY_ENV, "0") or 0)

    on = progress.enabled(show_progress)
    pbar = progress.bar(config.budget, initial=min(len(logged), config.budget), desc="learn", on=on)
    # Per-round lines only with the bar: under CI or a non-TTY the run stays quiet (the log has it all).
    say = pbar.write if on else (lambda s: None)
    records = list(logged)
    t0 = time.perf_counter()
    rnd = 0
    try:
        while int(state.count) < config.budget:
            interrupts.check()  # a safe point: every finished evaluation is in the log
            if rnd == 0:
                X = np.asarray(state.X[: config.n_init])
            else:
                key, sub = jax.random.split(state.key)
                state = dataclasses.replace(state, key=key)
                past = [r for r in logged if r["round"] == rnd]
                need = min(config.q, config.budget - int(state.count))
                if len(past) == need and not verify_points:  # a finished round: the log has its points
                    X = np.asarray([r["x"] for r in past] + [past[-1]["x"]] * (config.q - need))
                else:
                    X = np.asarray(jask(state, sub))
            k = min(len(X), config.budget - int(state.count))
            key_now = _key_list(state.key)
            past = [r for r in logged if r["round"] == rnd]
            for j, r in enumerate(past):
                if r["rng_key"] != key_now:
                    raise runlog.CorruptLogError(
                        f"{log_path}: evaluation {r['index']}: its PRNG key does not match the replay "
                        "(a different seed or program wrote this log)")
                if not np.array_equal(np.asarray(r["x"], np.float64), X[j]):
                    raise runlog.CorruptLogError(
                        f"{log_path}: evaluation {r['index']}: logged point {r['x']} != replayed "
                        f"{X[j].tolist()} (log written by another backend or program version)")
            results = [dict(reward=r["reward"], failed=r["failed"]) for r in past]
            for s in range(len(past), k, eval_batch):
                xs = X[s:min(s + eval_batch, k)]
                n = len(xs)
                gains = np.asarray(space.expand(jnp.asarray(xs, jnp.float64)))
                if n < eval_batch:  # one compiled batch size
                    gains = np.concatenate([gains, np.repeat(gains[-1:], eval_batch - n, 0)])
                t_eval = time.perf_counter()
                recs = metrics_records(evaluate_fn(gains), n)
                dt = (time.perf_counter() - t_eval) / n
                for j, rec in enumerate(recs):
                    full = dict(type="eval", index=len(records), round=rnd, slot=s + j,
                                x=[float(v) for v in xs[j]], gains=[float(v) for v in gains[j]],
                                task=t_record, **rec, rng_key=key_now, elapsed_s=dt)
                    log.append(full)
                    records.append(full)
                    results.append(dict(reward=rec["reward"], failed=rec["failed"]))
                    pbar.update(1)
                    if delay:
                        time.sleep(delay)
                if on_progress is not None:
                    on_progress(out_dir, False)
                interrupts.check()  # after the evaluations in flight are logged
            y = np.array([config.failure_value if (r["failed"] or r["reward"] is None) else r["reward"]
                          for r in results] + [0.0] * (len(X) - k), np.float64)
            failed = np.array([bool(r["failed"]) for r in results] + [False] * (len(X) - k))
            state = jtell(state, jnp.asarray(X, jnp.float64), jnp.asarray(y), jnp.asarray(failed))
            ym = np.asarray(state.y_model)[np.asarray(state.mask)]
            if not np.all(np.isfinite(ym)):  # defence in depth: tell must never store NaN
                raise RuntimeError("internal: non-finite value in the GP's training data")
            best = float(np.max(np.asarray(state.y)[np.asarray(state.mask)]))
            nf = int(bo.num_failures(state))
            line = (f"round {rnd:3d}: {k} eval{'s' if k != 1 else ''}, reward "
                    f"{max(float(v) for v in y[:k]):9.4f}, best so far {best:9.4f}, "
                    f"failures {nf}/{int(state.count)}")
            pbar.set_postfix_str(f"best {best:.3f}, failures {nf}")
            if len(past) < k:  # a round replayed from the log is not reported again
                say(line)
            rnd += 1
    finally:
        pbar.close()
        log.close()

    xb, yb = bo.best_observation(state)
    ib = int(np.argmax(np.where(np.asarray(state.mask), np.asarray(state.y), -np.inf)))
    summary = dict(
        evaluations=int(state.count), rounds=rnd, best_index=ib, best_reward=float(yb),
        best_x=[float(v) for v in np.asarray(xb)], best_gains=records[ib]["gains"],
        learned=list(space.names), failures=int(bo.num_failures(state)),
        best_so_far=[float(v) for v in np.asarray(bo.best_so_far(state))],
        y=[float(v) for v in np.asarray(state.y)], resumed_from=len(logged),
        best_tracking_error_m=records[ib]["metrics"]["tracking_error_m"],
        wall_s=time.perf_counter() - t0, device=device_info(), **robot)
    _atomic_write(os.path.join(out_dir, "result.json"), json.dumps(summary, indent=1))
    if on_progress is not None:
        on_progress(out_dir, True)
    return LearnResult(state=state, records=records, summary=summary)


def history(records: list[dict]) -> list[dict]:
    """Log records without their timing fields: what two runs of one config must agree on."""
    return [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in records]


def read_history(out_dir: str) -> list[dict]:
    """`history` of the log in out_dir (checked by `runlog.read`)."""
    _, evals = runlog.read(os.path.join(out_dir, LOG_NAME))
    return history(evals)
