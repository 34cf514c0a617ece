"""report.html: self-contained, shows what the run's files hold, and reloads only while the run is live."""

import json
import os
import re
import shutil

import numpy as np
import pytest

from mjx_hexa.app import LiveReport, NotARunError, cli, render_report, write_report
from mjx_hexa.app.rundir import read_log_lenient

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SMALL_STUDY = os.path.join(ROOT, "docs", "results", "hexarotor_small")
TINY_STUDY = os.path.join(ROOT, "docs", "examples", "study_tiny")
REFRESH = re.compile(r'<meta http-equiv="refresh" content="(\d+)">')
# The only URLs a page may hold: XML namespaces of the inline SVG (names, never fetched).
NAMESPACES = {"http://www.w3.org/2000/svg", "http://www.w3.org/1999/xlink",
              "http://www.w3.org/1999/02/22-rdf-syntax-ns#", "http://purl.org/dc/elements/1.1/",
              "http://creativecommons.org/ns#", "http://purl.org/dc/dcmitype/StillImage"}


def _records(run):
    with open(os.path.join(run, "log.jsonl")) as f:
        return [json.loads(s) for s in f.read().splitlines()[1:]]


def assert_self_contained(page):
    assert "<script" not in page and "<link" not in page and "<img" not in page and "@import" not in page
    assert re.findall(r'\b(?:src|href)="(?!#|data:)', page) == []  # only links inside the page
    assert set(re.findall(r"https?://[^\s\"'<>)]+", page)) <= NAMESPACES
    ids = re.findall(r'\bid="([^"]+)"', page)
    assert len(ids) == len(set(ids)), "ids must be unique across the inline figures"


def test_learn_report_is_self_contained_and_shows_the_log(fake_run, copy_of):
    run = copy_of(fake_run)
    page = open(write_report(run)).read()
    assert_self_contained(page)
    recs = _records(run)
    n_failed = sum(r["failed"] for r in recs)
    assert 0 < n_failed < len(recs)  # the stand-in objective fails on part of the space
    assert f'<span id="n-evals">{len(recs)}</span> / 12' in page
    assert f'<span id="n-failures">{n_failed}</span>' in page
    assert f"failed: lost_contact ({n_failed})" in page  # failures marked with their reason
    for fig in ("fig-learning-curve", "fig-gains-tried"):
        assert f'<figure id="{fig}"><svg class="plot"' in page
    assert "best_trace.npz" in page  # no recorded episode: says when it will be there
    # Best gains table in physical units: Kt_xx / (1.84 kg) for the default airframe.
    with open(os.path.join(run, "result.json")) as f:
        res = json.load(f)
    kt = res["best_gains"][0]
    assert f"<td>{kt:.4g}</td><td>{kt / 1.84:.4g}</td><td>N/m</td>" in page
    assert "[learn]" in page and "platform" in page  # the resolved config and the machine
    assert REFRESH.search(page) is None and 'id="status">finished' in page


def test_page_reloads_only_while_the_run_has_no_result(fake_run, copy_of):
    run = copy_of(fake_run)
    os.rename(os.path.join(run, "result.json"), os.path.join(run, "result.json.later"))
    page = render_report(run, refresh_s=2)
    assert REFRESH.search(page).group(1) == "2" and "running; this page reloads every 2 s" in page
    os.rename(os.path.join(run, "result.json.later"), os.path.join(run, "result.json"))
    assert REFRESH.search(render_report(run)) is None


def test_a_line_being_written_is_left_out(fake_run, copy_of):
    run = copy_of(fake_run)
    n = len(_records(run))
    with open(os.path.join(run, "log.jsonl"), "a") as f:
        f.write('{"type":"eval","index":' + str(n) + ',"rou')  # a write in flight, no newline yet
    header, recs = read_log_lenient(os.path.join(run, "log.jsonl"))
    assert header["type"] == "header" and len(recs) == n
    assert f'<span id="n-evals">{n}</span>' in render_report(run)


def test_study_report_from_phase_json_only(copy_of):
    st = copy_of(SMALL_STUDY)  # a real CPU study: JSON results, no NPZ histories committed
    page = open(write_report(st)).read()
    assert_self_contained(page)
    assert REFRESH.search(page) is None  # no progress.json: a study written before live reports
    for text in ("<h3>baselines", "<h3>batch", "<h3>robust", "<h3>gradient", "q = 64",
                 'id="fig-learning-curve"', 'id="fig-gains-tried"', "Kv_y", "N s/m"):
        assert text in page, text
    bat = json.load(open(os.path.join(st, "batch.json")))
    assert f"{np.mean(bat['variants'][0]['best_reward']):.3f}" in page


def test_study_report_with_histories_and_live_progress(copy_of):
    st = copy_of(TINY_STUDY)
    page = render_report(st)
    for fig in ("fig-learning-curve", "fig-drawn-shape", "fig-contact-force", "fig-gains-tried"):
        assert f'<figure id="{fig}"><svg class="plot"' in page, fig
    prot = json.load(open(os.path.join(st, "protocol.json")))
    for m in prot["methods"]:
        assert f"{m}: median best so far" in page
    assert REFRESH.search(page) is None and '<span id="n-phases">2</span>' in page
    with open(os.path.join(st, "progress.json"), "w") as f:
        json.dump(dict(phases=["baselines", "protocol"], phase="protocol", round=3, rounds=9,
                       seconds=0.4, finished=False), f)
    live = render_report(st)
    assert REFRESH.search(live) and '<span id="study-round">3</span> / 9' in live


def test_a_folder_that_is_not_a_run_is_refused(tmp_path, capsys):
    with pytest.raises(NotARunError, match="RUN_DIR: .* holds neither a learn run"):
        render_report(str(tmp_path))
    assert cli.main(["report", str(tmp_path)]) == 2
    assert "mjx-hexa report: error: RUN_DIR" in capsys.readouterr().err
    assert cli.main(["report", str(tmp_path / "missing")]) == 2


def test_live_report_is_throttled_but_always_written_at_the_end(fake_run, copy_of):
    run = copy_of(fake_run)
    live = LiveReport(min_interval_s=3600.0)
    assert live(run) is not None and live(run) is None and live(run, finished=True) is not None
    assert live.writes == 2
    broken = LiveReport(echo=lambda m: msgs.append(m))
    msgs = []
    shutil.rmtree(run)
    assert broken(run, finished=True) is None and len(msgs) == 1  # never stops the run


def test_study_runs_are_labelled_per_seed():
    """A study's best-gains arrays hold cells x seeds runs (seed fastest), not one row per cell."""
    from mjx_hexa.app.report import _run_labels

    cells = [["circle", "silver"], ["square", "silver"]]
    labels = _run_labels(cells, 6)
    assert labels[0] == ["circle", "silver", "seed 0"] and labels[3] == ["square", "silver", "seed 0"]
    assert len(labels) == 6 and labels[5] == ["square", "silver", "seed 2"]
    assert _run_labels(cells, 2) == cells


def test_batch_curves_take_failures_from_the_flags_not_the_score():
    """A batch history with failure flags: the failed episode is left out of the best-so-far curve
    and marked, whatever its reward; without flags (older folders) the failure reward marks it."""
    from types import SimpleNamespace

    from mjx_hexa.app.report import _study_curves

    y = np.array([[-9.0, -5.0, -7.0]])
    flagged = SimpleNamespace(phases={}, arrays={"batch": {"q2/y": y, "q2/failed": np.array([[False, True, False]])}})
    series, failures, _ = _study_curves(flagged)
    np.testing.assert_array_equal(series[0]["y"], [-9.0, -9.0, -7.0])
    assert [list(idx) for _, idx in failures] == [[1]]
    old = SimpleNamespace(phases={}, arrays={"batch": {"q2/y": np.array([[-9.0, -100.0, -7.0]])}})
    series, failures, _ = _study_curves(old)
    np.testing.assert_array_equal(series[0]["y"], [-9.0, -9.0, -7.0])
    assert [list(idx) for _, idx in failures] == [[1]]
