"""Physics identities of the geometric impedance controller (SPEC §3)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import mjx_hexa as mh
from mjx_hexa.sim.controller import co_stiffness, skew, spring_energy, spring_wrench, vee


@pytest.fixture(autouse=True, scope="module")
def _float64():
    """The identities are checked in float64 (the controller is dtype-generic; episodes use float32)."""
    with jax.enable_x64(True):
        yield


def _rot(axis_angle):
    return jax.scipy.linalg.expm(skew(jnp.asarray(axis_angle)))


def test_co_stiffness_identity():
    rng = np.random.default_rng(0)
    for _ in range(5):
        k = jnp.asarray(rng.uniform(0.5, 20, 3))
        x = jnp.asarray(rng.normal(size=3))
        g = co_stiffness(k)
        np.testing.assert_allclose(vee(g @ skew(x) + skew(x) @ g), k * x, rtol=1e-12)


def test_small_error_linearisation_is_minus_k():
    rng = np.random.default_rng(1)
    kt, kr = jnp.asarray(rng.uniform(1, 30, 3)), jnp.asarray(rng.uniform(1, 30, 3))
    eps = 1e-5
    p, th = jnp.asarray(rng.normal(size=3)) * eps, jnp.asarray(rng.normal(size=3)) * eps
    torque, force = spring_wrench(_rot(th), p, kt, kr)
    np.testing.assert_allclose(force, -kt * p, rtol=1e-4, atol=1e-12)
    np.testing.assert_allclose(torque, -kr * th, rtol=1e-4, atol=1e-12)


def test_spring_is_conservative_with_its_potential():
    """dV/dt along any body twist (w, v) of E equals -(m . w + f . v), far from the linear regime."""
    rng = np.random.default_rng(2)
    for _ in range(5):
        kt, kr = jnp.asarray(rng.uniform(1, 30, 3)), jnp.asarray(rng.uniform(1, 30, 3))
        r0, p0 = _rot(rng.normal(size=3)), jnp.asarray(rng.normal(size=3))
        w, v = jnp.asarray(rng.normal(size=3)), jnp.asarray(rng.normal(size=3))

        def energy_along(s):
            return spring_energy(r0 @ _rot(w * s), p0 + r0 @ v * s, kt, kr)

        _, dv = jax.jvp(energy_along, (0.0,), (1.0,))
        torque, force = spring_wrench(r0, p0, kt, kr)
        np.testing.assert_allclose(dv, -(torque @ w + force @ v), rtol=1e-9, atol=1e-9)
        assert energy_along(0.0) >= -1e-12  # the potential is bounded below by 0 at the command


def test_gravity_compensation_only_at_rest():
    rot = _rot(jnp.array([0.2, -0.1, 0.3]))
    cmd = jnp.array([1.0, 0.2, 2.0])
    tool = jnp.array([0.7, 0.0, 0.0])
    body = cmd - rot @ tool
    f, t = mh.impedance_wrench(rot, body, jnp.zeros(3), jnp.zeros(3), rot, cmd, jnp.zeros(3),
                               jnp.zeros(3), jnp.ones(3), jnp.ones(3), jnp.ones(3), jnp.ones(3),
                               tool, 1.84, 9.81)
    np.testing.assert_allclose(f, rot.T @ jnp.array([0, 0, 1.84 * 9.81]), atol=1e-12)
    np.testing.assert_allclose(t, 0.0, atol=1e-12)


def test_spring_and_damper_do_not_inject_energy_in_free_motion():
    """Rigid body in C MuJoCo without gravity, driven only by the controller's wrench: the energy
    (kinetic + spring potential) never grows, and with zero damping it is conserved."""
    params = mh.HexaParams(gravity_mps2=0.0, timestep_s=0.0005, tool_mass_kg=0.0)
    model = mh.build_model(params)
    model.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "hexa")
    tool = jnp.array([params.tool_length_m, 0, 0])
    cmd = jnp.array([0.0, 0.0, 1.0]) + tool
    kt, kr, kw, kv = mh.to_physical(jnp.asarray(mh.DEFAULT_GAINS), 1.73, params.airframe_inertia_kgm2)

    from mujoco.mjx._src.math import quat_to_mat

    @jax.jit
    def controller(qpos, qvel, damping_scale):
        rot = quat_to_mat(qpos[3:7])
        f, t = mh.impedance_wrench(rot, qpos[:3], qvel[3:], rot.T @ qvel[:3], jnp.eye(3), cmd,
                                   jnp.zeros(3), jnp.zeros(3), kt, kr, damping_scale * kw,
                                   damping_scale * kv, tool, 1.73, 0.0)
        ee = qpos[:3] + rot @ tool
        v = spring_energy(rot, ee - cmd, kt, kr)
        return rot @ f, rot @ t, v

    for damping_scale, check in ((1.0, "dissipates"), (0.0, "conserves")):
        data = mujoco.MjData(model)
        data.qpos[:3] = [0.05, -0.04, 1.03]
        data.qpos[3:7] = np.asarray(jnp.concatenate([jnp.array([np.cos(0.15)]),
                                                     np.sin(0.15) * jnp.array([0.6, 0.0, 0.8])]))
        data.qvel[:] = [0.1, 0.0, -0.05, 0.2, -0.1, 0.0]
        energies = []
        for _ in range(2000):  # 1 s
            mujoco.mj_forward(model, data)
            mujoco.mj_energyVel(model, data)
            f, t, v = controller(jnp.asarray(data.qpos), jnp.asarray(data.qvel), damping_scale)
            energies.append(float(data.energy[1]) + float(v))
            data.xfrc_applied[bid, :3] = np.asarray(f)
            data.xfrc_applied[bid, 3:] = np.asarray(t)
            mujoco.mj_step(model, data)
        e = np.asarray(energies)
        if check == "dissipates":
            assert np.all(np.diff(e) <= 1e-6 * e[0]), "energy grew under spring + damper"
            assert e[-1] < 0.5 * e[0]
        else:
            assert np.max(np.abs(e - e[0])) < 0.01 * e[0], "spring alone should conserve energy"
