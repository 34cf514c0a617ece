"""Where the test suite's time went, from the compile report of `tests/conftest.py`:

  CI=true MJX_HEXA_TEST_COMPILE_REPORT=/tmp/report.json bash .ci/run
  python tools/suite_time_report.py /tmp/report.json.gw* [--top 10] [--json out.json]

Merges the workers' files and sums each test file's rows: its tests' wall time, XLA's compile time
(compiles and persistent-cache loads) and the tracing and lowering time, slowest file first, with
the suite's totals. docs/testing.md quotes it.
"""

from __future__ import annotations

import argparse
import json
import sys


def summarize(reports, top: int = 10) -> dict:
    """{"total": {...}, "files": [[file, {...}], ...]} of the per-test rows of the given reports
    (dicts {nodeid: {"wall_s", "compile_s", "trace_s", "lower_s", ...}}), the `top` files by wall time."""
    files: dict = {}
    for report in reports:
        for nodeid, row in report.items():
            if "::" not in nodeid:  # collection and the gaps between tests
                continue
            f = files.setdefault(nodeid.split("::")[0], dict(wall_s=0.0, compile_s=0.0, trace_lower_s=0.0, tests=0))
            f["wall_s"] += row.get("wall_s", 0.0)
            f["compile_s"] += row.get("compile_s", 0.0)
            f["trace_lower_s"] += row.get("trace_s", 0.0) + row.get("lower_s", 0.0)
            f["tests"] += 1
    total = {k: sum(f[k] for f in files.values()) for k in ("wall_s", "compile_s", "trace_lower_s", "tests")}
    ranked = sorted(files.items(), key=lambda kv: (-kv[1]["wall_s"], kv[0]))[:top]
    return dict(total=total, files=[[name, f] for name, f in ranked])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("reports", nargs="+", help="the report's files, one per xdist worker")
    ap.add_argument("--top", type=int, default=10, help="how many files to list")
    ap.add_argument("--json", help="also write the summary here")
    a = ap.parse_args(argv)
    if a.top < 0:
        ap.error(f"--top: must be >= 0, got {a.top}")
    try:
        reports = []
        for path in a.reports:
            with open(path) as f:
                reports.append(json.load(f))
    except (OSError, json.JSONDecodeError) as err:
        print(f"suite_time_report: cannot read {path}: {err}", file=sys.stderr)
        return 2
    s = summarize(reports, a.top)
    t = s["total"]
    print(f"{t['tests']} tests: {t['wall_s']:.0f} s of test time, {t['compile_s']:.0f} s XLA compile, "
          f"{t['trace_lower_s']:.0f} s trace and lower")
    for name, f in s["files"]:
        print(f"  {f['wall_s']:7.1f} s  compile {f['compile_s']:6.1f} s  {name}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(s, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
