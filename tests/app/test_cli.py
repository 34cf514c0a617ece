"""The `mjx-hexa` command line: help, evaluate, config round trip, the entry points."""

import json
import os
import subprocess
import sys

import pytest

from mjx_hexa.app import cli
from mjx_hexa.app import config as cfgm

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TINY = os.path.join(ROOT, "mjx_hexa", "configs", "tiny.toml")


@pytest.mark.parametrize("sub, words", [
    (None, ["evaluate", "learn", "render", "--config", "experiments.hexarotor.run"]),
    ("learn", ["--resume", "--repair-log", "--budget", "log.jsonl", "--set"]),
    ("evaluate", ["--gains", "metrics.json"]),
    ("render", ["MUJOCO_GL", "--from-run", "episode.gif"]),
])
def test_help_mentions_what_matters(sub, words, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(([sub] if sub else []) + ["--help"])
    assert e.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for w in words:
        assert w in text


def test_entry_points_run_the_cli():
    """pyproject's console script names this main; `python -m mjx_hexa` runs it with clean output."""
    import importlib
    import tomllib

    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as f:
        target = tomllib.load(f)["project"]["scripts"]["mjx-hexa"]
    mod, _, fn = target.partition(":")
    assert getattr(importlib.import_module(mod), fn) is cli.main
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=ROOT)
    p = subprocess.run([sys.executable, "-m", "mjx_hexa", "learn", "--budget", "0"], env=env, cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 2 and "learn.budget: must be >= 1, got 0" in p.stderr
    assert "Traceback" not in p.stderr and p.stdout == ""  # MJX's warp notice is not printed


def test_resolved_config_round_trips(tmp_path):
    cfg = cfgm.load(TINY, ["learn.budget=12", "task.surface=1.2", "run.out='x'", "learn.acq_param=0"])
    assert cfg["learn"]["budget"] == 12 and cfg["task"]["surface"] == 1.2 and cfg["run"]["out"] == "x"
    assert cfg["learn"]["acq_param"] == 0.0 and isinstance(cfg["learn"]["acq_param"], float)
    path = tmp_path / "resolved.toml"
    path.write_text(cfgm.to_toml(cfg))
    assert cfgm.load(str(path)) == cfg
    # text outside the Basic Multilingual Plane, and a DEL, survive (JSON would escape the former
    # as a surrogate pair, which TOML refuses)
    cfg = cfgm.load(TINY, ['run.out="runs/\U0001F681 \u00e9t\u00e9\\u007f"'])
    path.write_text(cfgm.to_toml(cfg), encoding="utf-8")
    assert cfgm.load(str(path)) == cfg and cfg["run"]["out"] == "runs/\U0001F681 \u00e9t\u00e9\x7f"


def test_flags_override_the_file(tmp_path):
    args = cli.build_parser().parse_args(["learn", "-c", TINY, "--budget", "5", "--seed", "3",
                                          "--surface", "silver", "--set", "learn.q=2"])
    cfg = cli.resolve(args)
    assert (cfg["learn"]["budget"], cfg["run"]["seed"], cfg["task"]["surface"], cfg["learn"]["q"]) \
        == (5, 3, "silver", 2)
    assert cfg["task"]["radius_m"] == 0.05  # from the file


def test_evaluate_writes_metrics_config_and_figure(tmp_path, capsys):
    out = str(tmp_path / "ev")
    rc = cli.main(["evaluate", "-c", TINY, "--gains", "expert", "--out", out])
    assert rc == 0
    text = capsys.readouterr().out
    assert "[task]" in text and "reward" in text  # resolved config printed, then metrics
    with open(os.path.join(out, "metrics.json")) as f:
        m = json.load(f)
    assert m["failed"] is False and m["reward"] < 0 and 0 < m["metrics"]["tracking_error_m"] < 0.5
    assert m["gains"][1] == 20.0  # expert Kt_yy
    assert cfgm.load(os.path.join(out, "config.toml"))["gains"]["base"] == "expert"
    assert os.path.getsize(os.path.join(out, "drawn_shape.png")) > 5000


def test_learn_section_is_boconfig():
    """[learn] holds every BOConfig field but dims and failure_value, with BOConfig's defaults, and
    the config builds the BOConfig the run uses."""
    from gp_jax import bo
    from mjx_hexa.app import learn

    keys = set(cfgm.DEFAULTS["learn"]) - {"space", "bounds", "first_point_default"}
    assert keys == set(bo.settings(exclude=("dims", "failure_value")))
    cfg = cfgm.load(None, ["learn.q=3", "learn.fit_warm_start=true", "learn.prior_params=[0.5, 2.0]"])
    config = learn.build_bo_config(cfg, 4)
    assert (config.q, config.fit_warm_start, config.prior_params) == (3, True, (0.5, 2.0))
    assert config.num_raw_samples == bo.BOConfig(dims=4).num_raw_samples  # BOConfig's default
    with pytest.raises(cfgm.ConfigError, match=r"learn\.failure_value: unknown key"):
        cfgm.validate({"learn": {"failure_value": -1.0}})  # the reward defines the failure score



def test_evaluate_physics_reaches_the_objective_and_bad_values_are_refused():
    """[evaluate] physics is the learn objective's step ("mjx" by default); other values are
    refused naming the key and the allowed ones."""
    from mjx_hexa.app import learn

    for value, expected in ((None, "mjx"), ("fused", "fused")):
        cfg = cfgm.load(None, [] if value is None else [f'evaluate.physics="{value}"'])
        task = learn.build_task(cfg)
        obj = learn.build_objective(cfg, learn.build_space(cfg), learn.build_spec(cfg, task))
        assert obj.options.physics == expected
    with pytest.raises(cfgm.ConfigError, match=r"evaluate\.physics.*fused"):
        cfgm.load(None, ['evaluate.physics="warp"'])
