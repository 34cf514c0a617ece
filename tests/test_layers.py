"""The architecture as facts: imports point one way (app -> learning -> sim and gp_jax), the library
never imports the studies, no import cycle, and importing the packages changes no process state."""

import ast
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
# What each layer may import from the project (itself included); nothing else of it.
ALLOWED = {
    "gp_jax": ("gp_jax",),
    "mjx_hexa.lazy": (),  # the packages' lazy exports: a leaf, below the layers that use it
    "mjx_hexa.sim": ("mjx_hexa.sim",),
    "mjx_hexa.learning": ("mjx_hexa.learning", "mjx_hexa.sim", "gp_jax", "mjx_hexa.lazy"),
    "mjx_hexa.app": ("mjx_hexa.app", "mjx_hexa.learning", "mjx_hexa.sim", "gp_jax", "mjx_hexa.lazy"),
    "mjx_hexa": ("mjx_hexa.app",),  # __init__ (the sim API, loaded by name) and __main__ (the CLI)
}
PROJECT = ("mjx_hexa", "gp_jax", "experiments")


def _modules():
    """{module name: path} of the library (mjx_hexa, gp_jax)."""
    out = {}
    for pkg in ("mjx_hexa", "gp_jax"):
        for path in (ROOT / pkg).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _imports(name, path, modules):
    """Project modules that `name` imports anywhere in its file (function bodies included)."""
    is_pkg = path.name == "__init__.py"
    package = name if is_pkg else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            for a in node.names:  # `from pkg import sub` imports the submodule pkg.sub
                found.add(f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base)
    return {m for m in found if m.split(".")[0] in PROJECT}


@pytest.fixture(scope="module")
def graph():
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def _layer(name):
    for layer in sorted(ALLOWED, key=len, reverse=True):
        if name == layer or name.startswith(layer + "."):
            return layer
    raise AssertionError(f"{name}: in no layer")


def test_imports_point_one_way(graph):
    # `import mjx_hexa` is the simulator's API (the package root re-exports mjx_hexa.sim)
    as_sim = lambda i: "mjx_hexa.sim" if i == "mjx_hexa" else i  # noqa: E731
    bad = [f"{m} imports {i}" for m, deps in graph.items() for i in deps
           if not any(as_sim(i) == a or as_sim(i).startswith(a + ".") for a in ALLOWED[_layer(m)])]
    assert bad == []
    assert not any(i.startswith("experiments") for deps in graph.values() for i in deps)


def _cycles(graph):
    """Import cycles of a {module: imported modules} graph, each as [m, ..., m]."""
    state, stack, cycles = {}, [], []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if d not in graph:
                continue
            if state.get(d) == "open":
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = "done"

    for m in sorted(graph):
        if m not in state:
            visit(m)
    return cycles


def test_no_import_cycle(graph):
    assert _cycles(graph) == []
    # the finder finds one (the pre-rebuild task <-> trajectories pair, for instance)
    assert _cycles({"a.task": {"a.trajectories"}, "a.trajectories": {"a.task"}}) == [
        ["a.task", "a.trajectories", "a.task"]]


def test_the_walk_sees_imports(graph):
    """The checks above can fail: the walk finds the known arrows."""
    assert "mjx_hexa.sim.rollout" in graph["mjx_hexa.learning.objective"]
    assert "mjx_hexa.learning.driver" in graph["mjx_hexa.app.learn"]
    assert "gp_jax.bo" in graph["mjx_hexa.learning.driver"]


def test_importing_changes_no_process_state():
    code = ("import jax, sys; out = sys.stdout\n"
            "import gp_jax, mjx_hexa, mjx_hexa.sim, mjx_hexa.learning, mjx_hexa.app.cli, mjx_hexa.app.learn\n"
            "import experiments.hexarotor.run, experiments.random_functions.run\n"
            "assert not jax.config.read('jax_enable_x64'), 'an import switched x64 on'\n"
            "assert sys.stdout is out\n"
            "import numpy as np\n"
            "from gp_jax import bo\n"
            "try:\n"
            "    bo.init(bo.BOConfig(dims=1), np.array([[0.0], [1.0]]), jax.random.PRNGKey(0))\n"
            "except RuntimeError as e:\n"
            "    assert 'gp_jax.float64()' in str(e), e\n"
            "else:\n"
            "    raise AssertionError('bo.init ran in 32-bit mode')\n"
            "with gp_jax.float64():\n"
            "    s = bo.init(bo.BOConfig(dims=1), np.array([[0.0], [1.0]]), jax.random.PRNGKey(0))\n"
            "assert s.X.dtype == np.float64\n"
            "print('CLEAN')\n")
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=300, cwd=ROOT)
    assert p.returncode == 0 and "CLEAN" in p.stdout, p.stderr[-2000:]


def test_public_api_names():
    """The names users import keep working from the package roots (see CHANGELOG.md)."""
    import gp_jax
    import mjx_hexa as mh

    for n in ("make_scene", "make_task", "evaluate", "rollout", "batch_rollout", "spec_for",
              "search_space", "DEFAULT_GAINS", "GAIN_BOUNDS", "NUM_GAINS", "FAILURE_REWARD",
              "FAILURE_NAMES", "Metrics", "EpisodeSpec"):
        assert hasattr(mh, n), n
    for n in ("init", "propose", "ask", "tell", "run_bo", "next_candidates", "BOConfig", "float64"):
        assert hasattr(gp_jax, n), n
    assert np.asarray(mh.DEFAULT_GAINS).shape == (mh.NUM_GAINS,)
