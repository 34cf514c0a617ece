"""tools/round_margins.py: the margins a safe learner was told, read back from a phase's round files,
split into safe and failed episodes; refusals name the folder."""

import json
import os
import sys

import numpy as np
import pytest

from mjx_hexa.learning import driver, runlog
from mjx_hexa.learning.objective import Observation

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tools"))
import round_margins  # noqa: E402


def _store(folder, margins, failed, t_fail, aux=True):
    store = runlog.RoundLog(str(folder), meta=dict(methods=["safe"], runs=1))
    for i, (m, f, t) in enumerate(zip(margins, failed, t_fail)):
        a = dict(safety_margin=np.array([m]), failure_time_s=np.array([t])) if aux else {}
        obs = Observation(np.zeros((1, len(m))), np.array([f]), a)
        store.append(driver.Round(i, 2, (np.zeros((1, len(m), 2)),), (obs,), (0,), None, 1.0, False))


def test_margins_split_by_outcome(tmp_path, capsys):
    _store(tmp_path / "r", [[0.9, -0.5], [0.1, 0.5, -0.9]], [[False, True], [False, False, True]],
           [[-1.0, 3.0], [-1.0, -1.0, 1.0]])
    assert round_margins.main([str(tmp_path / "r"), "--out", str(tmp_path / "m.json")]) == 0
    s = json.load(open(tmp_path / "m.json"))["methods"]["safe"]
    assert (s["episodes"], s["failed_share"]) == (5, pytest.approx(0.4))
    q = round_margins.QUANTILES
    assert s["margin_safe"] == pytest.approx(np.quantile([0.9, 0.1, 0.5], q).tolist())
    assert s["margin_failed"] == pytest.approx(np.quantile([-0.5, -0.9], q).tolist())
    assert s["failure_time_s"] == pytest.approx(np.quantile([3.0, 1.0], q).tolist())


def test_refuses_what_is_not_a_round_log_with_margins(tmp_path, capsys):
    os.makedirs(tmp_path / "empty")
    assert round_margins.main([str(tmp_path / "empty")]) == 2
    assert "no meta.json" in capsys.readouterr().err
    _store(tmp_path / "plain", [[0.5]], [[False]], [[-1.0]], aux=False)
    assert round_margins.main([str(tmp_path / "plain")]) == 2
    assert "stored no aux 'safety_margin'" in capsys.readouterr().err
