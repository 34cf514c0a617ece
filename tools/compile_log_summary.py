"""Where a process's start went, from JAX's compile log: run anything with JAX_LOG_COMPILES=1, then

  JAX_LOG_COMPILES=1 mjx-hexa learn -c mjx_hexa/configs/learn_reference.toml > learn.log 2>&1
  python tools/compile_log_summary.py learn.log [--top 15] [--json out.json]

Sums JAX's "Finished tracing ...", "Finished jaxpr to MLIR module conversion ..." and "Finished
XLA compilation of ..." lines per stage (an XLA line is a compile or a persistent-cache load: the
log says which on the line before it, "Persistent compilation cache hit"), counts the cache hits,
and lists the slowest entries. On one H200 the warm all-GPU reference learn spent 1.0 and 2.0 s
loading its two round programs from the cache (docs/latency.md, "The warm start").
"""

from __future__ import annotations

import argparse
import collections
import json
import re
import sys

_FINISHED = re.compile(r"Finished (tracing \+ transforming|tracing|jaxpr to MLIR module conversion|XLA compilation of)"
                       r" (\S+?)(?: for \w+)? in ([0-9.eE+-]+) sec")
_HIT = re.compile(r"Persistent compilation cache hit for '([^']+)'")
STAGES = {"tracing": "trace", "tracing + transforming": "trace", "jaxpr to MLIR module conversion": "lower",
          "XLA compilation of": "compile"}


def summarize(lines, top: int = 15) -> dict:
    """{stage: {"seconds", "count"}} for trace / lower / compile, the persistent-cache hits, and the
    `top` slowest entries as [seconds, stage, name]."""
    total, count, entries, hits = collections.Counter(), collections.Counter(), [], 0
    for line in lines:
        if _HIT.search(line):
            hits += 1
            continue
        m = _FINISHED.search(line)
        if m is None:
            continue
        stage, name, seconds = STAGES[m.group(1)], m.group(2), float(m.group(3))
        total[stage] += seconds
        count[stage] += 1
        entries.append([seconds, stage, name])
    entries.sort(key=lambda e: -e[0])
    return dict(stages={s: dict(seconds=round(total[s], 4), count=count[s]) for s in ("trace", "lower", "compile")},
                cache_hits=hits, slowest=entries[:top])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("log", help="a log written with JAX_LOG_COMPILES=1")
    ap.add_argument("--top", type=int, default=15, help="how many of the slowest entries to list")
    ap.add_argument("--json", help="also write the summary here")
    a = ap.parse_args(argv)
    if a.top < 0:
        ap.error(f"--top: must be >= 0, got {a.top}")
    try:
        with open(a.log, errors="replace") as f:
            s = summarize(f, a.top)
    except OSError as err:
        print(f"compile_log_summary: cannot read {a.log}: {err}", file=sys.stderr)
        return 2
    if not any(v["count"] for v in s["stages"].values()):
        print(f"compile_log_summary: {a.log} has no JAX compile lines (run with JAX_LOG_COMPILES=1)", file=sys.stderr)
        return 2
    for stage, v in s["stages"].items():
        print(f"{stage:8s} {v['seconds']:8.3f} s in {v['count']} entries")
    print(f"persistent-cache hits: {s['cache_hits']}")
    for seconds, stage, name in s["slowest"]:
        print(f"  {seconds:8.3f} s  {stage:8s} {name}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(s, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
