"""The small algebra's two forms (`mjx_hexa/sim/small.py`): the elementwise one the GPU runs equals
the jnp one the CPU runs, function by function (through the fused step: test_fast_paths); the
GPU's lowering of an episode holds no dot, gather or scatter."""

import collections
import importlib
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_hexa as mh
from mjx_hexa.sim import small


def _both(fn, *args):
    """fn traced and run under each forced form (forced_forms clears JAX's caches, so the second
    form is traced anew)."""
    out = []
    for forms in small.FORMS:
        with small.forced_forms(forms):
            out.append(jax.jit(lambda *a: fn(*a))(*args))
    return out


def test_forced_forms_are_not_reused_across_forms():
    """The form is read at trace time: a function traced in one form must not be served from the
    trace cache in the other (the jnp sum lowers to a reduce, the elementwise one to adds)."""
    x = jnp.ones((2, 3))
    texts = {}
    for forms in small.FORMS:
        with small.forced_forms(forms):
            texts[forms] = jax.jit(small.total).lower(x).as_text()
    assert "reduce" in texts["jnp"] and "reduce" not in texts["elementwise"]


@pytest.mark.parametrize("name, shapes", [
    ("total", [(5, 4)]), ("dot", [(4, 1, 6), (1, 4, 6)]), ("mv", [(6, 6), (6,)]), ("mv", [(3, 3), (7, 3)]),
    ("mtv", [(4, 6), (4,)]), ("mm", [(3, 3), (3, 3)]), ("mm", [(2, 4, 3), (2, 3, 5)]),
])
def test_elementwise_forms_equal_the_jnp_forms(name, shapes):
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        args = [jnp.asarray(rng.normal(size=s)) for s in shapes]
        ew, ref = _both(getattr(small, name), *args)
        np.testing.assert_allclose(np.asarray(ew), np.asarray(ref), rtol=1e-13, atol=1e-13)
        numpy_ref = {"total": lambda x: x.sum(-1), "dot": lambda a, b: (a * b).sum(-1),
                     "mv": lambda m, v: (m * v[..., None, :]).sum(-1), "mtv": lambda m, v: m.T @ v,
                     "mm": lambda a, b: a @ b}[name]
        np.testing.assert_allclose(np.asarray(ew), numpy_ref(*[np.asarray(a) for a in args]), rtol=1e-12,
                                   atol=1e-12)


def test_norm_is_mjx_norm_with_zero_gradient_at_zero():
    from mujoco.mjx._src import math as mjx_math

    with jax.enable_x64(True):
        for x in (jnp.array([3.0, -4.0, 12.0]), jnp.zeros(3), jnp.array([1e-9, -1e-9, 0.0]),
                  jnp.array([1e-9, 2e-8, 0.0])):
            ew, ref = _both(small.norm, x)
            assert float(ew) == pytest.approx(float(mjx_math.norm(x)), rel=1e-15, abs=0)
            assert float(ref) == pytest.approx(float(mjx_math.norm(x)), rel=1e-15, abs=0)
        for forms in small.FORMS:
            with small.forced_forms(forms):
                g = jax.jit(jax.grad(small.norm))(jnp.zeros(3))
            np.testing.assert_array_equal(np.asarray(g), 0.0)


def test_any_select_and_argmin_row_keep_jnp_semantics():
    x = jnp.array([[False, False, True], [False, False, False]])
    ew, ref = _both(small.any_, x)
    np.testing.assert_array_equal(np.asarray(ew), [True, False])
    np.testing.assert_array_equal(np.asarray(ref), [True, False])
    options = [(jnp.float32(10.0 * i), jnp.full(2, i, jnp.int32)) for i in range(5)]
    for index, want in ((0, 0), (3, 3), (4, 4), (7, 4), (-2, 0)):  # out of range: clamped
        for got in _both(lambda i: small.select(i, options), jnp.int32(index)):
            assert float(got[0]) == 10.0 * want and np.asarray(got[1]).tolist() == [want, want]
    rows = jnp.arange(8.0).reshape(4, 2)
    # a tie: the first least row; a NaN: the first NaN, as jnp.argmin
    for cost, want in (([3.0, 1.0, 2.0, 1.0], 1), ([1.0, np.nan, 0.5, np.nan], 1), ([np.nan, 0.0, 1.0, 2.0], 0)):
        for got in _both(small.argmin_row, jnp.array(cost), rows):
            np.testing.assert_array_equal(np.asarray(got), np.asarray(rows[want]))


def test_batched_norm_tests_each_row_for_zero_and_cross_is_the_cross_product():
    with jax.enable_x64(True):
        x = jnp.array([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0], [1e-9, 0.0, 0.0]])
        for got in _both(small.norm, x):
            np.testing.assert_allclose(np.asarray(got), [0.0, 5.0, 0.0], rtol=1e-15)
        a, b = np.random.default_rng(4).normal(size=(2, 5, 3))
        np.testing.assert_allclose(np.asarray(small.cross(jnp.asarray(a), jnp.asarray(b))), np.cross(a, b),
                                   rtol=1e-13, atol=1e-14)


def test_quat_integrate_equals_mjx():
    from mujoco.mjx._src import math as mjx_math

    rng = np.random.default_rng(1)
    with jax.enable_x64(True):
        for w in (rng.normal(size=3), np.zeros(3), np.array([1e-9, 0.0, -1e-9])):
            q = rng.normal(size=4)
            q = jnp.asarray(q / np.linalg.norm(q))
            ref = mjx_math.quat_integrate(q, jnp.asarray(w), 0.002)
            for got in _both(small.quat_integrate, q, jnp.asarray(w), 0.002):
                np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=1e-14, atol=1e-15)


def test_quat_to_mat_equals_mjx_also_for_an_unnormalised_quaternion():
    from mujoco.mjx._src import math as mjx_math

    rng = np.random.default_rng(2)
    with jax.enable_x64(True):
        for q in (rng.normal(size=4), np.array([1.0, 0, 0, 0]), 1.7 * rng.normal(size=4)):
            ref = mjx_math.quat_to_mat(jnp.asarray(q))
            for got in _both(small.quat_to_mat, jnp.asarray(q)):
                np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=1e-14, atol=1e-14)
    with small.forced_forms("elementwise"):  # a float32 quaternion stays float32 in a float64 program
        with jax.enable_x64(True):
            assert jax.jit(small.quat_to_mat)(jnp.ones(4, jnp.float32)).dtype == jnp.float32


def test_forced_forms_rejects_unknown_form():
    with pytest.raises(ValueError, match="forms: must be one of"):
        with small.forced_forms("dots"):
            pass


def test_the_gpu_lowering_of_a_fused_episode_has_no_dot_gather_or_scatter():
    """What the GPU compiles: the episode lowered for "cuda" (on this CPU, no GPU needed) has the
    elementwise forms, with no dot, gather or scatter, each its own GPU kernel; the CPU's lowering
    keeps the jnp forms (its dots)."""
    rollout = importlib.import_module("mjx_hexa.sim.rollout")
    scene = mh.make_scene()
    task = jax.tree_util.tree_map(jnp.asarray, mh.make_task("square", "glass"))
    spec = mh.EpisodeSpec(trace_s=1.0, partial_trace=True)
    ones = jnp.ones(12, jnp.float32)
    traced = rollout._episode.trace(scene, ones, task, ones, spec, mh.RolloutOptions(physics="fused"))
    ops = {p: collections.Counter(re.findall(r"stablehlo\.(\w+)", traced.lower(lowering_platforms=(p,)).as_text()))
           for p in ("cpu", "cuda")}
    assert ops["cuda"]["dot_general"] == ops["cuda"]["gather"] == ops["cuda"]["scatter"] == 0
    assert ops["cpu"]["dot_general"] > 0


def test_the_gpu_lowering_of_the_failure_checks_has_no_reduction():
    """failure_reason runs in every step: its norms, finiteness test and first-true-check pick are
    selects and sums of slices on the GPU (jnp.select would find the check with an argmax)."""
    from mjx_hexa.sim import failure

    spec, params = mh.EpisodeSpec(trace_s=1.0, partial_trace=True), mh.HexaParams()
    fn = jax.jit(lambda q, v, rot, tip, cmd, lost, sat: failure.failure_reason(spec, params, q, v, rot, tip, cmd,
                                                                                lost, sat))
    args = (jnp.ones(7), jnp.ones(6), jnp.eye(3), jnp.ones(3), jnp.zeros(3), jnp.bool_(False), jnp.bool_(True))
    text = fn.trace(*args).lower(lowering_platforms=("cuda",)).as_text()
    assert "stablehlo.reduce" not in text and "argmax" not in text
    assert int(fn(*args)) == failure.DIVERGED  # |tip - cmd| = 1.7 m: diverged comes before saturation
    assert int(fn(jnp.full(7, jnp.nan), *args[1:])) == failure.NONFINITE
