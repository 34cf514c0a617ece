"""The `mjx-hexa` command line: help, evaluate, config round trip, study dispatch."""

import json
import os
import subprocess
import sys

import pytest

from mjx_hexa.app import cli
from mjx_hexa.app import config as cfgm

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = os.path.join(ROOT, "mjx_hexa", "configs", "tiny.toml")


@pytest.mark.parametrize("sub, words", [
    (None, ["evaluate", "learn", "study", "render", "--config"]),
    ("learn", ["--resume", "--repair-log", "--budget", "log.jsonl", "--set"]),
    ("evaluate", ["--gains", "metrics.json"]),
    ("render", ["MUJOCO_GL", "--from-run", "episode.gif"]),
    ("study", ["hexarotor", "random-functions"]),
])
def test_help_mentions_what_matters(sub, words, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(([sub] if sub else []) + ["--help"])
    assert e.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for w in words:
        assert w in text


def test_console_script_is_installed():
    exe = os.path.join(os.path.dirname(sys.executable), "mjx-hexa")
    p = subprocess.run([exe, "--help"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "learn" in p.stdout
    p = subprocess.run([exe, "learn", "--budget", "0"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "learn.budget" in p.stderr and "Traceback" not in p.stderr


def test_resolved_config_round_trips(tmp_path):
    cfg = cfgm.load(TINY, ["learn.budget=12", "task.surface=1.2", "run.out='x'"])
    assert cfg["learn"]["budget"] == 12 and cfg["task"]["surface"] == 1.2 and cfg["run"]["out"] == "x"
    path = tmp_path / "resolved.toml"
    path.write_text(cfgm.to_toml(cfg))
    assert cfgm.load(str(path)) == cfg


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


def test_study_dispatches_to_the_hexarotor_runner(tmp_path, capsys):
    bad = tmp_path / "s.toml"
    bad.write_text("budgte = 3\n")  # an unknown field
    rc = cli.main(["study", "hexarotor", "--config", str(bad), "--out", str(tmp_path / "o")])
    assert rc == 2  # the runner's own validation, passed through as the exit code


def test_study_random_functions_help(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["study", "random-functions", "--help"])
    assert e.value.code == 0 and "--config" in capsys.readouterr().out
