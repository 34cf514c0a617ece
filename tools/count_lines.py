"""Code lines of the learning side (issue 12's measure): lines that hold a token other than a
comment, a docstring (a string statement), a newline or indentation.

  python tools/count_lines.py            # the learning side's files (LEARNING_SIDE), per file and total
  python tools/count_lines.py FILE...    # the given files
"""

import ast
import io
import sys
import tokenize

# The files issue 12 counts (its list: config and CLI glue, driver, objective, run log, reward,
# both studies' run and config, the BO settings), plus the studies' shared config base.
LEARNING_SIDE = (
    "mjx_hexa/app/learn.py", "mjx_hexa/app/config.py", "mjx_hexa/learning/__init__.py",
    "mjx_hexa/learning/driver.py", "mjx_hexa/learning/objective.py", "mjx_hexa/learning/runlock.py",
    "mjx_hexa/learning/runlog.py", "mjx_hexa/sim/rewards.py", "experiments/hexarotor/run.py",
    "experiments/hexarotor/config.py", "experiments/random_functions/run.py",
    "experiments/random_functions/config.py", "gp_jax/bo.py", "mjx_hexa/lazy.py",
    "experiments/study_config.py",
)


def code_lines(text: str) -> int:
    docstrings = set()
    for node in ast.walk(ast.parse(text)):
        body = getattr(node, "body", None)
        for stmt in body if isinstance(body, list) else ():
            if (isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant)
                    and isinstance(stmt.value.value, str)):
                docstrings.update(range(stmt.lineno, stmt.end_lineno + 1))
    skip = (tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT,
            tokenize.ENDMARKER)
    lines = set()
    for tok in tokenize.generate_tokens(io.StringIO(text).readline):
        if tok.type not in skip:
            lines.update(n for n in range(tok.start[0], tok.end[0] + 1) if n not in docstrings)
    return len(lines)


def main(paths) -> int:
    total = 0
    for path in paths:
        with open(path, encoding="utf-8") as f:
            n = code_lines(f.read())
        total += n
        print(f"{n:5d} {path}")
    print(f"{total:5d} total")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:] or LEARNING_SIDE))
