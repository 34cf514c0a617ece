"""examples/own_airframe.py (a heavier airframe, its own rotor layout, a figure-eight, model mismatch)
runs end to end with a tiny budget and reports E_t of the default and the learned gains."""

import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
EXAMPLE = os.path.join(ROOT, "examples", "own_airframe.py")


def test_example_is_short():
    with open(EXAMPLE) as f:
        assert len(f.read().splitlines()) <= 50


def test_own_airframe_example_runs():
    env = dict(os.environ, JAX_PLATFORMS="cpu", CI="true")
    env.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(ROOT, ".jax_cache"))
    p = subprocess.run([sys.executable, EXAMPLE, "--budget", "3", "--n-init", "2"], env=env,
                       capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    m = re.search(r"E_t default ([\d.]+) cm, learned ([\d.]+) cm \(reward (-?[\d.]+) -> (-?[\d.]+)\) "
                  r"at Kt_xx = [\d.]+, Kt_yy = [\d.]+, Kv_x = [\d.]+, Kv_y = [\d.]+", p.stdout)
    assert m, p.stdout
    e_default, e_learned, r_default, r_best = map(float, m.groups())
    assert 0 < e_default < 200 and 0 < e_learned < 200
    assert r_best >= r_default  # the default gains are the first point: the best can only be better
