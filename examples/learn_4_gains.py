"""Learn 4 impedance gains (Kt_xx, Kt_yy=Kt_zz, Kv_x, Kv_y=Kv_z) on a short task with the Python API:
the learning objective (one MJX episode per candidate) and the BO driver (one jitted round a step).

  python examples/learn_4_gains.py [--budget 20] [--n-init 6] [--seed 0]
"""

import argparse
import dataclasses

import jax
import numpy as np

import gp_jax as gj
import mjx_hexa as mh
from mjx_hexa import learning

ap = argparse.ArgumentParser()
ap.add_argument("--budget", type=int, default=20)
ap.add_argument("--n-init", type=int, default=6)
ap.add_argument("--seed", type=int, default=0)
args = ap.parse_args()

scene = mh.make_scene()
task = mh.make_task("circle", "glass", preset="fast", radius_m=0.05, speed_mps=0.5)
spec = mh.spec_for(task, phases="fast", settle_s=0.2, ramp_s=0.2, hold_s=0.1)
space = dataclasses.replace(mh.search_space("4d"), bounds=(0.5, 25.0))
objective = learning.GainObjective(space, spec)  # x (runs, k, 4) -> reward, failed, metrics
config = gj.BOConfig(dims=4, budget=args.budget, n_init=args.n_init, optimizer="local",
                     conditioning="logistic", fit_restarts=2, fit_steps=30, num_raw_samples=256,
                     num_restarts=4, num_samples_per_box=64, num_restarts_per_box=1, num_steps=10)
default = tuple(map(tuple, space.project(mh.DEFAULT_GAINS)[None]))  # the first initial point
method = learning.Method("4d", config, objective, initial_points=default)
result = learning.run([method], scene, mh.broadcast_task(task, 1), jax.random.PRNGKey(args.seed)[None],
                      on_round=lambda r: print(f"round {r.index}: best so far "
                                               f"{np.max(r.states[0].y[0][:int(r.states[0].count[0])]):.6f}"))
state = jax.tree_util.tree_map(lambda a: a[0], result.states[0])
i = int(np.argmax(np.where(state.mask, state.y, -np.inf)))
x_best = state.X[i]
print(f"default gains reward {state.y[0]:.6f}; best of {int(state.count)}: {state.y[i]:.6f} at "
      + ", ".join(f"{n} = {v:.2f}" for n, v in zip(space.names, x_best)))
# The objective's reward is the simulator's: simulating the best gains again gives it back.
m = mh.evaluate(scene, np.asarray(space.expand(x_best))[None], task, spec, learned_mask=space.learned_mask())
print(f"best gains simulated again: reward {float(m.reward[0]):.6f}, E_t {100 * float(m.tracking_error_m[0]):.2f} cm")
