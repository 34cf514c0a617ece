"""Bad input end to end (hypothesis): configs, API inputs and CLI flags give a clear error naming
the field, never a deep traceback, and no NaN ever reaches the GP."""

import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mjx_hexa as mh
from mjx_hexa.app import cli, learn
from mjx_hexa.app import config as cfgm
from mjx_hexa.sim.evaluation import chunk_plan, evaluate_in_chunks

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TINY = os.path.join(ROOT, "mjx_hexa", "configs", "tiny.toml")
FEW = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

bad_gain = st.one_of(st.floats(max_value=0.0099, allow_nan=False, allow_infinity=False),
                     st.floats(min_value=50.01, allow_nan=False, allow_infinity=False),
                     st.just(float("nan")), st.just(float("inf")), st.just(-float("inf")))


@FEW
@given(i=st.integers(0, 11), v=bad_gain)
def test_bad_gain_in_config_names_the_index(i, v):
    g = list(mh.DEFAULT_GAINS)
    g[i] = v
    with pytest.raises(cfgm.ConfigError, match=rf"gains\.values\[{i}\]"):
        cfgm.validate({"gains": {"values": g}})


@FEW
@given(i=st.integers(0, 11), v=bad_gain, b=st.integers(1, 5))
def test_bad_gain_in_api_names_gains(i, v, b):
    g = np.tile(mh.DEFAULT_GAINS, (b, 1))
    g[b - 1, i] = v
    with pytest.raises(ValueError, match=r"gains"):
        mh.validate_gains(g)


@FEW
@given(mu=st.one_of(st.floats(max_value=-1e-9, allow_nan=False), st.just(float("nan")),
                    st.floats(min_value=10.001, allow_nan=False)))
def test_bad_friction(mu):
    with pytest.raises(cfgm.ConfigError, match=r"task\.surface"):
        cfgm.validate({"task": {"surface": mu}})
    with pytest.raises(ValueError, match=r"friction"):
        mh.make_task("circle", mu)


@FEW
@given(name=st.text(min_size=1, max_size=12).filter(lambda s: s not in mh.task.SHAPES))
def test_unknown_shape(name):
    with pytest.raises(cfgm.ConfigError, match=r"task\.shape"):
        cfgm.validate({"task": {"shape": name}})
    with pytest.raises(ValueError, match=r"shape"):
        mh.make_task(name)


@FEW
@given(lo=st.floats(0.01, 50.0), hi=st.floats(0.01, 50.0))
def test_inverted_bounds(lo, hi):
    if lo < hi:
        assert cfgm.validate({"learn": {"bounds": [lo, hi]}})["learn"]["bounds"] == [lo, hi]
    else:
        with pytest.raises(cfgm.ConfigError, match=r"learn\.bounds"):
            cfgm.validate({"learn": {"bounds": [lo, hi]}})


@FEW
@given(budget=st.integers(-10**9, 0))
def test_budget_zero_or_negative(budget):
    with pytest.raises(cfgm.ConfigError, match=r"learn\.budget"):
        cfgm.validate({"learn": {"budget": budget}})


@FEW
@given(budget=st.integers(1, 40), n_init=st.integers(1, 80))
def test_n_init_against_budget(budget, n_init):
    if n_init <= budget:
        cfg = cfgm.validate({"learn": {"budget": budget, "n_init": n_init}})
        learn.build_bo_config(cfg, 2)  # BOConfig accepts what validate accepts
    else:
        with pytest.raises(cfgm.ConfigError, match=r"learn\.n_init"):
            cfgm.validate({"learn": {"budget": budget, "n_init": n_init}})


@FEW
@given(section=st.sampled_from(sorted(cfgm.DEFAULTS)), key=st.from_regex(r"[a-z_]{1,10}", fullmatch=True))
def test_unknown_key_is_named(section, key):
    if key in cfgm.DEFAULTS[section]:
        return
    with pytest.raises(cfgm.ConfigError, match=rf"{section}\.{key}: unknown key"):
        cfgm.validate({section: {key: 1}})


@FEW
@given(field=st.sampled_from(["learn.budget", "learn.q", "run.seed", "render.width", "learn.fit_steps"]),
       v=st.one_of(st.text(max_size=5), st.booleans(), st.just(1.5), st.just(float("nan"))))
def test_wrong_types_are_named(field, v):
    sec, key = field.split(".")
    with pytest.raises(cfgm.ConfigError, match=rf"{sec}\.{key}"):
        cfgm.validate({sec: {key: v}})


@FEW
@given(text=st.text(min_size=1, max_size=40))
def test_malformed_toml(tmp_path, text):
    import tomllib

    try:
        tomllib.loads(text)
        return  # valid TOML: other tests cover bad values
    except tomllib.TOMLDecodeError:
        pass
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(cfgm.ConfigError, match=r"bad\.toml: malformed TOML"):
        cfgm.load(str(path))


@pytest.mark.parametrize("argv, field", [
    (["learn", "--budget", "0"], "learn.budget"),
    (["learn", "--shape", "triangle"], "task.shape"),
    (["learn", "--surface", "-0.5"], "task.surface"),
    (["learn", "--surface", "nan"], "task.surface"),
    (["learn", "--set", "learn.bounds=[5.0, 1.0]"], "learn.bounds"),
    (["learn", "--set", "learn.n_init=20", "--budget", "10"], "learn.n_init"),
    (["evaluate", "--gains", "6,6,6,3,3,3,0.5,0.5,0.5,8,8,-1"], "gains.base[11]"),
    (["evaluate", "--gains", "nan,6,6,3,3,3,0.5,0.5,0.5,8,8,8"], "gains.base[0]"),
    (["evaluate", "--gains", "1,2"], "gains.base"),
    (["render", "--set", "render.width=3"], "render.width"),
    (["learn", "--set", "nosection"], "--set"),
])
def test_cli_bad_input_exits_2_with_one_line(argv, field, capsys):
    rc = cli.main(argv + ["-q", "--out", "/nonexistent/never-written"])
    err = capsys.readouterr().err
    assert rc == 2
    assert field in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_cli_malformed_toml_file_exits_2(tmp_path, capsys):
    p = tmp_path / "broken.toml"
    p.write_text("[learn\nbudget = ", encoding="utf-8")
    assert cli.main(["learn", "-c", str(p)]) == 2
    assert "broken.toml: malformed TOML" in capsys.readouterr().err


def test_cli_usage_error_exits_2(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["learn", "--budget", "many"])
    assert e.value.code == 2


# ----------------------------------------------------------------------------- huge batches
@st.composite
def batch_and_chunk(draw):
    """A batch of up to 10^7 episodes and a chunk size that splits it into at most 10^4 chunks
    (10^7 one-episode chunks would only time Python's list building)."""
    chunk = draw(st.integers(1, 10**5))
    return draw(st.integers(1, min(10**7, chunk * 10**4))), chunk


@FEW
@given(batch_and_chunk())
def test_chunk_plan_covers_the_batch_in_bounded_chunks(case):
    batch, chunk = case
    plan = chunk_plan(batch, chunk)
    assert plan[0][0] == 0 and plan[-1][1] == batch
    assert all(a == b for (_, a), (b, _) in zip(plan[:-1], plan[1:]))
    assert max(b - a for a, b in plan) <= chunk
    assert len(plan) == math.ceil(batch / chunk)


class _FakeEvaluate:
    """Stands in for rollout.evaluate: records batch sizes, returns Metrics of zeros."""

    def __init__(self):
        self.sizes = []

    def __call__(self, scene, gains, tasks, spec, options, mask, chunk_size=None):
        b = len(gains)
        self.sizes.append(b)
        z = np.zeros(b, np.float32)
        return mh.Metrics(reward=z, terms=dict(position=z), tracking_error_m=z, rotation_error_rad=z,
                          failed=np.zeros(b, bool), failure_reason=np.zeros(b, np.int32),
                          failure_time_s=z, peak_contact_force_n=z, mean_contact_force_n=z,
                          contact_fraction=z, saturation_fraction=z)


def test_huge_batch_is_chunked_not_allocated_at_once():
    fake = _FakeEvaluate()
    batch, chunk = 200_003, 4096
    gains = np.broadcast_to(mh.DEFAULT_GAINS, (batch, 12))
    task = mh.make_task("circle", "glass", preset="fast")
    spec = mh.spec_for(task, phases="fast")
    m = evaluate_in_chunks(None, gains, task, spec, chunk_size=chunk, evaluate_fn=fake)
    assert m.reward.shape == (batch,)
    assert set(fake.sizes) == {chunk}  # every call one compiled size, the last one padded
    assert len(fake.sizes) == math.ceil(batch / chunk)


def test_batch_over_max_batch_is_refused_before_any_work():
    fake = _FakeEvaluate()
    gains = np.broadcast_to(mh.DEFAULT_GAINS, (10**9, 12))  # a view: no 96 GB array is made
    with pytest.raises(ValueError, match=r"gains: batch of 1000000000 episodes exceeds max_batch"):
        evaluate_in_chunks(None, gains, mh.make_task(preset="fast"), None, evaluate_fn=fake)
    assert fake.sizes == []


# ----------------------------------------------------------------------------- no NaN to the GP
@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(bad=st.lists(st.sampled_from([float("nan"), float("inf"), -float("inf"), None]),
                    min_size=6, max_size=6))
def test_nonfinite_rewards_never_reach_the_gp(tmp_path_factory, bad):
    """An objective returning NaN/inf is logged as a failure and the GP sees failure_value."""
    import jax.numpy as jnp

    from mjx_hexa.learning import Observation

    # The value at x: bad[bucket of x_0 in six equal bins of [0.5, 20]]; None: a finite value.
    table = np.array([-1.0 - 0.1 * i if v is None else v for i, v in enumerate(bad)])

    def bucket(x0):
        return np.clip(((np.asarray(x0) - 0.5) / 19.5 * 6).astype(int), 0, 5)

    class Objective:
        bounds = np.array([[0.5, 0.5], [20.0, 20.0]])
        failure_value = mh.FAILURE_REWARD

        def __call__(self, scene, x, tasks):
            i = jnp.clip(((x[..., 0] - 0.5) / 19.5 * 6).astype(jnp.int32), 0, 5)
            y = jnp.asarray(table)[i]
            z = jnp.zeros(y.shape)
            aux = {name: z for name in ("tracking_error_m", "rotation_error_rad", "failure_time_s",
                                        "peak_contact_force_n", "mean_contact_force_n",
                                        "contact_fraction", "saturation_fraction")}
            aux["failure_reason"] = jnp.zeros(y.shape, jnp.int32)
            aux["terms"] = dict(position=y)
            return Observation(y=y, failed=jnp.zeros(y.shape, bool), aux=aux)

    out = str(tmp_path_factory.mktemp("nan"))
    cfg = cfgm.load(TINY, {"run.out": out, "learn.budget": 6})
    res = learn.learn(cfg, objective=Objective(), show_progress="never", echo=None)
    st_ = res.state
    m = np.asarray(st_.mask)
    assert np.all(np.isfinite(np.asarray(st_.y_model)[m])) and np.all(np.isfinite(np.asarray(st_.y)[m]))
    expected = [bad[b] is not None for b in bucket([r["x"][0] for r in res.records])]
    assert [r["failed"] for r in res.records] == expected
    assert all(r["failure_reason"] == "nonfinite_reward" and r["reward"] is None
               for r in res.records if r["failed"])
    np.testing.assert_array_equal(np.asarray(st_.failed)[:6], expected)
    assert np.all(np.asarray(st_.y)[np.asarray(st_.failed)] == mh.FAILURE_REWARD)
