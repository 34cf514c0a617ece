"""How big an XLA program is, from its HLO text: dump it with

  XLA_FLAGS="--xla_dump_to=DIR --xla_dump_hlo_as_text" python -m experiments.hexarotor.run ...
  python tools/hlo_summary.py DIR/module_*.jit__bo_round.before_optimizations.txt [--top 5] [--json out.json]

Counts the HLO instructions (the `name = shape op(...)` lines of every computation) and lists the
largest arrays named anywhere in the text, by element count, with their size at the element type's
width. docs/latency.md compares the q = 16 and q = 256 batch programs with it ("The q = 256 batch
program on the GPU").
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys

_INSTRUCTION = re.compile(r"^\s*(ROOT\s+)?[%\w.\-]+\s*=\s*\S")
_ARRAY = re.compile(r"\b(pred|s8|u8|s16|u16|f16|bf16|s32|u32|f32|s64|u64|f64|c64|c128)\[([0-9,]*)\]")
_BYTES = {"pred": 1, "s8": 1, "u8": 1, "s16": 2, "u16": 2, "f16": 2, "bf16": 2, "s32": 4, "u32": 4,
          "f32": 4, "s64": 8, "u64": 8, "f64": 8, "c64": 8, "c128": 16}


def summarize(text: str, top: int = 5) -> dict:
    """{"instructions": n, "largest": [[dtype, shape (list), megabytes], ...]} of an HLO module's text,
    the `top` largest distinct arrays first."""
    instructions = sum(1 for line in text.splitlines() if _INSTRUCTION.match(line))
    arrays = set()
    for dtype, dims in _ARRAY.findall(text):
        shape = tuple(int(d) for d in dims.split(",") if d)
        arrays.add((math.prod(shape) * _BYTES[dtype], dtype, shape))
    largest = sorted(arrays, key=lambda a: (-a[0], a[1], a[2]))[:top]
    return dict(instructions=instructions, largest=[[d, list(s), b / 1e6] for b, d, s in largest])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("hlo", help="an HLO text file (--xla_dump_hlo_as_text)")
    ap.add_argument("--top", type=int, default=5, help="how many of the largest arrays to list")
    ap.add_argument("--json", help="also write the summary here")
    a = ap.parse_args(argv)
    if a.top < 0:
        ap.error(f"--top: must be >= 0, got {a.top}")
    try:
        with open(a.hlo, errors="replace") as f:
            s = summarize(f.read(), a.top)
    except OSError as err:
        print(f"hlo_summary: cannot read {a.hlo}: {err}", file=sys.stderr)
        return 2
    if s["instructions"] == 0:
        print(f"hlo_summary: {a.hlo} has no HLO instructions (dump with --xla_dump_hlo_as_text)", file=sys.stderr)
        return 2
    print(f"{s['instructions']} HLO instructions")
    for dtype, shape, mb in s["largest"]:
        print(f"  {dtype}[{','.join(map(str, shape))}]  {mb:.1f} MB")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(s, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
