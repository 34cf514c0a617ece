"""examples/learn_4_gains.py runs end to end (short settings), and what it reports is the simulator's:
the best reward it found is the reward `mh.evaluate` gives the best gains, the default gains' reward
is theirs, and the best is the best of what it saw."""

import os
import re

import mjx_hexa as mh

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_learn_4_gains_example_reports_the_simulators_numbers(scene, run_example):
    stdout = run_example(os.path.join(ROOT, "examples", "learn_4_gains.py"), "--budget", "5", "--n-init", "3")
    m = re.search(r"default gains reward (-?[\d.]+); best of 5: (-?[\d.]+) at Kt_xx", stdout)
    again = re.search(r"best gains simulated again: reward (-?[\d.]+)", stdout)
    rounds = [float(v) for v in re.findall(r"round \d: best so far (-?[\d.]+)", stdout)]
    assert m and again and len(rounds) == 3, stdout
    default, best = float(m.group(1)), float(m.group(2))
    assert abs(float(again.group(1)) - best) < 1e-4
    assert best == max(rounds) and rounds == sorted(rounds)
    task = mh.make_task("circle", "glass", preset="fast", radius_m=0.05, speed_mps=0.5)
    spec = mh.spec_for(task, phases="fast", settle_s=0.2, ramp_s=0.2, hold_s=0.1)
    space = mh.search_space("4d")
    ref = mh.evaluate(scene, mh.DEFAULT_GAINS, task, spec, learned_mask=space.learned_mask())
    assert abs(float(ref.reward[0]) - default) < 1e-4
