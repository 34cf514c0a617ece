"""The hexarotor study: its config takes the BO settings from BOConfig (one validation), its runner
refuses bad input with exit code 2, and (slow) a phase cut short resumes at its last round."""

import json
import os
from types import SimpleNamespace

import numpy as np
import pytest

import mjx_hexa as mh
from experiments.hexarotor import config as cfgm
from experiments.hexarotor import run as runm
from gp_jax import bo
from mjx_hexa.app.config import parse_override


def test_bo_settings_come_from_boconfig(tmp_path):
    cfg = cfgm.load_config("experiments/hexarotor/small.toml")
    assert set(cfg.bo) == set(bo.settings(cfgm.StudyConfig.BO_SET_BY_STUDY))
    assert (cfg.bo["fit_restarts"], cfg.bo["num_raw_samples"]) == (2, 512)  # the file
    assert cfg.bo["mean_kind"] == bo.BOConfig(dims=1).mean_kind  # BOConfig's default
    c = cfg.bo_config(4, "logistic", q=64, budget=138)
    assert (c.dims, c.optimizer, c.conditioning, c.q, c.batch_method, c.budget) == \
        (4, "global", "logistic", 64, "thompson", 138)
    assert cfg.bo_config(12, "local").batch_method == "kriging_believer"
    assert cfg.to_dict()["fit_steps"] == 40 and "bo" not in cfg.to_dict()  # flat, as in the file
    cfgm.load_config("experiments/hexarotor/full.toml")
    for text, field in (("fit_steps = -1\n", "config.fit_steps: must be >= 0"),
                        ("budgte = 3\n", "config.budgte: unknown field"),
                        ("optimizer = 'local'\n", "config.optimizer: unknown field \\(set by the study itself\\)"),
                        ("n_init = 60\n", r"config.n_init: must be in \[1, budget=50\]"),
                        ("cmaes_rounds = [5]\n", "config.cmaes_rounds: must have one entry per cmaes_popsize"),
                        ("cmaes_popsize = [1, 16]\n", r"config.cmaes_popsize\[0\]: must be >= 2, got 1"),
                        ("cmaes_sigma0 = 0.0\n", "config.cmaes_sigma0: must be > 0 and <= 1, got 0.0"),
                        ("cmaes_spaces = ['5d']\n", r"config.cmaes_spaces\[0\]: must be one of"),
                        ("safe_spaces = ['5d']\n", r"config.safe_spaces\[0\]: must be one of"),
                        ("safe_delta = 1.5\n", "safe_delta/safe_box_frac/safe_lengthscale: .*delta")):
        p = tmp_path / "c.toml"
        p.write_text(text)
        with pytest.raises(ValueError, match=field):
            cfgm.load_config(str(p))


def test_a_config_extends_its_base_and_a_bad_base_is_refused(tmp_path):
    safe, full = cfgm.load_config("experiments/hexarotor/safe.toml"), cfgm.load_config("experiments/hexarotor/full.toml")
    assert (safe.name, safe.seeds, safe.preset) == ("safe", full.seeds, full.preset)  # the base's keys
    assert safe.bo["num_raw_samples"] == full.bo["num_raw_samples"] == 4096
    assert safe.safe_spaces == ("4d", "12d_stable") and safe.safe_delta_by_space == {"4d": 0.06}
    assert safe.safe_config("4d").delta == 0.06 and safe.safe_config("12d_stable").delta == 0.01
    (tmp_path / "sub").mkdir()
    (tmp_path / "a.toml").write_text("seeds = 3\nbudget = 30\n")
    (tmp_path / "sub" / "b.toml").write_text('base = "../a.toml"\nseeds = 5\n')
    b = cfgm.load_config(str(tmp_path / "sub" / "b.toml"), {"budget": 40})
    assert (b.seeds, b.budget) == (5, 40)  # the file over its base, an override over both
    for text, msg in (('base = "missing.toml"\n', "base: no file"),
                      ("base = 3\n", "base: must be the path of another config file"),
                      ('base = "c.toml"\n', "base: the files name each other in a cycle")):
        (tmp_path / "c.toml").write_text(text)
        with pytest.raises(ValueError, match=msg):
            cfgm.load_config(str(tmp_path / "c.toml"))


def test_runner_refuses_bad_config_with_exit_code_2(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text("num_raw_samples = 0\n")
    assert runm.main(["--config", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "num_raw_samples: must be >= 1" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_stored_rounds_read_back_as_the_runs_so_far(tmp_path):
    """`stored_run` (run --partial): the rounds on disk of a phase cut short, as the states the results
    read: rows in round order, each row's round, and failed or non-finite rewards scored as failures."""
    import types

    from mjx_hexa.learning import driver
    from mjx_hexa.learning.objective import Observation

    cfg = cfgm.load_config("experiments/hexarotor/small.toml")
    m = types.SimpleNamespace(name="4d:q2", config=types.SimpleNamespace(failure_value=-100.0))
    folder = str(tmp_path / "rounds" / "batch-q2")
    store = runm.runlog.RoundLog(folder, meta=dict(config=cfg.to_dict(), methods=["4d:q2"], runs=2))
    ys = [np.array([[-1.0, -2.0, -3.0], [-4.0, np.nan, -6.0]]), np.array([[-0.5, -9.0], [-3.5, -0.1]])]
    fails = [np.array([[False, False, True], [False, False, False]]), np.array([[True, False], [False, False]])]
    for i, (y, f) in enumerate(zip(ys, fails)):
        x = np.full(y.shape + (4,), float(i))
        store.append(driver.Round(i, 5, (x,), (Observation(y, f, dict(tracking_error_m=-y / 100)),),
                                  (0,), None, 1.5, False))
    run = runm.stored_run(cfg, [m], folder, runs=2)
    (state,), (hist,) = run.states, run.history
    assert run.rounds == 1 and run.run_s == 3.0
    np.testing.assert_array_equal(state.obs_round, [[0, 0, 0, 1, 1]] * 2)
    np.testing.assert_array_equal(state.X[:, :, 0], [[0, 0, 0, 1, 1]] * 2)
    np.testing.assert_array_equal(state.failed, [[0, 0, 1, 1, 0], [0, 1, 0, 0, 0]])  # the NaN reward fails
    np.testing.assert_array_equal(state.y, [[-1, -2, -100, -100, -9], [-4, -100, -6, -3.5, -0.1]])
    b = runm.best_of(state, hist)
    np.testing.assert_array_equal(b["reward"], [-1.0, -0.1])
    np.testing.assert_allclose(b["tracking_error_m"], [0.01, 0.001])
    assert runm.stored_run(cfg, [m], str(tmp_path / "rounds" / "none"), runs=2) is None
    with pytest.raises(runm.runlog.CorruptLogError, match="rounds of another configuration"):
        runm.stored_run(cfg, [m], folder, runs=3)


def test_partial_refuses_a_folder_without_the_phases_rounds(tmp_path, capsys):
    args = ["--config", "experiments/hexarotor/small.toml", "--phases", "batch", "--partial", "--out", str(tmp_path)]
    assert runm.main(args) == 2
    assert "has no stored rounds (rounds/)" in capsys.readouterr().err
    (tmp_path / "rounds" / "protocol").mkdir(parents=True)  # rounds of another phase only
    assert runm.main(args) == 2
    assert "holds no stored rounds of the batch phase of this configuration" in capsys.readouterr().err
    assert not (tmp_path / "batch.partial.json").exists()


TINY = ["shapes=['circle']", "surfaces=['glass', 'silver']", "batch_surfaces=['glass']", "seeds=1",
        "budget=13", "n_init=3", "batch_q=[2]", "batch_rounds=[5]", "fit_restarts=1", "fit_steps=5",
        "num_raw_samples=64", "num_restarts=2", "num_steps=5", "num_samples_per_box=16"]


def _kill_after_round(monkeypatch, index, args):
    """Run the study with `args` and kill it (an exception in the round hook) once round `index` is stored."""
    real = runm.runlog.RoundLog.append

    def append_then_die(self, rnd):
        real(self, rnd)
        if rnd.index == index:
            raise KeyboardInterrupt

    monkeypatch.setattr(runm.runlog.RoundLog, "append", append_then_die)
    with pytest.raises(KeyboardInterrupt):
        runm.main(args)
    monkeypatch.setattr(runm.runlog.RoundLog, "append", real)


@pytest.mark.slow
def test_a_phase_cut_short_resumes_at_its_last_round(tmp_path, monkeypatch, capsys):
    """Kill the batch phase after round 3 (an exception in the round hook), run again: rounds 0..3
    are restored from out/rounds/ (their checkpoint), and the phase's results equal an
    uninterrupted run's."""
    args = ["--config", "experiments/hexarotor/small.toml", "--phases", "batch"]
    for s in TINY:
        args += ["--set", s]
    assert runm.main(args + ["--out", str(tmp_path / "full")]) == 0
    _kill_after_round(monkeypatch, 3, args + ["--out", str(tmp_path / "cut")])
    assert not (tmp_path / "cut" / "batch.json").exists()
    assert len(list((tmp_path / "cut" / "rounds" / "batch-q2").glob("round_*.npz"))) == 4
    store = runm.runlog.RoundLog(str(tmp_path / "cut" / "rounds" / "batch-q2"),
                                 json.load(open(tmp_path / "cut" / "rounds" / "batch-q2" / "meta.json")))
    first_four = store.seconds()
    assert len(first_four) == 4 and all(s > 0 for s in first_four)
    assert store.checkpoint().rounds == 4  # the resume restores rounds 0..3, it does not replay them
    # the phase cut short, as it stands: its results from the rounds on disk equal the full run's first
    # 3 + 3 x 2 episodes (n_init 3, q 2)
    assert runm.main(args + ["--out", str(tmp_path / "cut"), "--partial"]) == 0
    part = json.load(open(tmp_path / "cut" / "batch.partial.json"))["variants"][0]
    assert (part["rounds_done"], part["episodes_done"], part["rounds"]) == (3, 9, 5)
    with np.load(tmp_path / "full" / "batch.npz") as z:
        y9, f9 = z["q2/y"][:, :9], z["q2/failed"][:, :9]
        np.testing.assert_array_equal(np.load(tmp_path / "cut" / "batch.partial.npz")["q2/y"], y9)
    assert part["best_reward"] == pytest.approx(np.max(np.where(f9, -np.inf, y9), axis=1).tolist(), rel=1e-6)
    assert part["failures"] == f9.sum(1).tolist()
    assert runm.main(args + ["--out", str(tmp_path / "cut"), "--partial", "--phases", "protocol"]) == 2
    assert "--partial: phases ['protocol'] have no partial results; allowed: ['batch']" in capsys.readouterr().err
    capsys.readouterr()
    assert runm.main(args + ["--out", str(tmp_path / "cut")]) == 0
    assert "rounds 0..3 restored from the checkpoint, 0 replayed" in capsys.readouterr().out
    # the resumed phase's run time counts the first process's rounds as they ran, not as replayed
    every = store.seconds()
    assert every[:4] == first_four and len(every) == 6
    assert json.load(open(tmp_path / "cut" / "batch.json"))["variants"][0]["run_s"] == pytest.approx(sum(every))
    a, b = (np.load(tmp_path / d / "batch.npz") for d in ("full", "cut"))
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k])
    ja, jb = (json.load(open(tmp_path / d / "batch.json")) for d in ("full", "cut"))
    assert ja["variants"][0]["best_reward"] == jb["variants"][0]["best_reward"]
    assert ja["variants"][0]["best_x"] == jb["variants"][0]["best_x"]


@pytest.mark.slow
def test_cmaes_phase_on_the_study_runs(tmp_path):
    """The CMA-ES phase on the protocol's runs: every variant's budget is popsize x rounds, the
    default gains start it, and its results feed the plot's summary."""
    from experiments.hexarotor import plot

    out = tmp_path / "es"
    args = ["--config", "experiments/hexarotor/small.toml", "--phases", "cmaes", "--out", str(out),
            "--set", "shapes=['circle']", "--set", "surfaces=['glass']", "--set", "seeds=2",
            "--set", "cmaes_popsize=[3]", "--set", "cmaes_rounds=[2]", "--set", "cmaes_spaces=['4d']"]
    assert runm.main(args) == 0
    res = json.load(open(out / "cmaes.json"))
    (v,) = res["variants"]
    assert (v["name"], v["episodes"], len(v["failures"])) == ("4d:cmaes-p3x2", 6, 2)
    assert np.asarray(np.load(out / "cmaes.npz")["4d:cmaes-p3x2/y"]).shape == (2, 6)
    plot.main(["--results", str(out)])
    summary = json.load(open(out / "summary.json"))
    assert summary["cmaes"]["4d:cmaes-p3x2"]["episodes"] == 6


def test_safe_spaces_add_safe_methods_to_the_protocol():
    cfg = cfgm.load_config("experiments/hexarotor/small.toml",
                           {"safe_spaces": ["4d", "12d_stable"], "safe_delta": 0.1, "safe_lengthscale": 0.05})
    methods = runm.protocol_methods(cfg, runm.episode_spec(cfg))
    safe = [m for m in methods if m.kind == "safe"]
    assert [m.name for m in safe] == ["4d:safe", "12d_stable:safe"]
    assert all(m.safe.delta == 0.1 and m.safe.coordinates == "log" and m.safe.safety_lengthscale == 0.05
               for m in safe)
    with pytest.raises(ValueError, match="safe_lengthscale"):
        cfgm.load_config("experiments/hexarotor/small.toml", {"safe_lengthscale": 0.0})
    assert [m.config.dims for m in safe] == [4, 12]
    assert all(m.safe is None for m in methods if m.kind != "safe")


def test_paired_shortfall_is_positive_where_a_method_is_worse_with_a_t_interval():
    from scipy import stats

    from experiments.hexarotor import plot

    # E_t (lower is better): m - ref = [1, 0, 2]; mean 1, sd 1, half-width t(0.975, 2) / sqrt(3)
    et = plot.paired_vs({"ref": [1.0, 2.0, 3.0], "m": [2.0, 2.0, 5.0]}, "ref", higher_is_better=False)
    assert et["m"] == pytest.approx([1.0, stats.t.ppf(0.975, 2) / np.sqrt(3)]) and "ref" not in et
    # rewards (higher is better): the same runs as rewards -E_t give the same shortfall
    rw = plot.paired_vs({"ref": [-1.0, -2.0, -3.0], "m": [-2.0, -2.0, -5.0]}, "ref", higher_is_better=True)
    assert rw["m"] == pytest.approx(et["m"])


def test_safe_lengthscale_by_space_sets_each_safe_methods_margin_gp():
    # a --set value is TOML: an inline table of space -> lengthscale; spaces not named keep safe_lengthscale
    overrides = dict(parse_override(s, flat=True) for s in (
        "safe_spaces=['4d', '12d_stable']", "batch_safe_spaces=['12d_stable']",
        "safe_lengthscale=0.3", "safe_lengthscale_by_space={4d = 0.05}"))
    cfg = cfgm.load_config("experiments/hexarotor/small.toml", overrides)
    spec = runm.episode_spec(cfg)
    safe = [m for m in runm.protocol_methods(cfg, spec) if m.kind == "safe"]
    assert [(m.name, m.safe.safety_lengthscale) for m in safe] == [("4d:safe", 0.05), ("12d_stable:safe", 0.3)]
    assert runm.batch_methods(cfg, spec, 2, cfg.n_init + 4)[1].safe.safety_lengthscale == 0.3
    assert cfg.to_dict()["safe_lengthscale_by_space"] == {"4d": 0.05}
    assert cfgm.load_config("experiments/hexarotor/small.toml").safe_lengthscale_by_space == {}
    with pytest.warns(UserWarning, match=r"safe_lengthscale_by_space: no safe method uses \['12d'\]"):
        cfgm.load_config("experiments/hexarotor/small.toml", {"safe_spaces": ["4d"],
                                                              "safe_lengthscale_by_space": {"4d": 0.05, "12d": 0.1}})
    for bad, match in (({"5d": 0.1}, r"safe_lengthscale_by_space\.5d: unknown search space"),
                       ({"4d": 0.0}, r"safe_lengthscale_by_space\.4d: must be > 0 and <= 10, got 0\.0"),
                       ({"4d": "x"}, r"safe_lengthscale_by_space\.4d: must be a number"),
                       ([0.1], r"safe_lengthscale_by_space: must be a table")):
        with pytest.raises(ValueError, match=match):
            cfgm.load_config("experiments/hexarotor/small.toml", {"safe_lengthscale_by_space": bad})


def test_safe_lengthscale_by_space_takes_one_lengthscale_per_gain():
    overrides = dict(parse_override(s, flat=True) for s in (
        "safe_spaces=['4d', '12d_stable']", "safe_lengthscale_by_space={4d = [0.05, 0.05, 0.05, 0.2]}"))
    cfg = cfgm.load_config("experiments/hexarotor/small.toml", overrides)
    safe = [m for m in runm.protocol_methods(cfg, runm.episode_spec(cfg)) if m.kind == "safe"]
    assert [m.safe.safety_lengthscale for m in safe] == [(0.05, 0.05, 0.05, 0.2), 0.2]
    assert json.loads(json.dumps(cfg.to_dict()))["safe_lengthscale_by_space"] == {"4d": [0.05, 0.05, 0.05, 0.2]}
    assert cfg.safe_config("4d").box_sampling == "uniform"
    shells = cfgm.load_config("experiments/hexarotor/small.toml", {"safe_box_sampling": "shells"})
    assert shells.safe_config("12d_stable").box_sampling == "shells"
    with pytest.raises(ValueError, match=r"safe_box_sampling: must be one of"):
        cfgm.load_config("experiments/hexarotor/small.toml", {"safe_box_sampling": "gauss"})
    for bad, match in (([0.1, 0.2], r"safe_lengthscale_by_space\.4d: must be one lengthscale or 4, one per gain "
                                    r"\(Kt_xx, Kt_yy, Kv_x, Kv_y\), got \[0\.1, 0\.2\]"),
                       ([0.1, 0.0, 0.1, 0.1], r"safe_lengthscale_by_space\.4d\[1\]: must be > 0")):
        with pytest.raises(ValueError, match=match):
            cfgm.load_config("experiments/hexarotor/small.toml", {"safe_lengthscale_by_space": {"4d": bad}})


def test_safe_hyperparameters_fit_reaches_every_safe_method_with_its_bounds():
    cfg = cfgm.load_config("experiments/hexarotor/small.toml", {
        "safe_spaces": ["4d", "12d_stable"], "safe_hyperparameters": "fit", "safe_lengthscale_bounds": [0.02, 0.2],
        "safe_lengthscale_by_space": {"4d": 0.05}, "safe_fit_until": 10})
    safe = [m.safe for m in runm.protocol_methods(cfg, runm.episode_spec(cfg)) if m.kind == "safe"]
    assert [(s.safety_hyperparameters, s.safety_lengthscale_bounds, s.safety_lengthscale, s.safety_fit_until)
            for s in safe] == [("fit", (0.02, 0.2), 0.05, 10), ("fit", (0.02, 0.2), 0.2, 10)]
    default = cfgm.load_config("experiments/hexarotor/small.toml").safe_config("4d")
    assert (default.safety_hyperparameters, default.safety_lengthscale_bounds) == ("fixed", (0.01, 1.0))
    for bad, match in (({"safe_lengthscale_bounds": [0.3, 0.2]}, r"safe_lengthscale_bounds: must be \[lower, upper\]"),
                       ({"safe_lengthscale_bounds": [0.1]}, r"safe_lengthscale_bounds: must be \[lower, upper\]"),
                       ({"safe_lengthscale_bounds": [0.0, 0.2]}, r"safe_lengthscale_bounds\[0\]: must be > 0"),
                       ({"safe_hyperparameters": "ml"}, r"safe_hyperparameters: must be one of"),
                       ({"safe_fit_until": -1}, r"safe_fit_until: must be >= 0")):
        with pytest.raises(ValueError, match=match):
            cfgm.load_config("experiments/hexarotor/small.toml", bad)


def test_batch_safe_spaces_join_the_batch_phase_at_its_q_and_rounds():
    cfg = cfgm.load_config("experiments/hexarotor/small.toml",
                           {"batch_safe_spaces": ["12d_stable"], "safe_batch_delta": "split"})
    methods = runm.batch_methods(cfg, runm.episode_spec(cfg), 16, cfg.n_init + 16 * 40)
    assert methods[1].safe.batch_delta == "split"
    assert [m.name for m in methods] == ["4d:q16", "12d_stable:safe:q16"]
    assert [m.kind for m in methods] == ["bo", "safe"] and methods[1].safe.coordinates == "log"
    assert [(m.config.dims, m.config.q, m.config.num_rounds) for m in methods] == [(4, 16, 40), (12, 16, 40)]
    # off by default, and a space outside the list is refused with the field's name
    assert len(runm.batch_methods(cfgm.load_config("experiments/hexarotor/small.toml"), runm.episode_spec(cfg),
                                  2, cfg.n_init + 4)) == 1
    with pytest.raises(ValueError, match="batch_safe_spaces"):
        cfgm.load_config("experiments/hexarotor/small.toml", {"batch_safe_spaces": ["13d"]})
    with pytest.raises(ValueError, match="safe_batch_delta"):
        cfgm.load_config("experiments/hexarotor/small.toml", {"safe_batch_delta": "joint"})


@pytest.mark.slow
def test_safe_gradient_start_must_fit_the_initial_design():
    with pytest.raises(ValueError, match=r"safe_gradient_start.*\[0, n_init = 10\]"):
        cfgm.load_config("experiments/hexarotor/small.toml", {"safe_gradient_start": 11})


@pytest.mark.slow
def test_safe_gradient_start_puts_the_ascent_path_first_in_the_safe_design(tmp_path, capsys):
    """safe_gradient_start = 2: each safe run's design begins with the exact ascent path from the
    default gains (kept in the rounds folder), the plain method's design is its own, and a rerun
    takes the kept path instead of flying it again."""
    out = tmp_path / "g"
    args = ["--config", "experiments/hexarotor/small.toml", "--phases", "protocol", "--out", str(out),
            "--set", "safe_spaces=['4d']", "--set", "ablations=['local+logistic']", "--set", "learn_12d=false",
            "--set", "random_search=false", "--set", "safe_gradient_start=2"]
    for s in TINY:
        args += ["--set", s]
    assert runm.main(args) == 0
    path = np.load(out / "rounds" / "protocol" / "gradient_start_1.npz")["x"]
    z = np.load(out / "protocol.npz")
    default = runm.search_space("4d").project(runm.DEFAULT_GAINS)
    assert path.shape == (2, 2, 4)  # 2 runs (circle on glass and silver), 2 steps, 4 gains
    np.testing.assert_allclose(path[:, 0], np.broadcast_to(default, (2, 4)), rtol=1e-12)
    # Adam's first step: each log gain moves by at most lr (exactly lr where its gradient is not 0)
    step = np.abs(np.log(path[:, 1] / path[:, 0]))
    assert np.all(step <= 0.08 + 1e-9) and np.isclose(step, 0.08).any()
    np.testing.assert_allclose(z["4d:safe/X"][:, :2], path, rtol=1e-6)  # protocol.npz keeps float32
    assert not np.allclose(z["4d:safe/X"][:, 2], z["4d:safe/X"][:, 1])  # then its own design
    np.testing.assert_allclose(z["4d:local+logistic/X"][:, 0], np.broadcast_to(default, (2, 4)), rtol=1e-12)
    assert not np.array_equal(z["4d:local+logistic/X"][:, 1], path[:, 1])
    first = json.load(open(out / "protocol.json"))
    (out / "protocol.json").unlink()
    capsys.readouterr()
    assert runm.main(args) == 0
    assert "gradient start," not in capsys.readouterr().out  # the kept path, not flown again
    assert json.load(open(out / "protocol.json"))["best"] == first["best"]


def test_batch_phase_with_the_safe_learner_feeds_the_plot(tmp_path):
    """The safe 12-D learner in lock-step with 4-D batch BO: its history has the 4-D variant's
    shape, its best point has 12 values, and the plot's summary pairs its E_t with the 4-D one's."""
    from experiments.hexarotor import plot

    out = tmp_path / "b"
    args = ["--config", "experiments/hexarotor/small.toml", "--phases", "batch", "--out", str(out),
            "--set", "batch_safe_spaces=['12d_stable']"]
    for s in TINY:
        args += ["--set", s]
    assert runm.main(args) == 0
    res = json.load(open(out / "batch.json"))
    (v,), (sv,) = res["variants"], res["safe_variants"]
    assert (sv["method"], sv["q"], sv["budget"]) == ("12d_stable:safe:q2", 2, v["budget"])
    assert len(sv["best_x"][0]) == 12 and len(v["best_x"][0]) == 4
    npz = np.load(out / "batch.npz")
    assert npz["12d_stable:safe:q2/y"].shape == npz["q2/y"].shape == (1, 13)
    plot.main(["--results", str(out)])
    summary = json.load(open(out / "summary.json"))
    d = summary["batch_paired_tracking_error_vs_4d"]["12d_stable:safe:q2"][0]
    assert d == pytest.approx(sv["best_tracking_error_m"][0] - v["best_tracking_error_m"][0])
    # E_t after each round (the figure's right panel): round 0 to the last, ending at the run's best
    for name, row in (("4d:q2", v), ("12d_stable:safe:q2", sv)):
        per_round = summary["batch"][name]["best_tracking_error_m_by_round"]
        assert len(per_round) == row["rounds"] + 1
        assert per_round[-1] == pytest.approx(row["best_tracking_error_m"][0])


def test_incumbent_error_follows_the_best_unfailed_episode():
    """The plot's E_t of the best gains so far: NaN until an episode succeeds, then the E_t of the
    episode with the highest reward among the unfailed ones (a failed episode never becomes it)."""
    from experiments.hexarotor import plot

    # episode 2 failed with the highest reward: it must still never become the incumbent
    npz = {"m/y": np.array([[-100.0, -5.0, 10.0, -7.0, -3.0]]),
           "m/failed": np.array([[True, False, True, False, False]]),
           "m/tracking_error_m": np.array([[0.9, 0.05, 0.01, 0.02, 0.03]])}
    et = plot.incumbent_error(npz, "m")
    assert np.isnan(et[0, 0])
    np.testing.assert_allclose(et[0, 1:], [0.05, 0.05, 0.05, 0.03])


def test_a_config_that_is_not_utf8_names_the_file(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes('name = "caf\u00e9"\n'.encode("latin-1"))
    with pytest.raises(ValueError, match=f"config {path}: malformed TOML: not UTF-8 text"):
        cfgm.load_config(str(path))


def test_cross_surface_rows_are_each_cells_best_gains_on_every_surface():
    cfg = cfgm.load_config("experiments/hexarotor/small.toml")
    cells = [("circle", "glass"), ("square", "silver")]
    cell_idx = np.array([0, 0, 1, 1])
    gains = np.arange(4 * 12, dtype=float).reshape(4, 12)
    g, tasks = runm.cross_surface_rows(cfg, cells, cell_idx, gains, np.array([1.0, 3.0, 5.0, 2.0]))
    n = len(cfg.surfaces)
    np.testing.assert_array_equal(g, np.repeat(gains[[1, 2]], n, axis=0))
    assert len(tasks) == 2 * n
    # cell-major: the first cell's shape on every surface, then the second's
    assert [float(t.friction) for t in tasks[:n]] == [float(mh.FRICTION_PRESETS[s]) for s in cfg.surfaces]
    assert [int(t.shape_id) for t in tasks] == [0] * n + [1] * n


def test_protocol_summary_checks_come_from_the_histories(tmp_path):
    """plot.py's issue-13 rows on the committed tiny study: the fast start's E_t is the incumbent's
    after 10 episodes, the initial design's failures are those of round 0, and the paired E_t is the
    mean difference of the per-run best E_t."""
    import shutil

    from experiments.hexarotor import plot

    out = tmp_path / "st"
    shutil.copytree("docs/examples/study_tiny", out)
    plot.main(["--results", str(out)])
    s = json.load(open(out / "summary.json"))
    z, prot = np.load(out / "protocol.npz"), json.load(open(out / "protocol.json"))
    ref, other = prot["methods"]
    for row in s["safety"]:
        m = row["method"]
        first = z[f"{m}/failed"] & (z[f"{m}/obs_round"] == 0)
        assert row["failures_initial_design"][0] == pytest.approx(first.sum(1).mean())
        assert row["failures_per_variant"] == pytest.approx(  # the order of protocol.json's cells
            [z[f"{m}/failed"][z["cell_idx"] == i].sum(1).mean() for i in range(len(prot["cells"]))])
        n = z[f"{m}/failed"].shape[1]
        assert len(row["failures_per_ten_episodes"]) == -(-n // 10)
        assert sum(row["failures_per_ten_episodes"]) == pytest.approx(z[f"{m}/failed"].sum(1).mean())
        X = z[f"{m}/X"]
        repeats = [np.array_equal(X[r, i], X[r, i - 1]) for r in range(len(X)) for i in range(1, n)]
        assert row["repeated_gains_share"] == pytest.approx(np.mean(repeats))
        first_ten = [np.array_equal(X[r, i], X[r, i - 1]) for r in range(len(X)) for i in range(1, min(n, 10))]
        assert row["repeated_gains_share_per_ten_episodes"][0] == pytest.approx(np.sum(first_ten) / (len(X) * min(n, 10)))
        assert len(row["repeated_gains_share_per_ten_episodes"]) == -(-n // 10)
        y = np.where(z[f"{m}/failed"], -np.inf, z[f"{m}/y"])[:, :10]
        et10 = z[f"{m}/tracking_error_m"][np.arange(len(y)), np.argmax(y, 1)]
        assert s["fast_start_10_episodes"][m]["tracking_error_m"] == pytest.approx(et10.mean())
        assert s["fast_start_10_episodes"][m]["failures_per_run"] == pytest.approx(
            z[f"{m}/failed"][:, :10].sum(1).mean())
    best = {m: np.asarray(b["tracking_error_m"]) for m, b in prot["best"].items()}
    assert s[f"paired_tracking_error_vs_{ref}"][other][0] == pytest.approx(np.mean(best[other] - best[ref]))


@pytest.mark.slow
def test_gradient_phase_cut_short_resumes_after_its_last_method(tmp_path, monkeypatch, capsys):
    """Each gradient method is one program of all its steps (minutes on the GPU): a phase killed
    after the smoothed method resumes with it loaded, and its results equal an uninterrupted run's."""
    args = ["--config", "experiments/hexarotor/small.toml", "--phases", "gradient", "--set", "shapes=['circle']",
            "--set", "batch_surfaces=['glass']", "--set", "gradient_steps=2", "--set", "gradient_pairs=1"]
    assert runm.main(args + ["--out", str(tmp_path / "full")]) == 0
    real = runm.method_once

    def once_then_die(folder, name, meta, fn):
        out = real(folder, name, meta, fn)
        if name == "smoothed":
            raise KeyboardInterrupt
        return out

    monkeypatch.setattr(runm, "method_once", once_then_die)
    with pytest.raises(KeyboardInterrupt):
        runm.main(args + ["--out", str(tmp_path / "cut")])
    monkeypatch.setattr(runm, "method_once", real)
    assert not (tmp_path / "cut" / "gradient.json").exists()
    capsys.readouterr()
    assert runm.main(args + ["--out", str(tmp_path / "cut")]) == 0
    assert "smoothed: done already" in capsys.readouterr().out
    a, b = (json.load(open(tmp_path / d / "gradient.json")) for d in ("full", "cut"))
    assert a["smoothed"]["rewards"] == b["smoothed"]["rewards"] and a["exact"]["rewards"] == b["exact"]["rewards"]
    assert a["final"] == b["final"]
    # every step keeps the E_t and failure flag of the iterate it starts from: the first is the
    # default gains, whose E_t an independent re-simulation must give
    cfg = runm.load_config("experiments/hexarotor/small.toml", dict(shapes=("circle",)))
    mm = runm.evaluate_gains(mh.make_scene(), runm.episode_spec(cfg), np.asarray(runm.DEFAULT_GAINS)[None],
                             mh.stack_tasks([mh.make_task("circle", "glass", preset=cfg.preset)]),
                             learned_mask=runm.search_space("4d").learned_mask())
    for name in ("smoothed", "exact"):
        assert np.shape(a[name]["tracking_error_m"]) == np.shape(a[name]["failed"]) == (1, 2)
        assert a[name]["tracking_error_m"][0][0] == pytest.approx(float(mm.tracking_error_m[0]), abs=1e-4)
    # gradient_methods picks the methods: the others are not run
    capsys.readouterr()
    assert runm.main(args + ["--out", str(tmp_path / "one"), "--set", "gradient_methods=['smoothed']"]) == 0
    one = json.load(open(tmp_path / "one" / "gradient.json"))
    assert "exact" not in one and "hybrid" not in one and set(one["final"]) == {"smoothed"}
    assert one["smoothed"]["rewards"] == a["smoothed"]["rewards"]
    # a kept method of another configuration is refused, not used
    (tmp_path / "cut" / "gradient.json").unlink()
    capsys.readouterr()
    assert runm.main(args + ["--out", str(tmp_path / "cut"), "--set", "gradient_lr=0.5"]) == 2
    assert "smoothed.json: a result of another configuration" in capsys.readouterr().err


@pytest.mark.slow
def test_gradient_phase_at_two_seeds_shares_the_exact_path_and_keeps_seed_0(tmp_path):
    """gradient_seeds = 2: each cell gets the protocol's seeds 0 and 1 (their keys); the exact
    method is deterministic, so both runs carry the one path flown for the cell; seed 0's run is
    the one-seed phase's run; and the final re-simulation covers every run."""
    args = ["--config", "experiments/hexarotor/small.toml", "--phases", "gradient", "--set", "shapes=['circle']",
            "--set", "batch_surfaces=['glass']", "--set", "gradient_steps=2", "--set", "gradient_pairs=1",
            "--set", "gradient_methods=['smoothed', 'exact']", "--set", "seeds=2"]
    assert runm.main(args + ["--out", str(tmp_path / "one")]) == 0
    assert runm.main(args + ["--out", str(tmp_path / "two"), "--set", "gradient_seeds=2"]) == 0
    a, b = (json.load(open(tmp_path / d / "gradient.json")) for d in ("one", "two"))
    assert a["cell_idx"] == [0] and b["cell_idx"] == [0, 0] and b["seed_idx"] == [0, 1]
    assert b["exact"]["rewards"][0] == b["exact"]["rewards"][1]
    np.testing.assert_allclose(b["exact"]["rewards"][0], a["exact"]["rewards"][0], rtol=1e-9)
    # the same default gains start both seeds' smoothed ascents; their perturbations differ
    assert b["smoothed"]["rewards"][0][0] == pytest.approx(a["smoothed"]["rewards"][0][0], rel=1e-5)
    assert b["smoothed"]["rewards"][1][1] != pytest.approx(b["smoothed"]["rewards"][0][1], rel=1e-6)
    assert np.shape(b["final"]["smoothed"]["tracking_error_m"]) == (2,)


def test_gradient_seeds_cannot_exceed_the_protocols_seeds():
    with pytest.raises(ValueError, match=r"gradient_seeds.*\[1, seeds = 2\]"):
        cfgm.load_config("experiments/hexarotor/small.toml", {"seeds": 2, "gradient_seeds": 3})


@pytest.mark.slow
def test_a_replay_of_rounds_from_another_backend_needs_unchecked_replay(tmp_path, monkeypatch, capsys):
    """Rounds whose candidates differ in the last bits (as on another GPU model) stop a checked
    replay with exit 2 and a hint; --unchecked-replay tells them as they are and finishes."""
    args = ["--config", "experiments/hexarotor/small.toml", "--phases", "batch", "--out", str(tmp_path / "cut")]
    for s in TINY:
        args += ["--set", s]
    _kill_after_round(monkeypatch, 2, args)
    folder = tmp_path / "cut" / "rounds" / "batch-q2"
    (folder / "state.npz").unlink()  # no checkpoint: the rounds replay through the program
    with np.load(folder / "round_0001.npz") as z:
        arrays = dict(z)
    arrays["0/x"] = np.nextafter(arrays["0/x"], np.inf)  # another backend's last bits
    np.savez(folder / "round_0001.npz", **arrays)
    capsys.readouterr()
    assert runm.main(args) == 2
    err = capsys.readouterr().err
    assert "round 1, 4d:q2, run 0: logged candidate" in err and "--unchecked-replay" in err
    assert runm.main(args + ["--unchecked-replay"]) == 0
    assert json.load(open(tmp_path / "cut" / "batch.json"))["variants"][0]["budget"] == 13


def test_gradient_methods_must_name_one_and_a_gradient_start_without_safe_methods_warns():
    with pytest.raises(ValueError, match="gradient_methods: must name at least one"):
        cfgm.load_config("experiments/hexarotor/small.toml", {"gradient_methods": []})
    with pytest.warns(UserWarning, match="safe_gradient_start: set, but no safe method runs"):
        cfgm.load_config("experiments/hexarotor/small.toml", {"safe_gradient_start": 2})


def test_study_physics_reaches_every_method_and_bad_values_are_refused(tmp_path):
    """The study's `physics` is the step of its methods' objectives; an unknown one is refused."""
    cfg = cfgm.load_config("experiments/hexarotor/small.toml", dict(physics="fused", safe_spaces=("4d",)))
    spec = runm.episode_spec(cfg)
    methods = runm.protocol_methods(cfg, spec)
    assert methods and {m.objective.options.physics for m in methods} == {"fused"}
    p = tmp_path / "s.toml"
    p.write_text('physics = "warp"\n')
    with pytest.raises(ValueError, match="physics"):
        cfgm.load_config(str(p))


def test_safe_delta_by_space_sets_each_safe_methods_delta():
    """One protocol can run 4-D at delta 0.05 and 12d_stable at 0.01 (docs/study_hexarotor.md, "The
    4-D safe learner's stall"); spaces not named keep safe_delta; bad entries are refused."""
    overrides = dict(parse_override(s, flat=True) for s in (
        "safe_spaces=['4d', '12d_stable']", "safe_delta=0.01", "safe_delta_by_space={4d = 0.05}"))
    cfg = cfgm.load_config("experiments/hexarotor/small.toml", overrides)
    safe = [m for m in runm.protocol_methods(cfg, runm.episode_spec(cfg)) if m.kind == "safe"]
    assert [(m.name, m.safe.delta) for m in safe] == [("4d:safe", 0.05), ("12d_stable:safe", 0.01)]
    assert cfg.to_dict()["safe_delta_by_space"] == {"4d": 0.05}
    with pytest.warns(UserWarning, match=r"safe_delta_by_space: no safe method uses \['12d'\]"):
        cfgm.load_config("experiments/hexarotor/small.toml", {"safe_spaces": ["4d"],
                                                              "safe_delta_by_space": {"12d": 0.05}})
    for bad, match in (({"5d": 0.1}, r"safe_delta_by_space\.5d: unknown search space"),
                       ({"4d": 0.0}, r"safe_delta_by_space\.4d: must be > 0"),
                       ({"4d": 0.5}, r"safe_delta_by_space\.4d: must be in \(0, 1/2\)"),
                       ([0.1], r"safe_delta_by_space: must be a table")):
        with pytest.raises(ValueError, match=match):
            cfgm.load_config("experiments/hexarotor/small.toml", {"safe_spaces": ["4d"], "safe_delta_by_space": bad})


def test_round_lines_every_five_rounds_and_every_long_round(capsys):
    for i in range(1, 8):
        runm.report_round(SimpleNamespace(index=i, num_rounds=7, seconds=1.0))
    for i in (2, 3):
        runm.report_round(SimpleNamespace(index=i, num_rounds=4, seconds=runm.ROUND_LINE_S))
    lines = [ln.split("] ", 1)[1] for ln in capsys.readouterr().out.splitlines()]
    assert lines == ["  round 1/7 (1.0 s)", "  round 5/7 (1.0 s)", "  round 7/7 (1.0 s)",
                     "  round 2/4 (10.0 s)", "  round 3/4 (10.0 s)"]


def test_gpu_fusion_autotuner_false_sets_xlas_flag_before_the_run(tmp_path, monkeypatch):
    from mjx_hexa.app import compile_cache
    monkeypatch.setenv("XLA_FLAGS", "")  # restored after the test
    args = ["--config", "experiments/hexarotor/small.toml", "--phases", "batch", "--partial", "--out", str(tmp_path)]
    assert runm.main(args) == 2  # no rounds stored: refused after the config is read
    assert compile_cache.GPU_FLAG not in os.environ["XLA_FLAGS"]
    assert runm.main(args + ["--set", "gpu_fusion_autotuner=false"]) == 2
    assert os.environ["XLA_FLAGS"].split().count(compile_cache.GPU_FLAG) == 1
    with pytest.raises(ValueError, match="gpu_fusion_autotuner"):
        cfgm.load_config("experiments/hexarotor/small.toml", {"gpu_fusion_autotuner": "no"})
