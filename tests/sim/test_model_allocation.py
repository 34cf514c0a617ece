"""The compiled model and its allocation against the geometry of SPEC §1."""

import math

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import mjx_hexa as mh
from mjx_hexa.sim.model import rotor_geometry


def test_model_mass_and_presets():
    m = mh.build_model()
    assert m.nu == 6 and m.na == 6 and m.npair == 1
    np.testing.assert_allclose(m.body_subtreemass[1], 1.84, atol=1e-9)
    assert mh.FRICTION_PRESETS == {"glass": 0.40, "graphite": 0.80, "aluminum": 1.16, "silver": 1.40}
    # Motor lag is a first-order filter with the SPEC time constant, thrust limited to [0, 17.19] N.
    np.testing.assert_allclose(m.actuator_dynprm[:, 0], 0.0182)
    np.testing.assert_allclose(m.actuator_ctrlrange, np.tile([0.0, 17.19], (6, 1)))


def test_allocation_matches_column_formula():
    params = mh.HexaParams()
    a = mh.allocation_matrix(mh.build_model(params))
    pos, axes, spin = rotor_geometry(params)
    expected = np.stack([np.concatenate([axes[i], np.cross(pos[i], axes[i]) + spin[i] * 0.0135 * axes[i]])
                         for i in range(6)], axis=1)
    np.testing.assert_allclose(a, expected, atol=1e-7)
    assert np.linalg.matrix_rank(a) == 6
    assert np.linalg.cond(a) < 50


def test_hover_thrusts_positive_and_inside_limits():
    params = mh.HexaParams()
    a = mh.allocation_matrix(mh.build_model(params))
    hover = np.linalg.solve(a, [0, 0, params.total_mass_kg * params.gravity_mps2, 0, 0, 0])
    expected = params.total_mass_kg * params.gravity_mps2 / (6 * math.cos(params.rotor_tilt_rad))
    np.testing.assert_allclose(hover, expected, rtol=1e-6)  # about 4.41 N each
    assert np.all(hover > 0) and np.all(hover < 0.5 * params.thrust_max_n)


def test_allocate_clips_and_reports_saturation():
    params = mh.HexaParams()
    a_inv = jnp.asarray(np.linalg.inv(mh.allocation_matrix(mh.build_model(params))))
    u, sat = mh.allocate(a_inv, jnp.array([0, 0, 18.0, 0, 0, 0]), params.thrust_max_n)
    assert not bool(sat) and np.all(np.asarray(u) > 0)
    u, sat = mh.allocate(a_inv, jnp.array([0, 0, -5.0, 0, 0, 0]), params.thrust_max_n)  # pull down
    assert bool(sat) and np.all(np.asarray(u) == 0)
    u, sat = mh.allocate(a_inv, jnp.array([0, 0, 500.0, 0, 0, 0]), params.thrust_max_n)
    assert bool(sat) and np.allclose(np.asarray(u), params.thrust_max_n)


def test_site_frames_come_from_compiled_model():
    # Moving the arms changes the allocation: it is read from the compiled model, not hard-coded.
    a1 = mh.allocation_matrix(mh.build_model(mh.HexaParams(arm_length_m=0.34)))
    a2 = mh.allocation_matrix(mh.build_model(mh.HexaParams(arm_length_m=0.30)))
    assert not np.allclose(a1[3:], a2[3:])
    np.testing.assert_allclose(a1[:3], a2[:3], atol=1e-12)


def test_friction_names_and_ranges():
    assert mh.friction_of("silver") == 1.40
    assert mh.friction_of(0.7) == 0.7
    with pytest.raises(ValueError, match="surface"):
        mh.friction_of("rubber")
    with pytest.raises(ValueError, match="friction"):
        mh.friction_of(-0.1)


def test_mjcf_compiles_in_c_mujoco_and_hovers_open_loop():
    # Open loop at the hover thrusts the body barely moves in 0.2 s (the tool's offset mass tilts it
    # slowly; the controller corrects that in closed loop).
    params = mh.HexaParams()
    m = mh.build_model(params)
    d = mujoco.MjData(m)
    a = mh.allocation_matrix(m)
    hover = np.linalg.solve(a, [0, 0, params.total_mass_kg * params.gravity_mps2, 0, 0, 0])
    d.act[:] = hover
    d.ctrl[:] = hover
    for _ in range(100):
        mujoco.mj_step(m, d)
    assert abs(d.qvel[2]) < 0.05
