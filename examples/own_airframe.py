"""Your own drone and path: a 3.3 kg hexarotor with its own rotor layout, a figure-eight on the wall,
a controller told 100 g less than the drone weighs, and 4 gains learned with gp_jax.
  python examples/own_airframe.py [--budget 16] [--n-init 6] [--seed 0]    (docs/own_airframe.md)"""
import argparse, dataclasses, math  # noqa: E401
import jax, jax.numpy as jnp, numpy as np  # noqa: E401
import gp_jax as gj
import mjx_hexa as mh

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
opts, space = mh.RolloutOptions(paths=(path,)), mh.search_space("4d")
def objective(x):  # (k, 4) learned values -> reward (k,), failed (k,), E_t (k,; NaN if failed), reason (k,)
    m = mh.evaluate(scene, np.asarray(space.expand(x)), task, spec, opts, space.learned_mask())
    return (np.asarray(m.reward, np.float64), np.asarray(m.failed), np.asarray(m.tracking_error_m),
            [mh.FAILURE_NAMES[int(r)] for r in m.failure_reason])

config = gj.BOConfig(dims=4, budget=args.budget, n_init=args.n_init, fit_restarts=2, fit_steps=30,
                     num_samples_per_box=64, num_restarts_per_box=1, num_steps=10)
ask, tell = jax.jit(lambda s, k: gj.ask(config, s, k)), jax.jit(lambda s, x, y, f: gj.tell(config, s, x, y, f))
state = gj.init(config, np.stack([np.full(4, 0.5), np.full(4, 50.0)]), jax.random.PRNGKey(args.seed),
                space.project(mh.DEFAULT_GAINS)[None])
x = np.asarray(gj.initial_points(config, state))
state = tell(state, x, *objective(x)[:2])
while int(state.count) < config.budget:
    key, sub = jax.random.split(state.key)
    state = dataclasses.replace(state, key=key)
    x = np.asarray(ask(state, sub))
    state = tell(state, x, *objective(x)[:2])
xb, yb = gj.best_observation(state)
(_, _, e0, r0), (_, _, eb, rb) = (objective(np.asarray(v)[None]) for v in (state.X[0], xb))
say = lambda e, r: f"{100 * e[0]:.2f} cm" if r[0] == "ok" else f"failed ({r[0]})"  # noqa: E731
print(f"E_t default {say(e0, r0)}, learned {say(eb, rb)} (reward {float(state.y[0]):.3f} -> "
      f"{float(yb):.3f}) at " + ", ".join(f"{n} = {v:.2f}" for n, v in zip(space.names, np.asarray(xb))))
