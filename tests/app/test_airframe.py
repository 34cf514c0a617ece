"""Your own airframe: rotor layout, validation with field-named errors, and the controller's model."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_hexa as mh
from mjx_hexa.sim.model import geometric_allocation, rotor_geometry
from mjx_hexa.sim.scene import control_law

AZ = np.radians(np.arange(6) * 60.0)
TILT = np.radians(35.0) * np.array([1, -1] * 3)
SPEC_POS = [tuple(p) for p in rotor_geometry(mh.HexaParams())[0]]
HEAVY = dict(  # the airframe of examples/own_airframe.py
    airframe_mass_kg=3.2, airframe_inertia_kgm2=(0.09, 0.09, 0.16), arm_length_m=0.42,
    thrust_max_n=25.0, motor_time_constant_s=0.025, tool_length_m=0.8,
    rotor_positions_m=[(0.42 * math.cos(a), 0.42 * math.sin(a), 0.03) for a in AZ],
    rotor_axes=[(math.sin(t) * math.sin(a), -math.sin(t) * math.cos(a), math.cos(t))
                for a, t in zip(AZ, TILT)],
    rotor_spins=(1, -1, 1, -1, 1, -1))


@pytest.fixture(scope="module")
def heavy():
    return mh.HexaParams(**HEAVY)


def test_default_layout_is_unchanged_by_the_new_fields():
    a = mh.HexaParams()
    b = mh.HexaParams(rotor_positions_m=None, rotor_axes=None, rotor_spins=None)
    assert a == b and hash(a) == hash(b)
    np.testing.assert_array_equal(mh.allocation_matrix(mh.build_model(a)),
                                  mh.allocation_matrix(mh.build_model(b)))


@pytest.mark.parametrize("params", [mh.HexaParams(), mh.HexaParams(**HEAVY)], ids=["spec", "heavy"])
def test_geometric_allocation_equals_the_compiled_models(params):
    a = mh.allocation_matrix(mh.build_model(params))
    np.testing.assert_allclose(a, geometric_allocation(params), atol=1e-7)
    assert np.linalg.matrix_rank(a) == 6


def test_own_layout_full_rank_and_hover_thrust_matches_mass(heavy):
    a = mh.allocation_matrix(mh.build_model(heavy))
    assert np.linalg.matrix_rank(a) == 6 and np.linalg.cond(a) < 10
    scene = mh.make_scene(heavy)
    hover = np.asarray(scene.hover_thrust, np.float64)
    # The hover thrusts make exactly the weight, upwards, and no torque.
    np.testing.assert_allclose(a @ hover, [0, 0, heavy.total_mass_kg * 9.81, 0, 0, 0], atol=1e-4)
    assert np.all(hover > 0) and np.all(hover < heavy.thrust_max_n)
    # The compiled model carries the airframe: mass, rotor limits, motor lag, layout.
    m = scene.params
    assert m.total_mass_kg == pytest.approx(3.31)
    mj = mh.build_model(heavy)
    np.testing.assert_allclose(mj.body_subtreemass[1], 3.31, atol=1e-9)
    np.testing.assert_allclose(mj.actuator_ctrlrange[:, 1], 25.0)
    np.testing.assert_allclose(mj.actuator_dynprm[:, 0], 0.025)


@pytest.mark.parametrize("over, message", [
    (dict(airframe_mass_kg=-1.0), r"HexaParams\.airframe_mass_kg: allowed a finite number > 0, got -1"),
    (dict(airframe_mass_kg=float("nan")), r"HexaParams\.airframe_mass_kg"),
    (dict(airframe_inertia_kgm2=(0.05, 0.0, 0.09)), r"HexaParams\.airframe_inertia_kgm2: allowed 3 finite"),
    (dict(airframe_inertia_kgm2=(0.01, 0.01, 0.05)), r"HexaParams\.airframe_inertia_kgm2: .*Ixx \+ Iyy >= Izz"),
    (dict(thrust_max_n=0.0), r"HexaParams\.thrust_max_n: allowed a finite number > 0"),
    (dict(airframe_mass_kg=9.0), r"HexaParams\.thrust_max_n: hovering 9\.11 kg needs"),
    (dict(rotor_tilt_rad=0.0), r"HexaParams\.rotor_tilt_rad / arm_length_m: .* rank 4 .*allowed: rank 6"),
    (dict(rotor_tilt_rad=2.0), r"HexaParams\.rotor_tilt_rad: allowed \[0, pi/2\)"),
    (dict(rotor_axes=[(0.0, 0.0, 1.0)] * 6), r"HexaParams\.rotor_axes: the rotor layout's allocation "
                                            r"matrix .* has rank 4"),
    # Rotor 2 moved onto rotor 1 with the same axis and spin: two equal columns.
    (dict(rotor_positions_m=[SPEC_POS[0]] * 2 + SPEC_POS[2:], rotor_spins=(1, 1, 1, -1, -1, 1)),
     r"HexaParams\.rotor_positions_m / rotor_spins: .* has rank 5"),
    (dict(rotor_positions_m=[(0.3, 0.0, 0.0)] * 5), r"HexaParams\.rotor_positions_m: allowed None or 6 finite"),
    (dict(rotor_spins=(1, -1, 1, -1, 1, 0.5)), r"HexaParams\.rotor_spins: allowed \+1 or -1"),
    (dict(rotor_axes=[(0.0, 0.0, 0.0)] + [(0.0, 0.0, 1.0)] * 5), r"HexaParams\.rotor_axes: allowed non-zero"),
    (dict(tool_length_m=0.015), r"HexaParams\.tool_length_m: allowed > 2 \* tool_tip_radius_m"),
])
def test_bad_airframes_get_a_clear_error(over, message):
    with pytest.raises(ValueError, match=message):
        mh.HexaParams(**over)


def test_bad_controller_model_is_refused():
    with pytest.raises(ValueError, match=r"ControllerModel\.mass_kg: allowed a finite number > 0"):
        mh.ControllerModel(mass_kg=-2.0)
    with pytest.raises(ValueError, match=r"ControllerModel\.inertia_kgm2: allowed 3 finite numbers"):
        mh.ControllerModel(inertia_kgm2=(0.1, 0.1))


def _wrench_force(scene, mass_kg=None):
    """Body z force (N) the controller asks for at rest on the command (level, no error)."""
    a = mh.allocation_matrix(mh.build_model(scene.params))
    kphys = mh.to_physical(jnp.asarray(mh.DEFAULT_GAINS, jnp.float32), scene.controller_mass_kg,
                           scene.controller_inertia_kgm2)
    qpos = jnp.array([0.3, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0], jnp.float32)
    tip = jnp.array([0.3 + scene.params.tool_length_m, 0.0, 2.0], jnp.float32)
    with jax.enable_x64(False):
        thrust, sat = jax.jit(lambda q: control_law(scene, kphys, q, jnp.zeros(6, jnp.float32), tip,
                                                    jnp.zeros(3, jnp.float32)))(qpos)
    return float((a @ np.asarray(thrust, np.float64))[2]), bool(sat)


def test_controller_model_defaults_to_the_airframe_and_sets_gravity_compensation(heavy):
    sim = mh.make_scene(heavy)
    same = mh.make_scene(heavy, controller=mh.ControllerModel(mass_kg=heavy.total_mass_kg,
                                                              inertia_kgm2=heavy.airframe_inertia_kgm2))
    assert sim.controller_mass_kg == heavy.total_mass_kg  # the default is the airframe's, exactly
    assert sim.controller_inertia_kgm2 == heavy.airframe_inertia_kgm2
    f_sim, _ = _wrench_force(sim)
    f_same, _ = _wrench_force(same)
    assert f_sim == f_same  # bit-identical
    np.testing.assert_allclose(f_sim, heavy.total_mass_kg * 9.81, rtol=1e-5)
    # A controller told 100 g less compensates 0.1 kg x g less; the simulated drone is unchanged.
    light = mh.make_scene(heavy, controller=mh.ControllerModel(mass_kg=heavy.total_mass_kg - 0.1))
    f_light, _ = _wrench_force(light)
    np.testing.assert_allclose(f_sim - f_light, 0.1 * 9.81, rtol=1e-4)
    np.testing.assert_array_equal(np.asarray(light.hover_thrust), np.asarray(sim.hover_thrust))
    assert light.params == sim.params
