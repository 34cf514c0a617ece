"""Run the random-function grid: one jitted, vmapped gp_jax.run_bo computation per cell.

python -m experiments.random_functions.run --config experiments/random_functions/small.toml
Writes results/random_functions/<name>/{config.json, cells/*.npz|json, aggregate.csv, summary.json};
cells whose files exist are skipped (resumable).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import gp_jax
from gp_jax import bo
from gp_jax import design as gdesign
from mjx_hexa.app import compile_cache
from mjx_hexa.learning.runlog import device_info

from . import config as cfgm
from . import functions as fns
from . import results as res

DEFAULT_ROOT = Path("results/random_functions")


def run_metrics(bcfg: bo.BOConfig, state: bo.BOState) -> dict:
    """Per-run metrics: y (budget,) as observed, y_n^+ (budget,), safety figures."""
    y = state.y
    bo_phase = jnp.arange(bcfg.budget) >= bcfg.n_init
    return {
        "y": y,
        "best_so_far": bo.best_so_far(state),
        "mean_seen": bo.mean_seen(state),
        "worst_seen": bo.worst_seen(state),
        # the same over the points BO chose (the initial design is shared by every setting)
        "mean_seen_bo": jnp.sum(jnp.where(bo_phase, y, 0.0)) / jnp.maximum(jnp.sum(bo_phase), 1),
        "worst_seen_bo": jnp.min(jnp.where(bo_phase, y, jnp.inf)),
    }


def make_cell_fn(bcfg: bo.BOConfig):
    """Unjitted (hills (R, ...), keys (R, 2), params (R,), X0 (R, n_init, d)) -> metrics (R, ...)."""
    bounds = fns.unit_bounds(bcfg.dims)

    def one(h, key, param, X0):
        state = bo.run_bo(bcfg, fns.as_objective(h), bounds, key, initial_points=X0, acq_param=param)
        return run_metrics(bcfg, state)

    return jax.vmap(one)


def function_keys(seed: int, dims: int):
    """(function key, BO run key, design key) of a dimension, shared by all its cells."""
    root = jax.random.PRNGKey(seed)
    return tuple(jax.random.fold_in(jax.random.fold_in(root, j), dims) for j in range(3))


def sample_hills(cfg: cfgm.StudyConfig, dims: int) -> fns.Hills:
    """The study's functions of a dimension, the same in every cell."""
    return fns.sample_batch(function_keys(cfg.seed, dims)[0], dims, cfg.num_functions, cfg.family)


def per_function_keys(key, num_functions: int):
    """Key of function i: the same in every cell, so every setting sees the same init."""
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(num_functions))


def initial_designs(seed: int, dims: int, n_init: int, design: str, num_functions: int):
    """Initial points of every function: (F, n_init, d), identical across cells and settings."""
    keys = per_function_keys(function_keys(seed, dims)[2], num_functions)
    unit = fns.unit_bounds(dims)
    return jax.vmap(lambda k: gdesign.initial_design(k, design, n_init, unit))(keys)


def plan_calls(num_runs: int, max_runs: int) -> tuple[int, int]:
    """(number of calls, runs per call): equal-sized calls (the last padded) of <= max_runs."""
    calls = -(-num_runs // max_runs)
    return calls, -(-num_runs // calls)


def run_cell(cfg: cfgm.StudyConfig, cell: cfgm.Cell, hills: fns.Hills,
             compile_only: bool = False) -> tuple[dict, dict]:
    """Run every (variant, function) pair of a cell. Returns (arrays (V, F, ...), timing).

    compile_only: stop after compiling (arrays empty, timing holds compile_s only)."""
    V, F = len(cell.variants), cfg.num_functions
    R = V * F
    bcfg = cfg.bo_config(cell)
    keys = per_function_keys(function_keys(cfg.seed, cell.dims)[1], F)
    X0 = {d: initial_designs(cfg.seed, cell.dims, cell.n_init, d, F) for d in set(cell.designs)}
    # Flatten (V, F) -> R runs, variant-major.
    rk = jnp.tile(keys, (V, 1))
    rp = jnp.repeat(jnp.asarray(cell.params, jnp.float64), F)
    rx = jnp.concatenate([X0[d] for d in cell.designs])
    rh = jax.tree_util.tree_map(lambda a: jnp.tile(a, (V,) + (1,) * (a.ndim - 1)), hills)
    args = (rh, rk, rp, rx)
    calls, per_call = plan_calls(R, cfg.max_runs_per_call)
    pad = calls * per_call - R
    if pad:  # repeat run 0; the copies are dropped below
        args = jax.tree_util.tree_map(lambda a: jnp.concatenate([a, jnp.repeat(a[:1], pad, 0)]), args)

    def sl(i):
        return jax.tree_util.tree_map(lambda a: a[i * per_call:(i + 1) * per_call], args)

    t0 = time.perf_counter()
    compiled = jax.jit(make_cell_fn(bcfg)).lower(*sl(0)).compile()
    timing = {"compile_s": time.perf_counter() - t0, "num_runs": R, "calls": calls, "runs_per_call": per_call}
    if compile_only:
        return {}, timing
    t1 = time.perf_counter()
    outs = [jax.tree_util.tree_map(np.asarray, jax.block_until_ready(compiled(*sl(i)))) for i in range(calls)]
    t_run = time.perf_counter() - t1
    arrays = {
        k: np.concatenate([o[k] for o in outs])[:R].reshape((V, F) + outs[0][k].shape[1:]).astype(np.float32)
        for k in outs[0]
    }
    # vmapped runs share one computation: per-run time is amortised over the cell
    timing.update(run_s=t_run, total_s=timing["compile_s"] + t_run, seconds_per_run=t_run / R)
    return arrays, timing


def run_study(cfg: cfgm.StudyConfig, out_dir, only_dims=None, max_minutes=None, log=print) -> dict:
    """Run (or resume) every cell; write per-cell files, aggregate.csv and summary.json."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    conf_path = out_dir / "config.json"
    resolved = cfg.to_dict()
    if conf_path.exists() and json.loads(conf_path.read_text()) != json.loads(json.dumps(resolved)):
        raise ValueError(f"{out_dir} holds results of a different config: use another name or a new folder")
    conf_path.write_text(json.dumps(resolved, indent=1))
    max_minutes = max_minutes if max_minutes is not None else cfg.max_minutes
    cells = [c for c in cfg.cells() if only_dims is None or c.dims in only_dims]
    hills = functools.cache(lambda dims: sample_hills(cfg, dims))
    t_start = time.perf_counter()
    last_cell_s = 0.0
    done, skipped, ran = [], [], []
    for i, cell in enumerate(cells):
        tag = f"[{i + 1}/{len(cells)}] {cell.name}"
        if res.cell_done(out_dir, cell.name):
            done.append(cell.name)
            log(f"{tag}: exists, skipped")
            continue
        elapsed = time.perf_counter() - t_start
        if max_minutes is not None and elapsed + last_cell_s > 60.0 * max_minutes:
            skipped.append(cell.name)
            log(f"{tag}: not started (time limit {max_minutes} min; elapsed {elapsed:.0f} s)")
            continue
        arrays, timing = run_cell(cfg, cell, hills(cell.dims))
        last_cell_s = timing["total_s"]
        meta = {"cell": dataclasses.asdict(cell), "name": cell.name, "seed": cfg.seed,
                "config": resolved, "timing": timing, "device": device_info()}
        res.write_cell(out_dir, cell.name, arrays, meta)
        ran.append(cell.name)
        y50 = arrays["best_so_far"][:, :, -1].mean(1)
        log(f"{tag}: {timing['total_s']:.1f} s (compile {timing['compile_s']:.1f} s, "
            f"{timing['num_runs']} runs), mean y{cfg.budget}+ "
            + " ".join(f"{p:g}/{d}={v:.3f}" for (p, d), v in zip(cell.variants, y50)))
    wall = time.perf_counter() - t_start
    all_cells = res.load_cells(out_dir)
    res.write_csv(out_dir / "aggregate.csv", res.aggregate_rows(all_cells))
    summary = {
        "name": cfg.name, "seed": cfg.seed, "wall_s_this_invocation": wall,
        "cells_total": len(cells), "cells_ran": len(ran), "cells_existing": len(done),
        "cells_not_started": skipped, "only_dims": list(only_dims) if only_dims else None,
        "max_minutes": max_minutes,
        "per_cell_s": {c["name"]: c["timing"]["total_s"] for c in all_cells},
        "sum_cell_s": sum(c["timing"]["total_s"] for c in all_cells),
        "device": device_info(), "argv": sys.argv,
    }
    # Keep the history of invocations (a resumed grid has several).
    hist_path = out_dir / "summary.json"
    history = json.loads(hist_path.read_text()).get("invocations", []) if hist_path.exists() else []
    history.append({k: summary[k] for k in ("wall_s_this_invocation", "cells_ran", "only_dims", "device")})
    summary["invocations"] = history
    hist_path.write_text(json.dumps(summary, indent=1))
    log(f"grid done: {len(ran)} cells ran, {len(done)} existed, {len(skipped)} not started; "
        f"wall {wall:.1f} s -> {out_dir}")
    return summary


def compile_times(cfg: cfgm.StudyConfig, only_dims=None, log=print) -> list[dict]:
    """Compile every cell (as `run_study` would) without running it or writing anything; a quick
    way to see whether a backend compiles a dimension's cells in reasonable time."""
    out, hills = [], functools.cache(lambda dims: sample_hills(cfg, dims))
    for cell in (c for c in cfg.cells() if only_dims is None or c.dims in only_dims):
        _, timing = run_cell(cfg, cell, hills(cell.dims), compile_only=True)
        out.append({"cell": cell.name, **timing, "device": device_info()["device_kind"]})
        log(json.dumps(out[-1]))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--config", required=True, help="TOML study config")
    ap.add_argument("--out", default=None, help="results folder (default results/random_functions/<name>)")
    ap.add_argument("--only-dims", default=None, help="comma-separated dims to run, e.g. 1,2,3,4,5")
    ap.add_argument("--max-minutes", type=float, default=None,
                    help="do not start a cell that would end past this wall time (overrides config)")
    ap.add_argument("--num-functions", type=int, default=None, help="override num_functions")
    ap.add_argument("--compile-only", action="store_true",
                    help="only compile each cell and print its compile time (writes nothing)")
    args = ap.parse_args(argv)
    compile_cache.enable(gpu_fusion_autotuner=False)  # the d = 12 cells' GPU compile (compile_cache)
    cfg = cfgm.load(args.config, num_functions=args.num_functions)
    only = tuple(int(x) for x in args.only_dims.split(",")) if args.only_dims else None
    out = Path(args.out) if args.out else DEFAULT_ROOT / cfg.name
    with gp_jax.float64():  # the grid is BO on float64 functions
        if args.compile_only:
            return compile_times(cfg, only, log=lambda s: print(s, flush=True))
        print(f"config {args.config} -> {out}; devices {jax.devices()}", flush=True)
        run_study(cfg, out, only_dims=only, max_minutes=args.max_minutes, log=lambda s: print(s, flush=True))


if __name__ == "__main__":
    main()
