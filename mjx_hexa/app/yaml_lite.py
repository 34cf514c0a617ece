"""The small YAML subset the gains export writes, and a reader for exactly that subset.

Written: nested block mappings (2-space indent), flow lists of scalars, and scalars (double-quoted
strings, numbers that always carry a '.' or an exponent sign so that YAML 1.1 and 1.2 readers both
see floats, true/false, null). Not a general YAML parser (no PyYAML dependency for one file format).
"""

from __future__ import annotations

import json
import math
import re


def scalar(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return ".nan"
        if math.isinf(v):
            return ".inf" if v > 0 else "-.inf"
        r = repr(v)
        if "e" in r:
            mant, exp = r.split("e")
            if "." not in mant:
                mant += ".0"
            if exp[0] not in "+-":
                exp = "+" + exp
            return f"{mant}e{exp}"
        return r
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid double-quoted YAML scalar
    raise TypeError(f"yaml_lite: cannot write {type(v).__name__} {v!r}")


def dump(doc: dict, indent: int = 0) -> str:
    """YAML text of a dict of dicts, lists of scalars and scalars (keys: plain words)."""
    lines = []
    pad = " " * indent
    for k, v in doc.items():
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.\-]*", str(k)):
            raise ValueError(f"yaml_lite: key {k!r} is not a plain word")
        if isinstance(v, dict):
            lines.append(f"{pad}{k}:" + ("" if v else " {}"))
            if v:
                lines.append(dump(v, indent + 2).rstrip("\n"))
        elif isinstance(v, (list, tuple)):
            lines.append(f"{pad}{k}: [" + ", ".join(scalar(x) for x in v) + "]")
        else:
            lines.append(f"{pad}{k}: {scalar(v)}")
    return "\n".join(lines) + "\n"


_FLOAT = re.compile(r"[-+]?(\d+\.\d*|\.\d+|\d+)([eE][-+]?\d+)?")


def parse_scalar(text: str):
    t = text.strip()
    if t.startswith('"'):
        return json.loads(t)
    if t.startswith("'"):
        return t[1:-1].replace("''", "'")
    if t in ("null", "~", ""):
        return None
    if t in ("true", "false"):
        return t == "true"
    if t in (".nan", ".inf", "-.inf", "+.inf"):
        return float(t.replace(".", ""))
    if re.fullmatch(r"[-+]?\d+", t):
        return int(t)
    if _FLOAT.fullmatch(t):
        return float(t)
    return t


def _split_flow(body: str) -> list[str]:
    items, cur, quote = [], "", False
    for ch in body:
        if ch == '"' and not cur.endswith("\\"):
            quote = not quote
        if ch == "," and not quote:
            items.append(cur)
            cur = ""
        else:
            cur += ch
    if cur.strip():
        items.append(cur)
    return items


def load(text: str) -> dict:
    """Read YAML written by `dump` (comments and blank lines allowed)."""
    root: dict = {}
    stack = [(-1, root)]
    for no, raw in enumerate(text.splitlines(), 1):
        if not raw.strip() or raw.lstrip().startswith("#"):
            continue
        indent = len(raw) - len(raw.lstrip(" "))
        key, sep, rest = raw.strip().partition(":")
        if not sep:
            raise ValueError(f"yaml_lite: line {no}: expected 'key: value', got {raw!r}")
        while stack[-1][0] >= indent:
            stack.pop()
        parent = stack[-1][1]
        rest = rest.strip()
        if rest == "":
            parent[key] = {}
            stack.append((indent, parent[key]))
        elif rest == "{}":
            parent[key] = {}
        elif rest.startswith("["):
            if not rest.endswith("]"):
                raise ValueError(f"yaml_lite: line {no}: unterminated flow list")
            parent[key] = [parse_scalar(x) for x in _split_flow(rest[1:-1])]
        else:
            parent[key] = parse_scalar(rest)
    return root
