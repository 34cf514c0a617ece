"""The store of traced round programs (mjx_hexa.learning.program_store): a second run loads them
instead of tracing and gives the same run bit for bit; the key changes with everything the trace
depends on and with nothing process-specific; what it cannot key is traced as before; an
unreadable file is a miss."""

import dataclasses
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gp_jax
import mjx_hexa as mh
from gp_jax import bo, safe_search
from mjx_hexa.learning import Method, driver
from mjx_hexa.learning.program_store import ProgramStore, Unstorable
from tests.learning.test_driver import Bowl  # the driver tests' closed-form objective

SMALL = dict(fit_restarts=1, fit_steps=5, num_raw_samples=32, num_restarts=2, num_steps=3,
             num_samples_per_box=8, num_restarts_per_box=1)
TASKS = jnp.asarray([[0.3, 0.6], [0.7, 0.2]])
KEYS = jax.vmap(jax.random.PRNGKey)(jnp.arange(2))
HERE = Bowl.__module__  # the objective's module: its dataclasses may be keyed when the store is told so


def _methods(**kw):
    config = bo.BOConfig(dims=2, **{**dict(budget=8, n_init=4, q=2, optimizer="local"), **SMALL, **kw})
    return [Method("bo", config, Bowl(), initial_points=((0.5, 0.5),))]


def _leaves_equal(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.fixture(scope="module")
def traced():
    """The run without a store (the driver's own trace)."""
    return driver.run(_methods(), None, TASKS, KEYS)


def test_a_second_run_loads_the_programs_and_is_the_same_run(tmp_path, traced, monkeypatch):
    store = ProgramStore(tmp_path, modules=(HERE,))
    first = driver.run(_methods(), None, TASKS, KEYS, programs=store)
    files = os.listdir(tmp_path)
    assert len(files) == 1 and files[0].endswith(".pkl")
    # the next process (here: a fresh store object) must not trace the round programs at all
    monkeypatch.setattr(driver, "_export", lambda *a: pytest.fail("traced although stored"))
    monkeypatch.setattr(driver, "_lower", lambda *a: pytest.fail("traced although stored"))
    second = driver.run(_methods(), None, TASKS, KEYS, programs=ProgramStore(tmp_path, modules=(HERE,)))
    assert (traced.programs, first.programs, second.programs) == ("traced", "stored", "loaded")
    for run in (traced, first, second):  # compile_s, in its parts
        p = run.compile_parts
        assert set(p) == {"initial_states_s", "programs_s", "first_round_compile_s",
                          "later_rounds_compile_s", "later_rounds_wait_s"}
        # the later rounds' program compiles in a thread beside round 0: compile_s holds only the
        # wait for it, which is at most its compile
        waited = p["initial_states_s"] + p["programs_s"] + p["first_round_compile_s"] + p["later_rounds_wait_s"]
        assert waited <= run.compile_s + 1e-6 and p["later_rounds_wait_s"] <= p["later_rounds_compile_s"] + 0.05
    for run in (first, second):  # the stored programs are the traced ones: the same run, bit for bit
        _leaves_equal(run.states, traced.states)
        _leaves_equal(run.history, traced.history)


def test_a_resume_through_stored_programs_is_a_replay(tmp_path, traced):
    store = ProgramStore(tmp_path, modules=(HERE,))
    rounds = []
    driver.run(_methods(), None, TASKS, KEYS, programs=store, on_round=rounds.append)
    replay = [((r.x[0], r.obs[0]),) for r in rounds[:2]]
    ckpt = driver.Checkpoint(1, driver.state_leaves(rounds[0].states))
    seen = []
    resumed = driver.run(_methods(), None, TASKS, KEYS, programs=store, replay=replay, checkpoint=ckpt,
                         on_round=seen.append)
    assert [r.replayed for r in seen] == [True, True, False]
    _leaves_equal(resumed.states, traced.states)


def test_the_key_follows_what_the_trace_depends_on(tmp_path):
    store = ProgramStore(tmp_path, modules=(HERE,))
    with gp_jax.float64():
        states = driver._initial_states(tuple(_methods()), KEYS)
    key = lambda methods, tasks=TASKS, platform="cpu", st=states: store.key(  # noqa: E731
        "rounds", tuple(methods), ((None, tasks), st), platform)
    base = key(_methods())
    assert key(_methods()) == base == ProgramStore(tmp_path / "other", modules=(HERE,)).key(
        "rounds", tuple(_methods()), ((None, TASKS), states), "cpu")
    assert key(_methods(fit_steps=6)) != base  # a BO setting
    assert key([dataclasses.replace(m, objective=Bowl(failure_value=-50.0)) for m in _methods()]) != base  # the objective
    assert key(_methods(), tasks=np.zeros((2, 2), np.float64)) != base  # a dtype (TASKS: float32)
    assert key(_methods(), tasks=jnp.zeros((3, 2))) != base  # a shape
    assert key(_methods(), platform="cuda") != base
    # the tree's shape, not only its leaves: ((a, a), a) is not ((a, a, a),)
    a = TASKS[:1]
    assert store.key("x", (), ((a, a), a), "cpu") != store.key("x", (), ((a, a, a),), "cpu")


@dataclasses.dataclass(frozen=True)
class MarginBowl(Bowl):
    """The bowl with a safety margin (0.9 - x_0: the failure edge), for the safe method."""

    def __call__(self, scene, x, tasks):
        o = super().__call__(scene, x, tasks)
        return dataclasses.replace(o, aux=dict(o.aux, safety_margin=0.9 - x[..., 0]))


def _safe_methods(**safe):
    config = bo.BOConfig(dims=2, **{**dict(budget=8, n_init=4, q=2, optimizer="local"), **SMALL})
    settings = dict(max_centres=4, num_samples_per_box=8, num_restarts_per_box=1, num_steps=3)
    return [Method("safe", config, MarginBowl(), kind="safe", initial_points=((0.5, 0.5),),
                   safe=safe_search.SafeSearchConfig(**{**settings, **safe}))]


@pytest.mark.parametrize("make, data_only, static", [
    (_methods, dict(acq_param=0.5), dict(fit_steps=6)),
    (_safe_methods, dict(delta=0.2, box_frac=0.4), dict(max_centres=3)),
])
def test_data_defaults_are_not_keyed_and_do_not_change_the_trace(tmp_path, make, data_only, static):
    # BOConfig.acq_param and SafeSearchConfig.delta / box_frac only seed the states' live values:
    # the round programs take those as data, so one stored program serves a sweep over them
    store = ProgramStore(tmp_path, modules=(HERE, MarginBowl.__module__))
    with gp_jax.float64():
        runs = [tuple(make()), tuple(make(**data_only)), tuple(make(**static))]
        states = [driver._initial_states(m, KEYS) for m in runs]
        keys = [store.key("rounds", m, ((None, TASKS), st), "cpu") for m, st in zip(runs, states)]
        assert keys[0] == keys[1] != keys[2]
        live = [np.asarray(getattr(states[1][0], k)) for k in data_only]  # the states do differ
        assert all(np.all(v == np.asarray(x)) for v, x in zip(live, data_only.values()))
        texts = [[p.as_text() for p in driver._lower(m, (None, TASKS), st)[0]] for m, st in zip(runs[:2], states[:2])]
        # the initial states' program takes the values as arguments too: one compile for a sweep
        texts += [driver._init_jit.lower(m, KEYS, tuple(map(driver._live_settings, m))).as_text() for m in runs[:2]]
    assert texts[0] == texts[1] and texts[2] == texts[3]  # nothing of the programs reads the config's value


def test_the_key_follows_jaxs_trace_settings_and_the_forced_form(tmp_path, monkeypatch):
    from mjx_hexa.sim import small

    store = ProgramStore(tmp_path, modules=(HERE,))
    key = lambda: store.key("rounds", tuple(_methods()), (TASKS,), "cpu")  # noqa: E731
    base = key()
    with jax.enable_x64(False):
        assert key() != base
    with jax.default_matmul_precision("highest"):
        assert key() != base
    before = jax.config.jax_threefry_partitionable  # the PRNG's trace, not the key's shape
    try:
        jax.config.update("jax_threefry_partitionable", not before)
        assert key() != base
    finally:
        jax.config.update("jax_threefry_partitionable", before)
    monkeypatch.setattr(small, "forced", lambda: "elementwise")
    assert key() != base


def test_source_changed_after_import_is_not_keyed(tmp_path, monkeypatch):
    """A file edited after the packages were imported may not be the code this process runs."""
    from mjx_hexa.learning import program_store

    monkeypatch.setattr(program_store, "_imported_at", lambda: 0.0)
    with pytest.raises(Unstorable, match="changed after"):
        ProgramStore(tmp_path).key("x", (), (), "cpu")


def test_an_unwritable_folder_warns_and_the_run_goes_on(tmp_path, traced):
    (tmp_path / "afile").write_text("")
    store = ProgramStore(tmp_path / "afile" / "programs", modules=(HERE,))
    with pytest.warns(UserWarning, match="could not write"):
        run = driver.run(_methods(), None, TASKS, KEYS, programs=store)
    assert run.programs == "traced"
    _leaves_equal(run.states, traced.states)


DEVICES = """
import jax, jax.numpy as jnp, numpy as np, sys
from gp_jax import bo
from mjx_hexa.learning import Method, driver
from mjx_hexa.learning.program_store import ProgramStore
from tests.learning.test_driver import Bowl
assert jax.device_count() == 2, jax.devices()
config = bo.BOConfig(dims=2, budget=6, n_init=4, q=2, optimizer="local", fit_restarts=1, fit_steps=5,
                     num_raw_samples=32, num_restarts=2, num_steps=3, num_samples_per_box=8, num_restarts_per_box=1)
methods = [Method("bo", config, Bowl(), initial_points=((0.5, 0.5),))]
tasks = jax.device_put(jnp.asarray([[0.3, 0.6], [0.7, 0.2]]), jax.devices()[1])  # not the default device
keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(2))
store = ProgramStore(sys.argv[1], modules=(Bowl.__module__,))
runs = [driver.run(methods, None, tasks, keys, programs=p) for p in (None, store, store)]
assert [r.programs for r in runs] == ["traced", "stored", "loaded"], [r.programs for r in runs]
for r in runs[1:]:
    for a, b in zip(jax.tree_util.tree_leaves(runs[0].states), jax.tree_util.tree_leaves(r.states), strict=True):
        np.testing.assert_array_equal(a, b)
print("DEVICES_OK")
"""


def test_stored_programs_run_where_their_inputs_are(tmp_path):
    """Inputs on a device other than the default one (two forced CPU devices): the stored programs
    compile for that device, as jit places the traced ones."""
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = dict(os.environ, XLA_FLAGS=flags.strip(), JAX_PLATFORMS="cpu",
               PYTHONPATH=os.pathsep.join([root, *sys.path]))
    out = subprocess.run([sys.executable, "-c", DEVICES, str(tmp_path)], env=env, capture_output=True,
                         text=True, timeout=600, cwd=root)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "DEVICES_OK" in out.stdout


def test_model_constants_are_keyed_by_value_and_not_by_address(tmp_path):
    """MJX keeps model constants in its tree's static data; two scenes of one airframe give one
    key (in this process and in another one), another airframe another key."""
    store = ProgramStore(tmp_path)
    methods = ("reference",)
    a, b = mh.make_scene(), mh.make_scene()
    other = mh.make_scene(mh.HexaParams(tool_length_m=0.6))
    keys = [store.key("x", methods, s, "cpu") for s in (a, b, other)]
    assert keys[0] == keys[1] != keys[2]
    code = ("import gp_jax, mjx_hexa as mh; from mjx_hexa.learning.program_store import ProgramStore; "
            "x64 = gp_jax.float64(); x64.__enter__(); "  # as this module's tests run (tests/learning/conftest.py)
            f"print(ProgramStore({str(tmp_path)!r}).key('x', ('reference',), mh.make_scene(), 'cpu'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
    assert out.stdout.split()[-1] == keys[0]


def test_what_cannot_be_keyed_is_traced_and_not_stored(tmp_path, traced):
    with pytest.raises(Unstorable, match="test_driver.Bowl"):  # its module is not declared
        ProgramStore(tmp_path).key("rounds", tuple(_methods()), (), "cpu")
    with pytest.raises(Unstorable, match="function"):  # a lambda: its code is not in the key
        ProgramStore(tmp_path, modules=(HERE,)).key("rounds", (lambda x: x,), (), "cpu")
    run = driver.run(_methods(), None, TASKS, KEYS, programs=ProgramStore(tmp_path))
    assert os.listdir(tmp_path) == [] and run.programs == "traced"
    _leaves_equal(run.states, traced.states)


def test_an_unreadable_file_is_a_miss_and_is_replaced(tmp_path, traced):
    store = ProgramStore(tmp_path, modules=(HERE,))
    driver.run(_methods(), None, TASKS, KEYS, programs=store)
    (path,) = tmp_path.glob("*.pkl")
    path.write_bytes(b"not a pickle")
    assert store.load(path.stem) is None
    store.save(path.stem, {"programs": (b"not StableHLO", b"")})  # readable, but not an entry
    assert store.load(path.stem) is None
    run = driver.run(_methods(), None, TASKS, KEYS, programs=store)
    assert store.load(path.stem) is not None
    _leaves_equal(run.states, traced.states)


def test_a_simulator_learns_programs_key_and_export_for_the_gpu_on_this_cpu():
    """The GPU path's CPU twin: a learn's methods (GainObjective: its paths are module-level
    functions, the scene's model constants are static data) are keyed, and its two round programs
    export for `cuda` (lowered on this CPU: every custom call they use is one JAX keeps stable)."""
    import warnings

    from mjx_hexa.app import config as cfgm
    from mjx_hexa.app import learn as lm

    cfg = cfgm.load("mjx_hexa/configs/tiny.toml", {"run.out": "unused"})
    task = lm.build_task(cfg)
    spec, space = lm.build_spec(cfg, task), lm.build_space(cfg)
    methods = (Method("learn", lm.build_bo_config(cfg, space.dim), lm.build_objective(cfg, space, spec)),)
    data = (mh.make_scene(), mh.broadcast_task(task, 1))
    states = driver._initial_states(methods, jax.random.PRNGKey(0)[None])
    store = ProgramStore("unused")
    assert store.key("rounds", methods, (data, states), "cuda") != store.key("rounds", methods, (data, states), "cpu")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the driver warns and traces as before when it cannot export
        entry = driver._export(methods, data, states, "cuda")
    for blob in entry["programs"]:
        assert jax.export.deserialize(blob).platforms == ("cuda",)


def test_the_folder_keeps_the_most_recently_used_entries(tmp_path):
    store = ProgramStore(tmp_path, max_entries=2)
    for i, key in enumerate(("a", "b", "c")):
        store.save(key, dict(programs=(), outputs=(), templates=(), like=(), i=i))
        os.utime(tmp_path / f"{key}.pkl", (i, i))  # a, b, c in the order of their use
        if key == "b":
            assert store.load("a")["i"] == 0  # a used again: now the most recent
    assert sorted(p.stem for p in tmp_path.glob("*.pkl")) == ["a", "c"]
    with pytest.raises(ValueError, match="max_entries"):
        ProgramStore(tmp_path, max_entries=0)
