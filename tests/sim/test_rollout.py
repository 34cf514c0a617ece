"""Closed-loop physics of batched episodes, failure flags, recompilation and bad input."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_hexa as mh
from mjx_hexa.sim import failure
from mjx_hexa.sim.evaluation import _compiled_evaluate

DESTABILISING = np.array([6, 6, 6, 50, 50, 50, 50, 50, 50, 8, 8, 8], float)


@pytest.fixture(scope="module")
def fast_batch(scene):
    """One compiled fast-variant batch: four surfaces, then expert, destabilising and default gains."""
    surfaces = list(mh.FRICTION_PRESETS)
    tasks = mh.stack_tasks([mh.make_task("circle", s, preset="fast") for s in surfaces]
                           + [mh.make_task("square", "glass", preset="fast")] * 3)
    gains = np.stack([mh.DEFAULT_GAINS] * 4 + [mh.EXPERT_GAINS, DESTABILISING, mh.DEFAULT_GAINS])
    spec = mh.spec_for(tasks, phases="fast", record_every=10)
    return tasks, gains, spec, mh.evaluate(scene, gains, tasks, spec)


def test_metrics_are_complete_and_finite(fast_batch):
    _, gains, spec, m = fast_batch
    b = gains.shape[0]
    failed = np.asarray(m.failed)
    undefined_when_failed = {id(m.tracking_error_m), id(m.rotation_error_rad)}
    for leaf in jax.tree_util.tree_leaves(m):
        assert leaf.shape[0] == b
        ok_rows = ~failed if id(leaf) in undefined_when_failed else np.ones(b, bool)
        assert np.all(np.isfinite(np.asarray(leaf, float)[ok_rows]))
    # A failed episode's E_t is not defined (its trace stopped at the failure).
    assert failed.any() and np.all(np.isnan(np.asarray(m.tracking_error_m)[failed]))
    assert set(m.terms) == {"position", "rotation", "gains"}
    ok = ~np.asarray(m.failed)
    total = sum(np.asarray(v) for v in m.terms.values())
    np.testing.assert_allclose(np.asarray(m.reward)[ok], total[ok], rtol=1e-5)
    np.testing.assert_allclose(np.asarray(m.terms["position"])[ok],
                               -100 * np.asarray(m.tracking_error_m)[ok], rtol=1e-5)
    np.testing.assert_allclose(np.asarray(m.terms["gains"]), -0.15 * gains.mean(axis=1), rtol=1e-5)
    assert m.reward.dtype == jnp.float32  # MJX side stays float32 under x64
    k = spec.num_control_steps(0.002) // spec.record_every
    assert m.trace["tool_pos"].shape == (b, k, 3)


def test_destabilising_gains_fail_with_finite_reward(fast_batch):
    _, _, _, m = fast_batch
    assert bool(m.failed[5])
    assert int(m.failure_reason[5]) != failure.OK
    assert float(m.reward[5]) == -100.0
    assert float(m.failure_time_s[5]) > 0
    assert not bool(np.any(np.asarray(m.failed)[[0, 1, 2, 3, 6]]))


def test_one_batch_holds_different_surfaces_without_recompiling(scene, fast_batch):
    tasks, gains, spec, m = fast_batch
    fn, _ = _compiled_evaluate(spec, mh.RolloutOptions(), 8192, jax.device_count())
    size = fn._cache_size()
    perm = np.array([3, 2, 1, 0, 4, 5, 6])
    tasks2 = jax.tree_util.tree_map(lambda x: np.asarray(x)[perm], tasks)
    m2 = mh.evaluate(scene, gains[perm], tasks2, spec)
    np.testing.assert_allclose(np.asarray(m2.tracking_error_m), np.asarray(m.tracking_error_m)[perm],
                               rtol=1e-5, atol=1e-7)
    # New gains, frictions and task values: still the same compiled program.
    tasks3 = dataclasses.replace(tasks, friction=np.asarray(tasks.friction) * 0.9,
                                 radius_m=np.asarray(tasks.radius_m) * 0.95,
                                 speed_mps=np.asarray(tasks.speed_mps) * 1.02)
    mh.evaluate(scene, np.clip(gains * 1.01, 0.01, 50.0), tasks3, spec)
    assert fn._cache_size() == size == 1
    # Each surface really is simulated with its own friction.
    assert len(np.unique(np.round(np.asarray(m.mean_contact_force_n)[:4], 6))) == 4


def test_default_gains_hold_hover_within_1cm_for_2s(scene, free_point_path):
    opts = mh.RolloutOptions(paths=(free_point_path,))
    task = mh.make_task(0, "glass", depth_m=0.0, shapes=("free_point",))
    spec = mh.EpisodeSpec(trace_s=2.0, settle_s=0.0, ramp_s=0.0, hold_s=0.0, standoff_m=0.0,
                          record_every=5, max_no_contact_s=100.0)
    m = mh.evaluate(scene, mh.DEFAULT_GAINS, task, spec, options=opts)
    tip = np.asarray(m.trace["tool_pos"][0])
    start = tip[0]
    drift = np.linalg.norm(tip - start, axis=1)
    assert not bool(m.failed[0])
    assert np.max(drift) < 0.01, f"hover drift {np.max(drift):.4f} m"
    np.testing.assert_allclose(tip[0], [0.5, 1.0, 2.0], atol=1e-6)  # started at the command point


@pytest.mark.parametrize("kt_x", [6.0, 20.0])
def test_steady_pressing_force_is_stiffness_times_depth(scene, kt_x):
    """Holding the command 5 cm inside the wall, the normal force settles at (Kt_xx / m) * Delta."""
    gains = mh.DEFAULT_GAINS.copy()
    gains[0] = kt_x
    task = mh.make_task("circle", "aluminum", preset="fast")
    spec = mh.EpisodeSpec(trace_s=0.1, settle_s=0.5, ramp_s=0.5, hold_s=4.0, record_every=5,
                          partial_trace=True)  # the pressing phase is what is measured
    m = mh.evaluate(scene, np.stack([gains, gains]), task, spec)
    tr = jax.tree_util.tree_map(lambda x: np.asarray(x[0]), m.trace)
    window = (tr["time_s"] > spec.trace_start_s - 0.5) & (tr["time_s"] < spec.trace_start_s)
    force = tr["contact_force_n"][window].mean()
    expected = kt_x / 1.84 * 0.05
    assert force == pytest.approx(expected, rel=0.05), (force, expected)


@pytest.mark.slow  # eight 36 s reference episodes (18 000 steps each): minutes on a 2-core CPU
def test_reference_task_orderings(reference_results):
    """Reference circle/square (r = 1 m, v = 0.2 m/s), default gains: E_t grows with friction on
    both shapes, and the square is harder than the circle on every surface."""
    _, _, m = reference_results
    et = np.asarray(m.tracking_error_m)
    circle, square = et[:4], et[4:]
    assert not bool(np.any(np.asarray(m.failed)))
    assert np.all(np.diff(circle) > 0), circle
    assert np.all(np.diff(square) > 0), square
    assert np.all(square > circle)
    # the magnitude SPEC §3's probe saw (0.04 .. 0.08 m on the circle), within a factor of 2
    assert 0.02 < circle[0] and circle[-1] < 0.16


def test_chunked_equals_unchunked(scene, fast_batch):
    """The fixture's 7 episodes in chunks of 3 (lax.map: two chunks and a remainder) equal the one
    vmapped batch."""
    tasks, gains, spec, m = fast_batch
    b = mh.evaluate(scene, gains, tasks, spec, chunk_size=3)
    np.testing.assert_array_equal(np.asarray(b.failed), np.asarray(m.failed))
    np.testing.assert_allclose(np.asarray(b.reward), np.asarray(m.reward), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(b.tracking_error_m), np.asarray(m.tracking_error_m), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(b.trace["tool_pos"]), np.asarray(m.trace["tool_pos"]), atol=1e-6)


class TestBadInput:
    spec = mh.EpisodeSpec(trace_s=0.1)

    def test_gain_shapes_values_and_bounds(self, scene):
        task = mh.make_task("circle", "glass", preset="fast")
        for g, msg in [(np.ones(11), "shape"), (np.ones((2, 3, 12)), "shape"),
                       (np.full(12, np.nan), "finite"), (np.full(12, 60.0), r"\[0.01, 50"),
                       (np.full(12, -1.0), r"\[0.01, 50"), (np.zeros((0, 12)), "empty")]:
            with pytest.raises(ValueError, match="gains"):
                mh.evaluate(scene, g, task, self.spec)
            with pytest.raises(ValueError, match=msg):
                mh.evaluate(scene, g, task, self.spec)

    def test_task_fields(self):
        with pytest.raises(ValueError, match="shape"):
            mh.make_task("triangle", "glass")
        with pytest.raises(ValueError, match="surface"):
            mh.make_task("circle", "rubber")
        with pytest.raises(ValueError, match=r"task.speed_mps.*range"):
            mh.make_task("circle", "glass", speed_mps=-0.2)
        with pytest.raises(ValueError, match=r"task.radius_m.*range"):
            mh.make_task("circle", "glass", radius_m=-1.0)
        with pytest.raises(ValueError, match="friction"):
            mh.make_task("circle", -0.5)
        with pytest.raises(ValueError, match="preset"):
            mh.make_task("circle", "glass", preset="huge")

    def test_batch_task_mismatch_and_spec(self, scene):
        tasks = mh.stack_tasks([mh.make_task("circle", "glass")] * 3)
        with pytest.raises(ValueError, match="task"):
            mh.evaluate(scene, np.stack([mh.DEFAULT_GAINS] * 2), tasks, self.spec)
        with pytest.raises(ValueError, match="trace_s"):
            mh.EpisodeSpec(trace_s=-1.0)
        with pytest.raises(ValueError, match="control_decimation"):
            mh.EpisodeSpec(trace_s=1.0, control_decimation=0)
        with pytest.raises(ValueError, match="num_devices"):
            mh.evaluate(scene, mh.DEFAULT_GAINS, mh.make_task(), mh.EpisodeSpec(trace_s=0.1, partial_trace=True),
                        num_devices=99)
