"""tools/compare_runs.py: two runs are the same when only times and paths differ, and any other
difference is reported with its place and size (exit 1)."""

import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tools"))
import compare_runs  # noqa: E402


def _log(path, rows):
    with open(path, "w") as f:
        f.writelines(json.dumps(r) + "\n" for r in rows)


def test_logs_equal_but_for_times_and_paths_are_the_same(tmp_path, capsys):
    header = dict(type="header", config=dict(run=dict(out="a", seed=0)))
    row = dict(type="eval", index=0, x=[1.0, 2.0], task=dict(shape="circle"), reward=-3.5, elapsed_s=0.1)
    _log(tmp_path / "a", [header, row])
    _log(tmp_path / "b", [dict(header, config=dict(run=dict(out="b", seed=0))), dict(row, elapsed_s=9.0)])
    assert compare_runs.main([str(tmp_path / "a"), str(tmp_path / "b")]) == 0
    assert capsys.readouterr().out.strip() == "same"


def test_a_changed_value_is_reported_with_its_place_and_size(tmp_path, capsys):
    row = dict(type="eval", x=[1.0, 2.0], metrics=dict(terms=dict(gains=-0.5)), seed=0)
    _log(tmp_path / "a", [row])
    _log(tmp_path / "b", [dict(row, x=[1.0, 2.25], seed=1)])
    assert compare_runs.main([str(tmp_path / "a"), str(tmp_path / "b")]) == 1
    out = capsys.readouterr().out
    assert "line 0/x: max abs difference 0.25" in out and "line 0/seed" in out and "2 difference(s)" in out


def test_folders_compare_json_and_npz_and_skip_wall_times(tmp_path, capsys):
    for name, value, wall in (("a", 1.0, 5.0), ("b", 1.0, 7.0)):
        d = tmp_path / name
        d.mkdir()
        (d / "batch.json").write_text(json.dumps(dict(variants=[dict(q=16, best=[value], compile_s=wall)],
                                                      phase_wall_s=wall)))
        np.savez(d / "batch.npz", y=np.array([value, np.nan]))
    assert compare_runs.main([str(tmp_path / "a"), str(tmp_path / "b")]) == 0
    np.savez(tmp_path / "b" / "batch.npz", y=np.array([1.0 + 2.0**-40, np.nan]))
    assert compare_runs.main([str(tmp_path / "a"), str(tmp_path / "b")]) == 1
    assert "batch.npz/y: max abs difference 9.09e-13" in capsys.readouterr().out
