"""The app subcommands of `mjx-hexa` (report, export, demo) and their help. What `learn` adds (the
final report, the best episode) is checked on test_resume.py's real run of tiny.toml."""

import os

import pytest

from mjx_hexa.app import cli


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
