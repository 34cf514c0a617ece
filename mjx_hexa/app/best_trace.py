"""Record the episode of a learn run's best gains (tool path, command, contact force) for its report."""

from __future__ import annotations

import json
import os

import numpy as np

from ..sim.evaluation import evaluate_in_chunks
from ..sim.rollout import RolloutOptions
from ..sim.scene import make_scene
from . import learn as L
from .rundir import BEST_TRACE

RECORD_EVERY = 10  # control steps between recorded samples (50 Hz at 500 Hz control)


def record_best_trace(run_dir: str, scene=None, record_every: int = RECORD_EVERY) -> str:
    """Re-simulate the best gains of a finished run with tracing on; writes RUN_DIR/best_trace.npz.

    Args:
      run_dir: a finished learn run (result.json and config.json present).
      scene: the Scene the run simulated (default: `make_scene()`, what `mjx-hexa learn` uses).
    Returns:
      the path written. The arrays: time_s (K,), tool_pos, surface_pos (K, 3), contact_force_n,
      tracing (K,), gains (12,), and the re-simulated reward and tracking_error_m.
    """
    with open(os.path.join(run_dir, "result.json"), encoding="utf-8") as f:
        result = json.load(f)
    with open(os.path.join(run_dir, "config.json"), encoding="utf-8") as f:
        cfg = json.load(f)
    task = L.build_task(cfg)
    spec = L.build_spec(cfg, task, record_every=record_every)
    mask = L.build_space(cfg).learned_mask()
    gains = np.asarray(result["best_gains"], np.float64)[None]
    scene = make_scene() if scene is None else scene
    # the run's physics step (a run logged before [evaluate] physics existed used mjx.step)
    physics = cfg.get("evaluate", {}).get("physics", "mjx")
    m = evaluate_in_chunks(scene, gains, task, spec, RolloutOptions(physics=physics), mask, chunk_size=1)
    tr = {k: np.asarray(v)[0] for k, v in m.trace.items()}
    path = os.path.join(run_dir, BEST_TRACE)
    tmp = path + ".tmp.npz"
    np.savez_compressed(tmp, time_s=tr["time_s"].astype(np.float32),
                        tool_pos=tr["tool_pos"].astype(np.float32),
                        surface_pos=tr["surface_pos"].astype(np.float32),
                        contact_force_n=tr["contact_force_n"].astype(np.float32),
                        tracing=tr["tracing"].astype(bool), gains=gains[0],
                        reward=np.float64(m.reward[0]),
                        tracking_error_m=np.float64(m.tracking_error_m[0]),
                        evaluation=np.int64(result["best_index"]))
    os.replace(tmp, path)
    return path
