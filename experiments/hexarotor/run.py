"""Run the hexarotor gain-learning study (thesis ch. 4 and beyond); writes results, never figures.

  python -m experiments.hexarotor.run --config experiments/hexarotor/small.toml
  python -m experiments.hexarotor.run --config experiments/hexarotor/full.toml --phases protocol

Phases (each resumable: a phase whose result file exists is skipped unless --force; a phase cut
short resumes at its last finished round, from out/rounds/):
  baselines  default and expert gains on every task variant (with traces for the figures)
  protocol   thesis protocol: spaces x 4 ablations, plus 12-D and random search, lock-step
  batch      batch BO with q candidates per round (Thompson for q >= 64, Kriging believer below)
  robust     one gain set maximising the mean reward over all surfaces; tested on an unseen mu
  gradient   gradient ascent (smoothed and exact) at equal episode budgets, and BO + polishing
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import shutil
import sys
import time
import zlib

from mjx_hexa.app.cli import UsageError, load_mujoco  # imports nothing of MuJoCo

if __name__ == "__main__":  # a bad MUJOCO_GL: one line (mujoco reads it when first imported, below)
    try:
        load_mujoco()
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import gp_jax  # noqa: E402
import mjx_hexa as mh  # noqa: E402
from experiments.hexarotor.config import StudyConfig, load_config  # noqa: E402
from mjx_hexa.app import compile_cache, interrupts, outdir  # noqa: E402
from mjx_hexa.app.config import parse_override  # noqa: E402
from mjx_hexa.learning import ascent, driver, runlog  # noqa: E402
from mjx_hexa.learning.objective import GainObjective, Robust  # noqa: E402
from mjx_hexa.sim.gains import DEFAULT_GAINS, EXPERT_GAINS, GAIN_BOUNDS, search_space  # noqa: E402
from mjx_hexa.sim.model import HexaParams  # noqa: E402
from mjx_hexa.sim.scene import rebuilt_in  # noqa: E402

F64 = jnp.float64

PHASES = ("baselines", "protocol", "batch", "robust", "gradient", "cmaes")
PARTIAL_PHASES = ("batch",)  # phases whose results --partial can write from the rounds of a run cut short


def log(msg):
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def task_grid(cfg: StudyConfig, surfaces=None):
    surfaces = cfg.surfaces if surfaces is None else surfaces
    cells = [(sh, s) for sh in cfg.shapes for s in surfaces]
    return cells, [mh.make_task(sh, s, preset=cfg.preset) for sh, s in cells]


def episode_spec(cfg: StudyConfig):
    """The episodes of every phase: long enough for the paths of all the study's tasks."""
    _, tasks = task_grid(cfg)
    return mh.spec_for(mh.stack_tasks(tasks), phases=cfg.preset)


def run_layout(num_cells: int, seeds: int):
    """The runs of a phase: cells x seeds, seed fastest. Returns (cell index per run, seed per run)."""
    return np.repeat(np.arange(num_cells), seeds), np.tile(np.arange(seeds), num_cells)


def runs_for(cfg: StudyConfig, cells, tasks, seeds):
    """Runs = cells x seeds (`run_layout`). Returns (cell index per run, seed per run, Task (R,), PRNG
    key per run). A run's key comes from (study seed, cell name, seed index): the same cell and seed
    start from the same initial design in every phase, so phases compare paired runs."""
    cell_idx, seed_idx = run_layout(len(cells), seeds)
    batch = jax.tree_util.tree_map(jnp.asarray, mh.stack_tasks([tasks[i] for i in cell_idx]))
    base = jax.random.PRNGKey(cfg.seed)
    ids = np.array([zlib.crc32("/".join(cells[c]).encode()) % (2**31) for c in cell_idx])
    keys = jax.vmap(lambda c, s: jax.random.fold_in(jax.random.fold_in(base, c), s))(
        jnp.asarray(ids), jnp.asarray(seed_idx))
    return cell_idx, seed_idx, batch, keys


# The compact dtypes of a method's history in the phases' NPZ files.
HISTORY_DTYPES = dict(X=np.float32, y=np.float32, failed=bool, obs_round=np.int16, tracking_error_m=np.float32,
                      failure_reason=np.int8, peak_force_n=np.float32)


def history_arrays(prefix, **history):
    """NPZ entries "<prefix>/<name>" of a method's history (runs, budget), in HISTORY_DTYPES."""
    return {f"{prefix}/{k}": np.asarray(v, HISTORY_DTYPES[k]) for k, v in history.items()}


def save_methods(path, methods, result, extra=None):
    """Compact NPZ: per method the history (X, y, failed, E_t, reason, obs_round)."""
    arrays = {}
    for m, state, hist in zip(methods, result.states, result.history):
        arrays.update(history_arrays(m.name, X=state.X, y=state.y, failed=state.failed,
                                     obs_round=state.obs_round, tracking_error_m=hist.aux["tracking_error_m"],
                                     failure_reason=hist.aux["failure_reason"],
                                     peak_force_n=hist.aux["peak_contact_force_n"]))
    arrays.update({k: np.asarray(v) for k, v in (extra or {}).items()})
    np.savez_compressed(path, **arrays)


def best_of(state, hist):
    """Per run: index of the best observation, its learned values, reward and E_t."""
    y = np.where(np.asarray(state.mask), np.asarray(state.y), -np.inf)
    i = np.argmax(y, axis=1)
    r = np.arange(y.shape[0])
    return dict(x=np.asarray(state.X)[r, i], reward=y[r, i],
                tracking_error_m=np.asarray(hist.aux["tracking_error_m"])[r, i])


def best_figures(reward, x, tracking_error_m, failed):
    """JSON-ready figures of a variant's runs: the best reward, its point and E_t, and the failures."""
    return dict(best_reward=reward.tolist(), best_x=x.tolist(), best_tracking_error_m=tracking_error_m.tolist(),
                failures=np.asarray(failed).sum(1).tolist())


def evaluate_gains(scene, spec, gains, tasks, record_every=0, learned_mask=None, physics="mjx"):
    """Re-simulate gains (B, 12); learned_mask makes the reward's gains term match the study's score;
    physics: the study's step (`StudyConfig.physics`)."""
    s = dataclasses.replace(spec, record_every=record_every)
    metrics = mh.evaluate(scene, np.clip(gains, *GAIN_BOUNDS), tasks, s, mh.RolloutOptions(physics=physics),
                          learned_mask=learned_mask)
    return jax.tree_util.tree_map(np.asarray, metrics)


def scores(m, rows=slice(None)):
    """JSON-ready reward, E_t and failure flags of `evaluate_gains` metrics (of the given rows)."""
    return dict(reward=m.reward[rows].tolist(), tracking_error_m=m.tracking_error_m[rows].tolist(),
                failed=m.failed[rows].tolist())


def traces(m):
    """The recorded traces of `evaluate_gains` metrics, as the figures read them."""
    t = m.trace
    return dict(tool_pos=t["tool_pos"].astype(np.float32), surface_pos=t["surface_pos"].astype(np.float32),
                tracing=t["tracing"], time_s=t["time_s"][0].astype(np.float32),
                contact_force_n=t["contact_force_n"].astype(np.float32))


def method(cfg, name, spec, ablation="local+logistic", kind="bo", robust_frictions=None, **bo_settings):
    """A study method named "<space>:<label>": BO (random search, or the safe learner) of that search
    space on the study's objective, with the ablation's BOConfig (bo_settings: q, budget) and the
    default gains first in its initial design; robust_frictions: score each candidate over these
    surfaces."""
    space = search_space(name.split(":")[0])
    onset = cfg.safe_onset_margin_n if kind == "safe" and cfg.safe_onset_margin_n > 0 else None
    objective = GainObjective(space, spec, mh.RolloutOptions(physics=cfg.physics), cfg.episode_chunk_size, onset_margin_n=onset)
    if robust_frictions is not None:
        objective = Robust(objective, tuple(float(mu) for mu in robust_frictions))
    first = tuple(map(tuple, space.project(DEFAULT_GAINS)[None]))
    return driver.Method(name, cfg.bo_config(space.dim, ablation, **bo_settings), objective, kind=kind,
                         initial_points=first, safe=cfg.safe_config(space.name) if kind == "safe" else None)


# ----------------------------------------------------------------------------- phases
def phase_baselines(cfg, scene, spec, out):
    cells, tasks = task_grid(cfg)
    n = len(cells)
    gains = np.concatenate([np.tile(DEFAULT_GAINS, (n, 1)), np.tile(EXPERT_GAINS, (n, 1))])
    t0 = time.perf_counter()
    m = evaluate_gains(scene, spec, gains, mh.stack_tasks(tasks * 2), record_every=25, physics=cfg.physics)
    res = dict(cells=cells, wall_s=time.perf_counter() - t0, default=scores(m, slice(None, n)),
               expert=scores(m, slice(n, None)))
    np.savez_compressed(os.path.join(out, "baseline_traces.npz"), **traces(m))
    return res


def protocol_methods(cfg, spec):
    methods = [method(cfg, f"{sp}:{abl}", spec, abl) for sp in cfg.spaces for abl in cfg.ablations]
    if cfg.learn_12d:
        methods.append(method(cfg, "12d:local+logistic", spec))
    if cfg.random_search:
        methods.append(method(cfg, "4d:random", spec, "neither", kind="random"))
    methods += [method(cfg, f"{sp}:safe", spec, kind="safe") for sp in cfg.safe_spaces]
    return tuple(methods)


# The running study's live report (mjx_hexa.app.report.StudyProgress), refreshed every round.
_LIVE: list = []
# How a phase cut short is resumed (main's --unchecked-replay): check_replay of `driver.run`.
_RESUME = dict(check_replay=True)
# A round this long (s) gets its own progress line (a q = 256 round takes minutes).
ROUND_LINE_S = 10.0


def report_round(rnd):
    """After a round (a driver or CMA-ES Round): a line every 5 rounds (every round when a round
    takes ROUND_LINE_S or more), the live report, and a safe point for Ctrl-C."""
    if rnd.index in (1, rnd.num_rounds) or rnd.index % 5 == 0 or rnd.seconds >= ROUND_LINE_S:
        log(f"  round {rnd.index}/{rnd.num_rounds} ({rnd.seconds:.1f} s)")
    for live in _LIVE:
        live.round(rnd.index, rnd.num_rounds, rnd.seconds)
    interrupts.check()


def config_defaults() -> dict:
    """{field: default} of StudyConfig: a rounds folder written before a field existed still
    resumes while the field keeps its default (`runlog.RoundLog`'s config_defaults)."""
    return StudyConfig().to_dict()  # to_dict's own keys and values (the BO settings spread flat)


def learn_runs(cfg, scene, methods, cells, tasks, out, tag):
    """The lock-step runs (cells x seeds, `runs_for`) of a phase's methods through the driver; every
    round is stored in out/rounds/<tag> so that a phase cut short resumes at its last finished round
    (a replay). Returns (driver.Run, cell index per run, seed per run, Task (R,)); the Run's run_s
    is the time of all the phase's rounds, a replayed round's as it first ran."""
    cell_idx, seed_idx, run_tasks, keys = runs_for(cfg, cells, tasks, cfg.seeds)
    store = runlog.RoundLog(os.path.join(out, "rounds", tag),
                            meta=dict(config=cfg.to_dict(), methods=[m.name for m in methods],
                                      runs=int(keys.shape[0])), config_defaults=config_defaults())
    replay, checkpoint = store.replay(), store.checkpoint()
    if replay:
        restored = 0 if checkpoint is None else checkpoint.rounds
        log(f"  resuming after round {len(replay) - 1} (from {store.folder}: rounds 0..{restored - 1} "
            f"restored from the checkpoint, {len(replay) - restored} replayed)" if restored else
            f"  resuming after round {len(replay) - 1} (replayed from {store.folder})")

    def on_round(rnd):
        store.append(rnd)
        report_round(rnd)  # a safe point after each stored round: a rerun replays up to here

    designs = gradient_starts(cfg, scene, methods, run_tasks, keys, store.folder, cell_idx)
    result = driver.run(methods, scene, run_tasks, keys, on_round=on_round, replay=replay,
                        checkpoint=checkpoint, check_replay=_RESUME["check_replay"], designs=designs,
                        programs=compile_cache.program_store())
    if replay:  # run_s: every round's own time, those of the earlier process(es) included
        here, result.run_s = result.run_s, float(np.nansum(store.seconds()))
        log(f"  resumed after {len(replay)} rounds; run time {result.run_s:.1f} s over all rounds "
            f"({here:.1f} s in this process)")
    return result, cell_idx, seed_idx, run_tasks


def gradient_starts(cfg, scene, methods, run_tasks, keys, folder, cell_idx):
    """The driver's designs: per safe method, with cfg.safe_gradient_start = k > 0, each run's exact
    gradient ascent path of k episodes from the default gains (`ascent.start_design`, on a float64
    twin of `scene`) as the first k points of its initial design; None for the other methods (and
    all, with k = 0). Kept in folder/gradient_start_<method index>.npz (the rounds' meta holds the
    config), so that a resume tells round 0 the same design without flying the path again. The
    path depends on the task only (the default gains, no random draw), so it is flown once per
    cell (cell_idx: each run's) and shared by the cell's seeds."""
    k = cfg.safe_gradient_start
    if k == 0 or not any(m.kind == "safe" for m in methods):
        return None
    out, scene64 = [], None
    for i, m in enumerate(methods):
        if m.kind != "safe":
            out.append(None)
            continue
        path = os.path.join(folder, f"gradient_start_{i}.npz")
        want = (int(keys.shape[0]), k, m.config.dims)
        if os.path.exists(path):
            with np.load(path) as z:
                x = z["x"]
            if x.shape != want:
                raise runlog.CorruptLogError(f"{path}: a path of shape {x.shape}, this run needs {want} "
                                             "(runs, safe_gradient_start, gains); remove it or use --force")
            out.append(x)
            continue
        if scene64 is None:
            scene64 = rebuilt_in(scene, jnp.float64)
        log(f"  {m.name}: gradient start, {k} exact ascent episodes a run from the default gains")
        t0 = time.perf_counter()
        _, first, inverse = np.unique(np.asarray(cell_idx), return_index=True, return_inverse=True)
        one_a_cell = jax.tree_util.tree_map(lambda a: a[first], run_tasks)
        x = ascent.start_design(m.objective, scene64, m.initial_points[0], one_a_cell, keys[first], steps=k,
                                lr=cfg.gradient_lr)[inverse]
        runlog.save_npz(path, dict(x=x))
        log(f"  {m.name}: gradient start {time.perf_counter() - t0:.1f} s")
        out.append(x)
    return tuple(out)


def phase_protocol(cfg, scene, spec, out):
    cells, tasks = task_grid(cfg)
    methods = protocol_methods(cfg, spec)
    log(f"protocol: {len(methods)} methods x {len(cells) * cfg.seeds} runs x {cfg.budget} episodes, "
        f"{methods[0].config.num_rounds + 1} lock-step rounds of "
        f"{spec.num_control_steps(scene.params.timestep_s)} steps")
    result, cell_idx, seed_idx, run_tasks = learn_runs(cfg, scene, methods, cells, tasks, out, "protocol")
    save_methods(os.path.join(out, "protocol.npz"), methods, result,
                 dict(cell_idx=cell_idx, seed_idx=seed_idx))
    best = [best_of(state, hist) for state, hist in zip(result.states, result.history)]
    num_runs = len(methods) * len(cell_idx)
    summary = dict(cells=cells, methods=[m.name for m in methods], n_init=cfg.n_init,
                   compile_s=result.compile_s, run_s=result.run_s, programs=result.programs,
                   compile_parts=result.compile_parts, num_runs=num_runs,
                   run_s_per_learning_run=result.run_s / num_runs,
                   best={m.name: {k: v.tolist() for k, v in b.items()} for m, b in zip(methods, best)})
    # Re-evaluate the main method's best gains on its task, with traces.
    main, space = methods[0], methods[0].objective.space
    gains = np.asarray(space.expand(jnp.asarray(best[0]["x"])))
    rec = evaluate_gains(scene, spec, gains, jax.tree_util.tree_map(np.asarray, run_tasks), record_every=25,
                         learned_mask=space.learned_mask(), physics=cfg.physics)
    np.savez_compressed(os.path.join(out, "learned_traces.npz"), **traces(rec),
                        gains=gains.astype(np.float32), cell_idx=cell_idx, seed_idx=seed_idx)
    summary["reevaluated_main"] = dict(method=main.name, **scores(rec))
    # Cross-surface check: the main method's best gains of each (shape, surface) on every surface,
    # as one batch (a call per cell would wait out the GPU's per-step latency once per cell).
    g, row_tasks = cross_surface_rows(cfg, cells, cell_idx, gains, best[0]["reward"])
    mm = evaluate_gains(scene, spec, g, mh.stack_tasks(row_tasks), learned_mask=space.learned_mask(), physics=cfg.physics)
    summary["cross_surface_tracking_error_m"] = mm.tracking_error_m.reshape(len(cells), -1).tolist()
    return summary


def cross_surface_rows(cfg, cells, cell_idx, gains, reward):
    """The episodes of the cross-surface check, cell-major: for each cell its best run's gains (by
    reward) on each of cfg.surfaces. Returns (gains (cells * surfaces, 12), [Task])."""
    best = [sel[np.argmax(reward[sel])] for sel in (np.where(cell_idx == i)[0] for i in range(len(cells)))]
    tasks = [mh.make_task(sh, s, preset=cfg.preset) for sh, _ in cells for s in cfg.surfaces]
    return np.repeat(gains[best], len(cfg.surfaces), axis=0), tasks


def batch_methods(cfg, spec, q, budget):
    """The batch phase's lock-step methods at one q: 4-D BO, then the safe learner of each of
    cfg.batch_safe_spaces, all at q candidates a round and the same budget (so the same rounds)."""
    return (method(cfg, f"4d:q{q}", spec, q=q, budget=budget),) + tuple(
        method(cfg, f"{sp}:safe:q{q}", spec, kind="safe", q=q, budget=budget) for sp in cfg.batch_safe_spaces)


@dataclasses.dataclass
class StoredState:
    """What the results read of a method's BOState (`best_of`, `history_arrays`), rebuilt from the
    round files of a phase cut short: rows (runs, episodes so far)."""

    X: np.ndarray
    y: np.ndarray
    mask: np.ndarray
    failed: np.ndarray
    obs_round: np.ndarray


def stored_run(cfg, methods, folder, runs):
    """The rounds on disk of a phase cut short as a driver.Run (StoredState per method, the
    observations so far, `rounds` = the last finished round), or None when the folder holds none."""
    if not os.path.exists(os.path.join(folder, "round_0000.npz")):
        return None
    store = runlog.RoundLog(folder, meta=dict(config=cfg.to_dict(), methods=[m.name for m in methods], runs=runs),
                            config_defaults=config_defaults())
    states, history = [], []
    for m, (x, hist, round_of) in zip(methods, store.history()):
        failed = np.asarray(hist.failed, bool) | ~np.isfinite(hist.y)  # as bo.tell scores them
        states.append(StoredState(X=x, y=np.where(failed, m.config.failure_value, hist.y),
                                  mask=np.ones(hist.y.shape, bool), failed=failed,
                                  obs_round=np.broadcast_to(round_of, hist.y.shape)))
        history.append(hist)
    return driver.Run(tuple(states), tuple(history), int(round_of.max()), float("nan"),
                      float(np.nansum(store.seconds())), programs="none")


def phase_batch(cfg, scene, spec, out, partial=False):
    """The batch phase; partial: nothing runs, the results are those of the rounds on disk (a phase
    cut short), each variant's row with `rounds_done`, written as batch.partial.npz."""
    cells, tasks = task_grid(cfg, cfg.batch_surfaces)
    cell_idx, seed_idx, _, _ = runs_for(cfg, cells, tasks, cfg.seeds)
    res = dict(cells=cells, variants=[])
    arrays = dict(cell_idx=cell_idx, seed_idx=seed_idx)
    if cfg.batch_safe_spaces:
        res["safe_variants"] = []
    for q, rounds in zip(cfg.batch_q, cfg.batch_rounds):
        budget = cfg.n_init + q * rounds
        methods = batch_methods(cfg, spec, q, budget)
        log(f"batch: q = {q}, {rounds} rounds, {budget} episodes per run, {len(cell_idx)} runs"
            + (f", with {', '.join(m.name for m in methods[1:])}" if methods[1:] else ""))
        tag = f"batch-q{q}" + "".join(f"-{sp}" for sp in cfg.batch_safe_spaces)
        if partial:
            result = stored_run(cfg, methods, os.path.join(out, "rounds", tag), len(cell_idx))
            if result is None:
                log(f"  no stored rounds in {os.path.join(out, 'rounds', tag)}; skipped")
                continue
            log(f"  rounds 0..{result.rounds} of {rounds} on disk")
        else:
            result = learn_runs(cfg, scene, methods, cells, tasks, out, tag)[0]
        for m, state, hist in zip(methods, result.states, result.history):
            b = best_of(state, hist)
            row = dict(q=q, rounds=rounds, budget=budget, compile_s=result.compile_s, run_s=result.run_s,
                       **best_figures(b["reward"], b["x"], b["tracking_error_m"], state.failed))
            if partial:
                row.update(rounds_done=result.rounds, episodes_done=int(state.y.shape[1]))
            # the 4-D variant keeps the "q<q>" keys; a safe one is "<space>:safe:q<q>", like the protocol's
            if m is methods[0]:
                key = f"q{q}"
                res["variants"].append(row)
            else:
                key = m.name
                res["safe_variants"].append(dict(method=m.name, space=m.name.split(":")[0], key=key, **row))
            arrays.update(history_arrays(key, y=state.y, failed=state.failed, obs_round=state.obs_round,
                                         tracking_error_m=hist.aux["tracking_error_m"]))
    np.savez_compressed(os.path.join(out, "batch.partial.npz" if partial else "batch.npz"), **arrays)
    return res


def phase_robust(cfg, scene, spec, out):
    cells = [(sh, "all") for sh in cfg.shapes]
    tasks = [mh.make_task(sh, cfg.surfaces[0], preset=cfg.preset) for sh in cfg.shapes]
    frictions = [mh.FRICTION_PRESETS[s] for s in cfg.surfaces]
    m = method(cfg, "4d:robust", spec, robust_frictions=frictions)
    space = m.objective.space
    log(f"robust: mean reward over {len(cfg.surfaces)} surfaces, {len(cells) * cfg.seeds} runs")
    result, cell_idx, seed_idx, _ = learn_runs(cfg, scene, (m,), cells, tasks, out, "robust")
    state = result.states[0]
    b = best_of(state, result.history[0])
    gains = np.asarray(space.expand(jnp.asarray(b["x"])))
    test_mus, evals = frictions + [cfg.unseen_friction], []
    n, runs = len(test_mus), len(cell_idx)
    # One rollout of every run's learned gains and the defaults on each test friction (2 n episodes
    # a run): a round of latency, not one per run.
    ts = mh.stack_tasks([mh.make_task(cfg.shapes[cell_idx[r]], mu, preset=cfg.preset)
                         for r in range(runs) for mu in test_mus * 2])
    g = np.concatenate([np.concatenate([np.tile(gains[r], (n, 1)), np.tile(DEFAULT_GAINS, (n, 1))])
                        for r in range(runs)])
    mm = evaluate_gains(scene, spec, g, ts, learned_mask=space.learned_mask(), physics=cfg.physics)
    for r in range(runs):
        lg, dg = 2 * n * r, 2 * n * r + n  # this run's learned-gain rows lg:dg, default rows dg:dg + n
        evals.append(dict(shape=cfg.shapes[cell_idx[r]], seed=int(seed_idx[r]), frictions=test_mus,
                          robust_tracking_error_m=mm.tracking_error_m[lg:dg].tolist(),
                          default_tracking_error_m=mm.tracking_error_m[dg:dg + n].tolist(),
                          robust_reward=mm.reward[lg:dg].tolist(), default_reward=mm.reward[dg:dg + n].tolist(),
                          robust_failed=mm.failed[lg:dg].tolist()))
    np.savez_compressed(os.path.join(out, "robust.npz"), y=np.asarray(state.y, np.float32),
                        gains=gains, cell_idx=cell_idx)
    return dict(compile_s=result.compile_s, run_s=result.run_s, unseen_friction=cfg.unseen_friction,
                best_mean_reward=b["reward"].tolist(), evaluations=evals)


def _bo_starts(cfg, cells, cell_idx, seed_idx, out):
    """Best 4-D BO point of each run (cell cells[cell_idx[r]], seed seed_idx[r]), from the protocol
    or from the batch phase's q = 1 runs (both laid out cells x cfg.seeds)."""
    path = os.path.join(out, "protocol.json")
    protocol = json.load(open(path)) if os.path.exists(path) else None
    if protocol and protocol["methods"][0].startswith("4d"):
        pcells = [tuple(c) for c in protocol["cells"]]
        best = protocol["best"][protocol["methods"][0]]
        idx = [pcells.index(tuple(cells[c])) * cfg.seeds + s for c, s in zip(cell_idx, seed_idx)]
        return [best["x"][i] for i in idx], [best["reward"][i] for i in idx]
    path = os.path.join(out, "batch.json")
    batch = json.load(open(path)) if os.path.exists(path) else None
    seq = [v for v in batch["variants"] if v["q"] == 1] if batch else []
    if seq and [tuple(c) for c in batch["cells"]] == [tuple(c) for c in cells]:
        idx = [c * cfg.seeds + s for c, s in zip(cell_idx, seed_idx)]
        return [seq[0]["best_x"][i] for i in idx], [seq[0]["best_reward"][i] for i in idx]
    return None, None


def method_once(folder, name, meta, fn):
    """(z, result) of one gradient method: fn() once, its outcome kept in folder/<name>.json, so
    that a phase cut short (each method is one program of all its steps, minutes on the GPU)
    resumes after its last finished method. A file of another `meta` (config, cells, start) is
    refused."""
    path = os.path.join(folder, f"{name}.json")
    if os.path.exists(path):
        with open(path) as f:
            kept = json.load(f)
        if not runlog.same_meta(kept["meta"], json.loads(json.dumps(meta)), config_defaults()):
            raise runlog.CorruptLogError(f"{path}: a result of another configuration; remove it or use --force")
        log(f"  {name}: done already ({path})")
        return jnp.asarray(kept["z"], F64), kept["result"]
    log(f"  {name}: running")
    z, r = fn()
    os.makedirs(folder, exist_ok=True)
    runlog.atomic_write(path, json.dumps(dict(meta=meta, z=np.asarray(z, float).tolist(), result=r)))
    log(f"  {name}: {r['wall_s']:.1f} s")
    return z, r


def phase_gradient(cfg, scene, spec, out):
    """Gradient ascent on the 4-D learned values in log space with optax Adam, at equal episode budgets:
    smoothed (antithetic, 2 * pairs + 1 episodes a step) and exact forward mode through the converged
    solver (float64, 1 episode and 4 tangents a step), both on the study's objective. Hybrid: BO's best point (protocol, 4d:local+logistic) polished by
    smoothed steps."""
    cells, tasks = task_grid(cfg, cfg.batch_surfaces)
    space = search_space("4d")
    lo, hi = space.bounds
    objective = GainObjective(space, spec, mh.RolloutOptions(physics=cfg.physics))
    # runs = cells x cfg.gradient_seeds (the protocol's first seeds: the same keys)
    cell_idx, seed_idx, task_b, keys = runs_for(cfg, cells, tasks, cfg.gradient_seeds)
    x_defaults = jnp.broadcast_to(jnp.asarray(space.project(DEFAULT_GAINS), F64), (len(cell_idx), space.dim))
    _, first, inverse = np.unique(np.asarray(cell_idx), return_index=True, return_inverse=True)
    res = dict(cells=cells, cell_idx=np.asarray(cell_idx).tolist(), seed_idx=np.asarray(seed_idx).tolist(),
               steps=cfg.gradient_steps, pairs=cfg.gradient_pairs, sigma=cfg.gradient_sigma)

    def timed(estimate, sc, x0, rows=None):
        """cfg.gradient_steps Adam steps (`ascent.ascent`) from each x0 on its run's task: one
        program, the scene an argument, not a constant. rows: fly only these runs and give every
        run the path of rows[inverse] (the deterministic exact method: once per cell). Returns (log
        of the last iterate, per run and step at the iterate the step starts from: its reward, E_t
        and failure flag, and the wall time)."""
        t0 = time.perf_counter()
        run = jax.jit(functools.partial(
            ascent.ascent, objective, steps=cfg.gradient_steps, lr=cfg.gradient_lr, estimate=estimate,
            pairs=cfg.gradient_pairs, sigma=cfg.gradient_sigma,
            episode_dtype=jnp.float32 if estimate == "smoothed" else None))
        pick = (lambda a: a) if rows is None else (lambda a: a[rows])
        path = run(sc, pick(x0), jax.tree_util.tree_map(pick, task_b), pick(keys))
        o = jax.tree_util.tree_map(np.asarray, path.obs)
        last = np.asarray(jnp.log(path.last))
        if rows is not None:
            o, last = jax.tree_util.tree_map(lambda a: a[inverse], o), last[inverse]
        return jnp.asarray(last), dict(rewards=o.y.tolist(), tracking_error_m=o.aux["tracking_error_m"].tolist(),
                                       failed=o.failed.tolist(), wall_s=time.perf_counter() - t0)

    done = os.path.join(out, "rounds", "gradient")
    # which methods run is not part of a method's result: a later run with other gradient_methods
    # reuses the kept ones
    meta = dict(config={k: v for k, v in cfg.to_dict().items() if k != "gradient_methods"},
                cells=[list(c) for c in cells])
    last = {}  # each method's last iterate
    if "smoothed" in cfg.gradient_methods:
        last["smoothed"], r = method_once(done, "smoothed", meta, lambda: timed("smoothed", scene, x_defaults))
        res["smoothed"] = dict(episodes_per_step=2 * cfg.gradient_pairs + 1, **r)
    if "exact" in cfg.gradient_methods:
        last["exact"], r = method_once(done, "exact", meta,
                                       lambda: timed("exact", rebuilt_in(scene, jnp.float64), x_defaults, first))
        res["exact"] = dict(episodes_per_step=1, **r)
    # Hybrid: polish BO's best (each run's seed of the protocol's main method on the same cells, or of
    # the batch phase's sequential q = 1 variant when the protocol did not run).
    x0, r0 = _bo_starts(cfg, cells, cell_idx, seed_idx, out) if "hybrid" in cfg.gradient_methods else (None, None)
    if "hybrid" in cfg.gradient_methods and x0 is None:
        log("  hybrid: skipped (no protocol.json of a 4-D method, nor a q = 1 batch result, in the study folder)")
    if x0 is not None:
        last["hybrid"], r = method_once(done, "hybrid", dict(meta, start=np.asarray(x0, float).tolist()),
                                        lambda: timed("smoothed", scene, jnp.asarray(np.asarray(x0), F64)))
        res["hybrid"] = dict(start_reward=r0, start_episodes=cfg.budget, episodes_per_step=2 * cfg.gradient_pairs + 1,
                             **r)
    res["final"] = {}  # the reward and E_t of each method's last iterate
    for name, z in last.items():
        g = np.asarray(space.expand(jnp.clip(jnp.exp(z), lo, hi)))
        mm = evaluate_gains(scene, spec, g, mh.stack_tasks([tasks[i] for i in cell_idx]),
                            learned_mask=space.learned_mask(), physics=cfg.physics)
        res["final"][name] = dict(reward=mm.reward.tolist(), tracking_error_m=mm.tracking_error_m.tolist())
    return res


def phase_cmaes(cfg, scene, spec, out):
    """CMA-ES baseline (pycma, `mjx_hexa.learning.evolution`) on the protocol's runs (cells x seeds,
    the same keys), started at the default gains, one variant per (space, popsize, rounds): e.g.
    10 x 5 = the protocol's 50 episodes, 16 x 41 = its 41 rounds. A phase cut short starts again."""
    from mjx_hexa.learning import evolution

    cells, tasks = task_grid(cfg)
    cell_idx, seed_idx, run_tasks, keys = runs_for(cfg, cells, tasks, cfg.seeds)
    keys = np.asarray(keys)
    res = dict(cells=cells, sigma0=cfg.cmaes_sigma0, variants=[])
    arrays = dict(cell_idx=cell_idx, seed_idx=seed_idx)
    for sp in cfg.cmaes_spaces:
        space = search_space(sp)
        objective = GainObjective(space, spec, mh.RolloutOptions(physics=cfg.physics), cfg.episode_chunk_size)
        x0 = np.clip(space.project(DEFAULT_GAINS), *objective.bounds)
        for popsize, rounds in zip(cfg.cmaes_popsize, cfg.cmaes_rounds):
            name = f"{sp}:cmaes-p{popsize}x{rounds}"
            log(f"cmaes: {name}, {len(cell_idx)} runs x {popsize * rounds} episodes")
            es = evolution.run(evolution.CMAESConfig(popsize, rounds, cfg.cmaes_sigma0), objective, scene,
                               run_tasks, keys, x0, on_round=report_round)
            et = np.asarray(es.history.aux["tracking_error_m"])
            failed = np.asarray(es.history.failed)
            best = np.argmax(np.where(failed, -np.inf, es.history.y), 1)
            r = np.arange(len(best))
            res["variants"].append(dict(
                name=name, space=sp, popsize=popsize, rounds=rounds, episodes=popsize * rounds,
                compile_s=es.compile_s, run_s=es.run_s,
                **best_figures(es.best_y, es.best_x, np.where(failed[r, best], np.nan, et[r, best]), failed)))
            arrays.update(history_arrays(name, y=es.history.y, failed=failed, tracking_error_m=et))
    np.savez_compressed(os.path.join(out, "cmaes.npz"), **arrays)
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", required=True)
    ap.add_argument("--out", default=None, help="default: results/hexarotor/<name>")
    ap.add_argument("--phases", default=",".join(PHASES))
    ap.add_argument("--force", action="store_true", help="re-run phases whose results exist")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a config field (TOML value syntax)")
    ap.add_argument("--partial", action="store_true",
                    help="run nothing: write the results of a phase cut short from its stored rounds "
                         f"(<phase>.partial.json; phases: {', '.join(PARTIAL_PHASES)}), with the config "
                         "and --set of the run that stored them")
    ap.add_argument("--unchecked-replay", action="store_true",
                    help="resume a phase cut short on another backend or GPU model: tell the stored rounds "
                         "as they are instead of checking that each replayed round asks for the logged "
                         "candidates (which differ in the last bits there)")
    args = ap.parse_args(argv)
    _RESUME["check_replay"] = not args.unchecked_replay
    try:
        overrides = dict(parse_override(item, flat=True) for item in args.set)
        phases = [p.strip() for p in args.phases.split(",") if p.strip()]
        for p in phases:
            if p not in PHASES:
                raise ValueError(f"--phases: unknown phase {p!r}; allowed: {list(PHASES)}")
        cfg = load_config(args.config, overrides)
        # before the first computation, where XLA reads XLA_FLAGS (the config computes nothing)
        compile_cache.enable(gpu_fusion_autotuner=cfg.gpu_fusion_autotuner)
        if args.partial:
            bad = [p for p in phases if p not in PARTIAL_PHASES]
            if bad:
                raise ValueError(f"--partial: phases {bad} have no partial results; allowed: {list(PARTIAL_PHASES)}")
            return _write_partial(cfg, phases, args.out or os.path.join(cfg.out_dir, cfg.name))
        out = outdir.prepare(args.out or os.path.join(cfg.out_dir, cfg.name), field="--out")
    except (ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    with open(os.path.join(out, "config.json"), "w") as f:
        # the studies' scenes are make_scene()'s: the default physics, stepped by cfg.physics
        physics = {k: getattr(HexaParams(), k)
                   for k in ("solver_iterations", "motor_dyntype", "solver_ls_iterations")}
        json.dump(dict(cfg.to_dict(), device=runlog.device_info(),
                       physics_record=dict(physics, step=cfg.physics)), f, indent=1)
    try:
        with gp_jax.float64():  # BO and the float64 gradient scene; the MJX episodes stay float32
            return _run_phases(cfg, phases, out, args.force)
    except runlog.CorruptLogError as e:  # stored rounds or results of another configuration
        print(f"error: {e}", file=sys.stderr)
        return 2
    except driver.ReplayMismatch as e:  # stored rounds of another backend (or program)
        print(f"error: {e}; on another backend or GPU model, resume with --unchecked-replay", file=sys.stderr)
        return 2


def _write_partial(cfg, phases, out):
    """`--partial`: <phase>.partial.json from the rounds on disk of each phase (a phase cut short)."""
    if not os.path.isdir(os.path.join(out, "rounds")):
        raise ValueError(f"--out: {out} has no stored rounds (rounds/)")
    spec = episode_spec(cfg)
    for p in phases:
        with gp_jax.float64():
            res = globals()[f"phase_{p}"](cfg, None, spec, out, partial=True)
        if not res["variants"]:
            raise ValueError(f"--partial: {out} holds no stored rounds of the {p} phase of this configuration")
        path = os.path.join(out, f"{p}.partial.json")
        runlog.atomic_write(path, json.dumps(res))
        log(f"{p}: wrote {path}")
    return 0


def _run_phases(cfg, phases, out, force):
    scene, spec = mh.make_scene(), episode_spec(cfg)
    log(f"study {cfg.name!r}, phases {','.join(phases)}, on {runlog.device_info()['device_kind']}, "
        f"results in {out} (live view: {os.path.join(out, 'report.html')})")
    from mjx_hexa.app.report import StudyProgress

    _LIVE[:] = [StudyProgress(out, phases, echo=log)]
    t_all = time.perf_counter()
    for p in phases:
        interrupts.check()  # a safe point between phases
        path = os.path.join(out, f"{p}.json")
        if os.path.exists(path) and not force:
            log(f"{p}: done already ({path}); skipping")
            continue
        if force:
            shutil.rmtree(os.path.join(out, "rounds"), ignore_errors=True)
        _LIVE[0].phase(p)
        log(f"{p}: running (the first round compiles)")
        t0 = time.perf_counter()
        res = globals()[f"phase_{p}"](cfg, scene, spec, out)
        res["phase_wall_s"] = time.perf_counter() - t0
        runlog.atomic_write(path, json.dumps(res))
        log(f"{p}: {res['phase_wall_s']:.1f} s")
    interrupts.check()  # a Ctrl-C during the last phase still ends in exit status 130
    _LIVE.pop().finish()
    log(f"all phases: {time.perf_counter() - t_all:.1f} s")
    return 0


if __name__ == "__main__":
    import shlex

    again = shlex.join(["python", "-m", "experiments.hexarotor.run", *sys.argv[1:]])
    sys.exit(interrupts.run(main, hint=f"finished phases and rounds are kept; run the same command "
                            f"again to resume: {again}", prog="experiments.hexarotor.run",
                            message="interrupt: stopping after the round in flight "
                            "(finished rounds are kept)"))
