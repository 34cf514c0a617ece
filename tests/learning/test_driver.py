"""The BO driver: lock-step rounds of several methods over several runs, the on_round hook, the
failure score, a partial last round, and resume as a replay (bit-exact, and checked).

The objective here is a closed-form bowl (no simulator), so every fact is about the driver."""

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gp_jax import bo
from mjx_hexa.learning import Method, Observation, ReplayMismatch, driver

SMALL = dict(fit_restarts=1, fit_steps=5, num_raw_samples=32, num_restarts=2, num_steps=3,
             num_samples_per_box=8, num_restarts_per_box=1)


@dataclasses.dataclass(frozen=True)
class Bowl:
    """y = -|x - c|^2 on [0, 1]^d, c the run's "task" (tasks: (R, d)); x_0 > 0.9 fails."""

    dims: int = 2
    failure_value: float = -100.0

    @property
    def bounds(self):
        return np.stack([np.zeros(self.dims), np.ones(self.dims)])

    def __call__(self, scene, x, tasks):
        d2 = jnp.sum((x - tasks[:, None, :]) ** 2, axis=-1)
        failed = x[..., 0] > 0.9
        return Observation(y=jnp.where(failed, self.failure_value, -d2), failed=failed,
                           aux=dict(distance=jnp.sqrt(d2)))


def _config(**kw):
    return bo.BOConfig(dims=2, **{**dict(budget=10, n_init=4, q=2, optimizer="local"), **SMALL, **kw})


TASKS = jnp.asarray([[0.3, 0.6], [0.7, 0.2], [0.5, 0.5]])
KEYS = jax.vmap(jax.random.PRNGKey)(jnp.arange(3))


@pytest.fixture(scope="module")
def lockstep():
    """A BO method and random search in lock-step over 3 runs, every Round recorded."""
    methods = [Method("bo", _config(), Bowl(), initial_points=((0.5, 0.5),)),
               Method("random", _config(), Bowl(), kind="random", initial_points=((0.5, 0.5),))]
    rounds = []
    result = driver.run(methods, None, TASKS, KEYS, on_round=rounds.append)
    return methods, result, rounds


def test_rounds_and_hook(lockstep):
    methods, result, rounds = lockstep
    assert [r.index for r in rounds] == [0, 1, 2, 3] and rounds[0].num_rounds == 3 == result.rounds
    assert [r.first_row for r in rounds] == [(0, 0), (4, 4), (6, 6), (8, 8)]
    assert all(not r.replayed for r in rounds)
    assert [r.x[0].shape for r in rounds] == [(3, 4, 2), (3, 2, 2), (3, 2, 2), (3, 2, 2)]
    for m, state, hist in zip(methods, result.states, result.history):
        assert np.all(state.count == 10) and hist.y.shape == (3, 10)
        # the history is what was told: y where it did not fail, the failure score where it did
        np.testing.assert_array_equal(state.y, np.where(hist.failed, -100.0, hist.y))
        np.testing.assert_array_equal(state.failed, hist.failed)
        ok = ~hist.failed
        np.testing.assert_allclose(hist.aux["distance"][ok] ** 2, -hist.y[ok], rtol=1e-12)
        # every candidate is inside the box, each round's rows in the budget order
        X = np.concatenate([r.x[methods.index(m)] for r in rounds], axis=1)
        np.testing.assert_array_equal(state.X, X)
        assert np.all((X >= 0) & (X <= 1))
    bo_state, rnd_state = result.states
    # paired runs: both methods start from the same initial design, the default point first
    np.testing.assert_array_equal(bo_state.X[:, :4], rnd_state.X[:, :4])
    np.testing.assert_array_equal(bo_state.X[:, 0], np.full((3, 2), 0.5))
    # each run is scored on its own task
    x0 = bo_state.X[:, 1]
    np.testing.assert_allclose(result.history[0].y[:, 1], -np.sum((x0 - np.asarray(TASKS)) ** 2, -1))


def test_bo_beats_random_search_on_the_bowl(lockstep):
    _, result, _ = lockstep
    best = [np.max(s.y[:, 4:], axis=1) for s in result.states]  # the points each method chose
    assert np.mean(best[0]) > np.mean(best[1])


def test_resume_is_a_replay_bit_for_bit(lockstep):
    methods, full, rounds = lockstep
    replay = [tuple((r.x[i], r.obs[i]) for i in range(2)) for r in rounds[:2]]
    seen = []
    resumed = driver.run(methods, None, TASKS, KEYS, on_round=seen.append, replay=replay)
    assert [r.replayed for r in seen] == [True, True, False, False]
    for a, b in zip(full.states, resumed.states):
        for leaf_a, leaf_b in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
            np.testing.assert_array_equal(leaf_a, leaf_b)
    # a log from another program: its candidates differ from what the round asks for
    bad = [tuple((r.x[i] + (1e-9 if j == 1 else 0.0), r.obs[i]) for i in range(2))
           for j, r in enumerate(rounds[:2])]
    with pytest.raises(ReplayMismatch, match="round 1, bo, run 0"):
        driver.run(methods, None, TASKS, KEYS, replay=bad)
    # rounding (one ulp, e.g. another fusion of the same arithmetic) is the same candidate: accepted,
    # and the state is told the logged value
    ulp = [tuple((np.nextafter(r.x[i], 2.0) if j == 0 else r.x[i], r.obs[i]) for i in range(2))
           for j, r in enumerate(rounds[:2])]
    rounded = driver.run(methods, None, TASKS, KEYS, replay=ulp)
    np.testing.assert_array_equal(rounded.states[0].X[:, :4], ulp[0][0][0])
    # (a log of another backend) unchecked, the logged candidates are what the state is told
    told = driver.run(methods, None, TASKS, KEYS, replay=bad, check_replay=False)
    np.testing.assert_array_equal(told.states[0].X[:, 4:6], bad[1][0][0])


def _leaves_equal(a, b):
    for leaf_a, leaf_b in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(leaf_a, leaf_b)


def test_resume_from_a_checkpoint_restores_its_rounds_bit_for_bit(lockstep):
    methods, full, rounds = lockstep
    replay = [tuple((r.x[i], r.obs[i]) for i in range(2)) for r in rounds[:3]]
    for k in (3, 2):  # the states after the last logged round; one round behind (the third replayed)
        ckpt = driver.Checkpoint(k, driver.state_leaves(rounds[k - 1].states))
        seen = []
        resumed = driver.run(methods, None, TASKS, KEYS, on_round=seen.append, replay=replay, checkpoint=ckpt)
        assert [r.replayed for r in seen] == [True, True, True, False]
        assert [r.states is None for r in seen] == [True] * k + [False] * (4 - k)
        assert [r.first_row for r in seen] == [r.first_row for r in rounds]
        _leaves_equal(full.states, resumed.states)
        for a, b in zip(full.history, resumed.history):
            _leaves_equal(a, b)
        for a, b in zip(rounds[:k], seen[:k]):  # a restored round reports the logged round
            _leaves_equal((a.x, a.obs), (b.x, b.obs))


def test_a_checkpoint_that_does_not_fit_the_log_or_the_methods_is_refused(lockstep):
    methods, _, rounds = lockstep
    replay = [tuple((r.x[i], r.obs[i]) for i in range(2)) for r in rounds[:2]]
    leaves = driver.state_leaves(rounds[1].states)
    with pytest.raises(ValueError, match="covers 3 rounds, the replay has 2"):
        driver.run(methods, None, TASKS, KEYS, replay=replay, checkpoint=driver.Checkpoint(3, leaves))
    # the states after round 1 claimed for round 0 only: their row counts give them away
    with pytest.raises(ReplayMismatch, match=r"bo holds \[6, 6, 6\] rows per run, the log's first 1 rounds 4"):
        driver.run(methods, None, TASKS, KEYS, replay=replay, checkpoint=driver.Checkpoint(1, leaves))
    # the states of another run: same counts, other candidates
    other = dict(leaves)
    name = next(k for k in leaves if k.startswith("[0]") and k.endswith(".X"))
    other[name] = np.where(np.arange(10)[None, :, None] == 5, 0.123, leaves[name])
    with pytest.raises(ReplayMismatch, match="bo's states hold other candidates"):
        driver.run(methods, None, TASKS, KEYS, replay=replay, checkpoint=driver.Checkpoint(2, other))
    # a leaf of another shape (e.g. a checkpoint of other runs) names the leaf
    short = {k: (v[:2] if k == name else v) for k, v in leaves.items()}
    with pytest.raises(ValueError, match=r"leaf \[0\]\.X is float64\[2, 10, 2\], .* need float64\[3, 10, 2\]"):
        driver.run(methods, None, TASKS, KEYS, replay=replay, checkpoint=driver.Checkpoint(2, short))


def test_round_log_keeps_the_latest_states_as_its_checkpoint(lockstep, tmp_path):
    from mjx_hexa.learning import runlog

    methods, full, rounds = lockstep
    store = runlog.RoundLog(str(tmp_path / "r"), meta=dict(methods=["bo", "random"]))
    assert store.checkpoint() is None
    for r in rounds[:3]:
        store.append(r)
    ckpt = store.checkpoint()
    assert ckpt.rounds == 3
    _leaves_equal(rounds[2].states, jax.tree_util.tree_unflatten(
        jax.tree_util.tree_structure(rounds[2].states), list(ckpt.leaves.values())))
    resumed = driver.run(methods, None, TASKS, KEYS, replay=store.replay(), checkpoint=ckpt)
    _leaves_equal(full.states, resumed.states)
    # states ahead of the round files (a round file lost) are not trusted
    os.remove(tmp_path / "r" / "round_0002.npz")
    assert store.checkpoint() is None and len(store.replay()) == 2


def test_round_log_written_before_a_config_field_existed_matches_while_it_keeps_its_default(tmp_path):
    from mjx_hexa.learning import runlog

    folder = str(tmp_path / "r")
    runlog.RoundLog(folder, meta=dict(config=dict(a=1, t=[1, 2]), methods=["bo"]))
    defaults = dict(new=0, other=(3, 4))
    runlog.RoundLog(folder, meta=dict(config=dict(a=1, t=[1, 2], new=0, other=[3, 4]), methods=["bo"]),
                    config_defaults=defaults)  # the added fields at their defaults: the same rounds
    for config in (dict(a=1, t=[1, 2], new=1),  # an added field off its default
                   dict(a=2, t=[1, 2], new=0),  # a stored field changed
                   dict(a=1, t=[1, 2], unknown=0)):  # an added field with no known default
        with pytest.raises(runlog.CorruptLogError, match="rounds of another configuration"):
            runlog.RoundLog(folder, meta=dict(config=config, methods=["bo"]), config_defaults=defaults)
    with pytest.raises(runlog.CorruptLogError, match="rounds of another configuration"):
        runlog.RoundLog(folder, meta=dict(config=dict(a=1, t=[1, 2], new=0), methods=["random"]),
                        config_defaults=defaults)


def test_partial_last_round_and_failure_score():
    # budget 9 = 4 + 2 + 2 + 1: the last round's second candidate is past the budget
    m = Method("bo", _config(budget=9, failure_value=-7.0), Bowl(failure_value=-50.0))
    assert m.config.failure_value == -50.0  # the GP is told the objective's failure score
    rounds = []
    result = driver.run([m], None, TASKS[:1], KEYS[:1], on_round=rounds.append)
    assert result.rounds == 3 and int(result.states[0].count[0]) == 9
    assert result.history[0].y.shape == (1, 9) and rounds[-1].first_row == (8,)
    s = result.states[0]
    assert np.all(np.where(s.failed, s.y == -50.0, True))
    # the log of such a run has one observation in its last round; it replays
    replay = [((r.x[0][:, :k], jax.tree_util.tree_map(lambda a, k=k: a[:, :k], r.obs[0])),)
              for r, k in zip(rounds, (4, 2, 2, 1))]
    again = driver.run([m], None, TASKS[:1], KEYS[:1], replay=replay)
    np.testing.assert_array_equal(again.states[0].X, s.X)


def test_methods_must_share_rounds_and_q():
    a = Method("a", _config(), Bowl())
    b = Method("b", _config(q=1), Bowl())
    with pytest.raises(ValueError, match="one round count and q"):
        driver.run([a, b], None, TASKS, KEYS)
    with pytest.raises(ValueError, match="dims"):
        Method("c", bo.BOConfig(dims=3, **SMALL), Bowl())


def test_rounds_placed_on_the_cpu_device_are_the_same_rounds(lockstep):
    """The CPU twin of running a learn's rounds on the CPU backend of a GPU host (`device=`): the
    same program on the named device gives the same states bit for bit."""
    methods, result, _ = lockstep
    placed = driver.run(methods, None, TASKS, KEYS, device=jax.devices("cpu")[0])
    for a, b in zip(jax.tree_util.tree_leaves(placed.states), jax.tree_util.tree_leaves(result.states)):
        np.testing.assert_array_equal(a, b)
    from mjx_hexa.sim.placement import Placement

    assert Placement().device_for(1) is None  # a CPU-only host: nothing to move


def test_given_designs_replace_the_first_design_points_and_are_checked():
    """designs: each run's given points are its first initial-design rows (told in round 0, then
    the method's own rows); another method keeps its design; bad shapes and points are refused."""
    methods = [Method("given", _config(), Bowl(), initial_points=((0.5, 0.5),)),
               Method("own", _config(), Bowl(), initial_points=((0.5, 0.5),))]
    given = np.broadcast_to(np.asarray([[0.1, 0.2], [0.3, 0.4]]), (3, 2, 2)) + np.arange(3)[:, None, None] * 0.1
    rounds = []
    result = driver.run(methods, None, TASKS, KEYS, designs=(given, None), on_round=rounds.append)
    np.testing.assert_array_equal(rounds[0].x[0][:, :2], given)
    np.testing.assert_array_equal(rounds[0].x[0][:, 2:], rounds[0].x[1][:, 2:])  # the rest: the own design
    np.testing.assert_array_equal(rounds[0].x[1][:, 0], np.full((3, 2), 0.5))
    d2 = np.sum((given - np.asarray(TASKS)[:, None]) ** 2, -1)
    np.testing.assert_allclose(result.history[0].y[:, :2], -d2, rtol=1e-12)
    with pytest.raises(ValueError, match=r"designs\[given\]: shape must be"):
        driver.run(methods, None, TASKS, KEYS, designs=(np.zeros((3, 5, 2)) + 0.5, None))
    with pytest.raises(ValueError, match=r"designs\[given\]: points must be finite and inside"):
        driver.run(methods, None, TASKS, KEYS, designs=(given + 1.0, None))
    with pytest.raises(ValueError, match="designs: 1 entries for 2 methods"):
        driver.run(methods, None, TASKS, KEYS, designs=(given,))


def test_an_error_in_the_later_rounds_compile_is_raised_in_the_caller(lockstep, monkeypatch):
    # the later rounds' program compiles in a background thread: its failure must reach the caller
    methods = lockstep[0]
    prepare = driver._prepare

    def failing(*a):
        compilers, *rest = prepare(*a)

        def boom():
            raise RuntimeError("XLA ran out of memory (test)")
        return ((compilers[0], boom), *rest)

    monkeypatch.setattr(driver, "_prepare", failing)
    rounds = []
    with pytest.raises(RuntimeError, match="out of memory \\(test\\)"):
        driver.run(methods, None, TASKS, KEYS, on_round=rounds.append)
    assert [r.index for r in rounds] == [0]  # round 0 ran while it compiled


def test_a_run_without_later_rounds_does_not_compile_their_program(lockstep, monkeypatch):
    # every round restored from a checkpoint: no later round runs, so its program is not compiled
    methods, full, rounds = lockstep
    replay = [tuple((r.x[i], r.obs[i]) for i in range(2)) for r in rounds]
    ckpt = driver.Checkpoint(len(rounds), driver.state_leaves(rounds[-1].states))
    prepare = driver._prepare

    def later_fails(*a):
        compilers, *rest = prepare(*a)
        return ((compilers[0], lambda: pytest.fail("compiled the later rounds' program")), *rest)

    monkeypatch.setattr(driver, "_prepare", later_fails)
    result = driver.run(methods, None, TASKS, KEYS, replay=replay, checkpoint=ckpt)
    _leaves_equal(full.states, result.states)
    assert result.compile_parts["later_rounds_compile_s"] == result.compile_parts["later_rounds_wait_s"] == 0.0
