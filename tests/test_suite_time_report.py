"""tools/suite_time_report.py: the workers' compile reports merged and summed per test file."""

import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tools"))
import suite_time_report  # noqa: E402

GW0 = {"(collection)": dict(trace_s=1.0, lower_s=0.0, compile_s=2.0, compiled=[]),
       "tests/a.py::t1": dict(wall_s=3.0, trace_s=0.5, lower_s=0.25, compile_s=2.0, compiled=[]),
       "tests/b.py::t1": dict(wall_s=10.0, trace_s=1.0, lower_s=1.0, compile_s=6.0, compiled=[])}
GW1 = {"tests/a.py::t2": dict(wall_s=1.5, trace_s=0.0, lower_s=0.0, compile_s=0.0, compiled=[]),
       "(between tests)": dict(trace_s=0.0, lower_s=0.0, compile_s=1.0, compiled=[])}


def test_files_are_summed_over_workers_and_ranked_by_time(tmp_path, capsys):
    s = suite_time_report.summarize([GW0, GW1])
    assert s["total"] == dict(wall_s=14.5, compile_s=8.0, trace_lower_s=2.75, tests=3)
    assert s["files"] == [["tests/b.py", dict(wall_s=10.0, compile_s=6.0, trace_lower_s=2.0, tests=1)],
                          ["tests/a.py", dict(wall_s=4.5, compile_s=2.0, trace_lower_s=0.75, tests=2)]]
    paths = []
    for i, r in enumerate((GW0, GW1)):
        paths.append(str(tmp_path / f"r.json.gw{i}"))
        with open(paths[-1], "w") as f:
            json.dump(r, f)
    assert suite_time_report.main(paths + ["--top", "1"]) == 0
    out = capsys.readouterr().out
    assert "3 tests: 14 s of test time" in out and "tests/b.py" in out and "tests/a.py" not in out
    (tmp_path / "bad.json").write_text("{")
    assert suite_time_report.main([str(tmp_path / "bad.json")]) == 2
    assert "cannot read" in capsys.readouterr().err
