"""examples/own_airframe.py (a heavier airframe, its own rotor layout, a figure-eight, model mismatch)
runs end to end with a tiny budget and reports E_t of the default and the learned gains."""

import os
import re

import mjx_hexa as mh

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
EXAMPLE = os.path.join(ROOT, "examples", "own_airframe.py")


def test_example_is_short():
    with open(EXAMPLE) as f:
        assert len(f.read().splitlines()) <= 50


def test_own_airframe_example_runs(run_example):
    stdout = run_example(EXAMPLE, "--budget", "3", "--n-init", "2")
    m = re.search(r"E_t default (failed \((\w+)\)|[\d.]+ cm), learned (failed \(\w+\)|([\d.]+) cm) "
                  r"\(reward (-?[\d.]+) -> (-?[\d.]+)\) at Kt_xx = [\d.]+, Kt_yy = [\d.]+, "
                  r"Kv_x = [\d.]+, Kv_y = [\d.]+", stdout)
    assert m, stdout
    # The default gains are too soft for this airframe: Kt_zz = 6 / 3.21 kg = 1.9 N/m cannot hold
    # the 0.98 N of weight the controller was not told about, so the first episode fails (and is
    # scored as the fixed failure reward, not fed to the GP as NaN).
    assert m.group(2) in mh.FAILURE_NAMES.values() and m.group(2) != "ok", m.group(0)
    assert float(m.group(5)) == -100.0
    assert float(m.group(6)) >= -100.0
