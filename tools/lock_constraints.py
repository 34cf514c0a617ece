"""Write constraints.txt: the exact installed versions of the project's dependencies (runtime and
the extras named), followed transitively, as pip constraints. `make lock` runs it in a fresh venv
where the package was installed unpinned; run with the interpreter whose versions you want pinned.

  python tools/lock_constraints.py [--extras test,progress] [--out constraints.txt]
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import platform
import re
import sys
import tomllib

from packaging.requirements import Requirement


def norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def closure(requirements: list[str]) -> dict[str, str]:
    """{distribution: version} of every installed distribution the requirements pull in."""
    seen: dict[str, str] = {}
    stack = [(Requirement(r), "") for r in requirements]
    env = {"python_version": platform.python_version().rsplit(".", 1)[0]}
    while stack:
        req, extra = stack.pop()
        if req.marker and not req.marker.evaluate({**env, "extra": extra}):
            continue
        try:
            dist = md.distribution(req.name)
        except md.PackageNotFoundError:
            sys.exit(f"lock: {req.name} is required but not installed; install the package first")
        key = norm(req.name)
        new_extras = set(req.extras) - {e for e in seen.get(key + "[]", "").split(",") if e}
        if key in seen and not new_extras:
            continue
        seen[key] = dist.version
        seen[key + "[]"] = ",".join(sorted(set(seen.get(key + "[]", "").split(",")) | set(req.extras)))
        for r in dist.requires or []:
            sub = Requirement(r)
            for e in [""] + sorted(req.extras):
                if not sub.marker or sub.marker.evaluate({**env, "extra": e}):
                    stack.append((sub, e))
                    break
    return {k: v for k, v in seen.items() if not k.endswith("[]")}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--extras", default="test,progress")
    ap.add_argument("--out", default="constraints.txt")
    args = ap.parse_args(argv)
    with open("pyproject.toml", "rb") as f:
        project = tomllib.load(f)["project"]
    reqs = list(project["dependencies"])
    for extra in filter(None, args.extras.split(",")):
        reqs += project["optional-dependencies"][extra]
    pins = closure(reqs)
    lines = ["# Exact versions of mjx-hexa's dependencies (runtime and the extras "
             f"{args.extras}), as installed with",
             f"# Python {platform.python_version()} on {platform.system()} {platform.machine()}. "
             "Every make target installs with -c constraints.txt;",
             "# `make lock` refreshes this file (fresh venv, unpinned install, then this script: "
             "tools/lock_constraints.py)."]
    lines += [f"{k}=={v}" for k, v in sorted(pins.items())]
    with open(args.out, "w") as f:
        f.write("\n".join(lines) + "\n")
    print(f"wrote {args.out}: {len(pins)} pins")


if __name__ == "__main__":
    main()
