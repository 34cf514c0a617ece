"""Learn 4 impedance gains (Kt_xx, Kt_yy=Kt_zz, Kv_x, Kv_y=Kv_z) on a short task with the Python API:
the batched MJX rollout as the objective, gp_jax's ask / tell as the BO loop.

  python examples/learn_4_gains.py [--budget 20] [--n-init 6] [--seed 0]
"""

import argparse
import dataclasses

import jax
import numpy as np

import gp_jax as gj
import mjx_hexa as mh

ap = argparse.ArgumentParser()
ap.add_argument("--budget", type=int, default=20)
ap.add_argument("--n-init", type=int, default=6)
ap.add_argument("--seed", type=int, default=0)
args = ap.parse_args()

scene = mh.make_scene()
task = mh.make_task("circle", "glass", preset="fast", radius_m=0.05, speed_mps=0.5)
spec = mh.spec_for(task, phases="fast", settle_s=0.2, ramp_s=0.2, hold_s=0.1)
space = mh.search_space("4d")
mask = np.isin(np.arange(12), [c for cols in space.columns for c in cols])

def objective(x):  # x: (k, 4) learned values -> reward (k,), failed (k,)
    m = mh.evaluate(scene, np.asarray(space.expand(x)), task, spec, learned_mask=mask)
    return np.asarray(m.reward, np.float64), np.asarray(m.failed)

config = gj.BOConfig(dims=4, budget=args.budget, n_init=args.n_init, optimizer="local",
                     conditioning="logistic", fit_restarts=2, fit_steps=30, num_samples_per_box=64,
                     num_restarts_per_box=1, num_steps=10)
ask, tell = jax.jit(lambda s, k: gj.ask(config, s, k)), jax.jit(lambda s, x, y, f: gj.tell(config, s, x, y, f))
bounds = np.stack([np.full(4, 0.5), np.full(4, 25.0)])
state = gj.init(config, bounds, jax.random.PRNGKey(args.seed), space.project(mh.DEFAULT_GAINS)[None])
x = np.asarray(gj.initial_points(config, state))
state = tell(state, x, *objective(x))
while int(state.count) < config.budget:
    key, sub = jax.random.split(state.key)
    state = dataclasses.replace(state, key=key)
    x = np.asarray(ask(state, sub))
    state = tell(state, x, *objective(x))
x_best, y_best = gj.best_observation(state)
print(f"default gains reward {float(state.y[0]):.3f}; best of {int(state.count)}: {float(y_best):.3f} at "
      + ", ".join(f"{n} = {v:.2f}" for n, v in zip(space.names, np.asarray(x_best))))
