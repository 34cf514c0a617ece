"""examples/learn_4_gains.py runs end to end (short settings) and reports an improvement or a tie."""

import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_learn_4_gains_example_runs():
    env = dict(os.environ, JAX_PLATFORMS="cpu", CI="true")
    env.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(ROOT, ".jax_cache"))
    p = subprocess.run([sys.executable, os.path.join(ROOT, "examples", "learn_4_gains.py"),
                        "--budget", "4", "--n-init", "2"], env=env, capture_output=True, text=True,
                       timeout=400, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-2000:]
    m = re.search(r"default gains reward (-?[\d.]+); best of 4: (-?[\d.]+) at Kt_xx = [\d.]+, "
                  r"Kt_yy = [\d.]+, Kv_x = [\d.]+, Kv_y = [\d.]+", p.stdout)
    assert m, p.stdout
    assert float(m.group(2)) >= float(m.group(1))  # the best seen includes the default point
