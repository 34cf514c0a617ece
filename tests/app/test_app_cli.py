"""The app subcommands of `mjx-hexa` (report, export, demo) and what `learn` adds: a live report and
the recorded episode of the best gains (one real MJX run of tiny.toml)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from mjx_hexa.app import cli

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TINY = os.path.join(ROOT, "mjx_hexa", "configs", "tiny.toml")


@pytest.mark.parametrize("sub, words", [
    (None, ["report", "export", "demo"]),
    ("report", ["RUN_DIR", "report.html", "self-contained", "--refresh-s"]),
    ("export", ["--format", "ros2", "ros__parameters", "N m s/rad", "--node-name"]),
    ("demo", ["--preset", "drawn_shapes.png"]),
    ("learn", ["--no-report", "--report-every-s"]),
])
def test_help_mentions_what_matters(sub, words, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(([sub] if sub else []) + ["--help"])
    assert e.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for w in words:
        assert w in text


def test_report_command(fake_run, copy_of, capsys):
    run = copy_of(fake_run)
    assert cli.main(["report", run, "--refresh-s", "7"]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {os.path.join(run, 'report.html')}"
    assert cli.main(["report", run, "--refresh-s", "0"]) == 2
    assert "--refresh-s: must be >= 1" in capsys.readouterr().err


@pytest.fixture(scope="module")
def real_run(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("real") / "run")
    env = dict(os.environ, JAX_PLATFORMS="cpu", CI="true")
    env.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(ROOT, ".jax_cache"))
    p = subprocess.run([sys.executable, "-m", "mjx_hexa", "learn", "-c", TINY, "-q", "--out", out],
                       env=env, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "report.html, best_trace.npz" in p.stdout
    return out


def test_learn_writes_the_final_report_and_the_best_episode(real_run):
    with open(os.path.join(real_run, "result.json")) as f:
        res = json.load(f)
    with np.load(os.path.join(real_run, "best_trace.npz")) as z:
        tr = {k: z[k] for k in z.files}
    assert int(tr["evaluation"]) == res["best_index"]
    np.testing.assert_array_equal(tr["gains"], res["best_gains"])
    # The recorded re-simulation is the logged episode: same E_t (another program: float noise).
    np.testing.assert_allclose(float(tr["tracking_error_m"]), res["best_tracking_error_m"], rtol=1e-3)
    assert tr["tracing"].sum() > 10 and tr["tool_pos"].shape == tr["surface_pos"].shape
    assert res["controller"] == dict(mass_kg=1.84, inertia_kgm2=[0.05097, 0.05027, 0.09434],
                                     parameterisation="source")
    page = open(os.path.join(real_run, "report.html")).read()
    assert 'id="status">finished' in page and 'http-equiv="refresh"' not in page
    for fig in ("fig-learning-curve", "fig-drawn-shape", "fig-contact-force", "fig-gains-tried"):
        assert f'<figure id="{fig}">' in page
    assert '<span id="n-evals">8</span> / 8' in page


def test_demo_command_runs_the_demo(monkeypatch, capsys):
    from mjx_hexa.app import demo

    seen = []
    monkeypatch.setattr(demo, "main", lambda argv: seen.append(argv))
    assert cli.main(["demo", "--preset", "fast", "--out", "x"]) == 0
    assert seen == [["--preset", "fast", "--out", "x"]]


def test_shipped_configs_are_found_by_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # outside the repository: no mjx_hexa/configs/ here
    for name in ("tiny", "tiny.toml"):
        args = cli.build_parser().parse_args(["learn", "-c", name])
        assert cli.resolve(args)["learn"]["budget"] == 8  # tiny.toml's
    (tmp_path / "tiny").write_text("[learn]\nbudget = 5\nn_init = 2\n")  # a file of that name wins
    assert cli.resolve(cli.build_parser().parse_args(["learn", "-c", "tiny"]))["learn"]["budget"] == 5
    assert cli.main(["learn", "-c", "no_such_config"]) == 2
