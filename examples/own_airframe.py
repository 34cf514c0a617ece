"""Your own drone and path: a 3.3 kg hexarotor with its own rotor layout, a figure-eight on the wall,
a controller told 100 g less than the drone weighs, and 4 gains learned with gp_jax.
  python examples/own_airframe.py [--budget 16] [--n-init 6] [--seed 0]    (docs/own_airframe.md)"""
import argparse, dataclasses, math  # noqa: E401
import jax, jax.numpy as jnp, numpy as np  # noqa: E401
import gp_jax as gj
import mjx_hexa as mh
from mjx_hexa import learning

ap = argparse.ArgumentParser()
for flag, default in (("--budget", 16), ("--n-init", 6), ("--seed", 0)):
    ap.add_argument(flag, type=int, default=default)
args = ap.parse_args()
az, tilt = np.radians(np.arange(6) * 60.0), np.radians(35.0) * np.array([1, -1] * 3)  # tilted about each arm
params = mh.HexaParams(airframe_mass_kg=3.2, airframe_inertia_kgm2=(0.09, 0.09, 0.16), arm_length_m=0.42,
                       thrust_max_n=25.0, motor_time_constant_s=0.025, tool_length_m=0.8,
                       rotor_positions_m=[(0.42 * math.cos(a), 0.42 * math.sin(a), 0.03) for a in az],
                       rotor_axes=[(math.sin(t) * math.sin(a), -math.sin(t) * math.cos(a), math.cos(t))
                                   for a, t in zip(az, tilt)], rotor_spins=(1, -1, 1, -1, 1, -1))
scene = mh.make_scene(params, controller=mh.ControllerModel(mass_kg=params.total_mass_kg - 0.1))  # 100 g unknown
def eight(t, task, wall_x_m):  # figure-eight of half width r at about speed v: (position, velocity)
    w, r, v = task.speed_mps / task.radius_m, task.radius_m, task.speed_mps
    return (jnp.stack([jnp.full_like(t, wall_x_m), task.center_y_m + r * jnp.sin(w * t),
                       task.center_z_m + 0.5 * r * jnp.sin(2 * w * t)]),
            jnp.stack([0.0 * t, v * jnp.cos(w * t), v * jnp.cos(2 * w * t)]))
path = mh.Path("figure8", eight, lambda task: 2 * jnp.pi * task.radius_m / task.speed_mps)
task = mh.make_task("figure8", "graphite", preset="fast", radius_m=0.08, speed_mps=0.4, shapes=("figure8",))
spec = mh.spec_for(task, paths=(path,), phases="fast", settle_s=0.3, ramp_s=0.3, hold_s=0.2)
space = dataclasses.replace(mh.search_space("4d"), bounds=(0.5, 50.0))
objective = learning.GainObjective(space, spec, mh.RolloutOptions(paths=(path,)))  # x -> reward, failed, ...
config = gj.BOConfig(dims=4, budget=args.budget, n_init=args.n_init, fit_restarts=2, fit_steps=30,
                     num_samples_per_box=64, num_restarts_per_box=1, num_steps=10)
default = tuple(map(tuple, space.project(mh.DEFAULT_GAINS)[None]))  # the first initial point
method = learning.Method("4d", config, objective, initial_points=default)
result = learning.run([method], scene, mh.broadcast_task(task, 1), jax.random.PRNGKey(args.seed)[None])
X, y, seen = (np.asarray(a[0]) for a in (result.states[0].X, result.states[0].y, result.states[0].mask))
xb, yb = X[np.argmax(np.where(seen, y, -np.inf))], np.max(np.where(seen, y, -np.inf))
def measure(x):  # E_t (m; NaN if failed) and the failure reason of the gains x, simulated again
    m = mh.evaluate(scene, np.asarray(space.expand(x))[None], task, spec, objective.options, space.learned_mask())
    return float(m.tracking_error_m[0]), mh.FAILURE_NAMES[int(m.failure_reason[0])]
say = lambda e, r: f"{100 * e:.2f} cm" if r == "ok" else f"failed ({r})"  # noqa: E731
print(f"E_t default {say(*measure(X[0]))}, learned {say(*measure(xb))} (reward {float(y[0]):.3f} -> "
      f"{float(yb):.3f}) at " + ", ".join(f"{n} = {v:.2f}" for n, v in zip(space.names, xb)))
