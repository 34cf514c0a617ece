"""`mjx-hexa learn` with the safe method ([safe] enabled): margins and P(safe) in the log, and a
resume that replays the logged margins (a stand-in objective: only gp_jax's rounds compile)."""

import dataclasses
import os

import numpy as np
from stand_in import _observation, _StandIn

from mjx_hexa.app import config as cfgm
from mjx_hexa.app import learn

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TINY = os.path.join(ROOT, "mjx_hexa", "configs", "tiny.toml")
SAFE = {"safe.enabled": True, "safe.delta": 0.1, "safe.coordinates": "log", "safe.num_samples_per_box": 16,
        "safe.num_steps": 3, "safe.max_centres": 4, "learn.budget": 7, "learn.n_init": 3}


@dataclasses.dataclass(frozen=True)
class MarginBowl(_StandIn):
    """The bowl of stand_in.Bowl with its failure as a margin: 1 - (Kt_xx + Kt_yy) / 24 (> 0 safe)."""

    def __call__(self, scene, x, tasks):
        g = self.space.expand(x)
        et = 0.02 + 0.002 * ((g[..., 0] - 9.0) ** 2 + (g[..., 1] - 4.0) ** 2)
        margin = 1.0 - (g[..., 0] + g[..., 1]) / 24.0
        obs = _observation(-100.0 * et, margin <= 0.0, et)
        return dataclasses.replace(obs, aux={**obs.aux, "safety_margin": margin})


def _cut_log(run_dir, part, evaluations):
    """A run folder `part` whose log holds the header and the first `evaluations` of run_dir's."""
    os.makedirs(part)
    with open(os.path.join(run_dir, learn.LOG_NAME)) as f:
        lines = f.readlines()
    with open(os.path.join(part, learn.LOG_NAME), "w") as f:
        f.writelines(lines[:1 + evaluations])
    return str(part)


def test_safe_learn_logs_margins_and_resumes_as_a_replay(tmp_path):
    cfg = cfgm.load(TINY, {"run.out": str(tmp_path / "full"), **SAFE})
    objective = MarginBowl(learn.build_space(cfg))
    full = learn.learn(cfg, objective=objective, show_progress="never", echo=None)
    recs = full.records
    assert len(recs) == 7 and all("safety_margin" in r["metrics"] for r in recs)
    assert [r["p_safe"] for r in recs[:3]] == [None] * 3
    assert all(r["p_safe"] >= 0.9 for r in recs[3:])  # each proposal met P(safe) >= 1 - delta
    assert all(r["failed"] == (r["metrics"]["safety_margin"] <= 0) for r in recs)
    # cut the log after the initial design and one round, resume: the same history
    part = _cut_log(cfg["run"]["out"], tmp_path / "part", 4)
    resumed = learn.learn(cfg, out_dir=part, resume=True, objective=objective, show_progress="never", echo=None)
    assert resumed.summary["resumed_from"] == 4
    assert learn.history(resumed.records) == learn.history(full.records)
    # the replayed state holds the logged margins (told from the log, not NaN)
    assert float(np.asarray(resumed.state.margin)[3]) == recs[3]["metrics"]["safety_margin"]


def test_gradient_start_flies_the_exact_ascent_path_first_and_resumes(tmp_path):
    """[safe] gradient_start = 2: the first two evaluations are the default gains and one Adam step
    of lr in log space along the reward's gradient sign (tiny.toml learns Kt_xx and Kt_yy; the
    bowl's optimum is Kt_xx = 9 above the default 6 and Kt_yy = 4 below it; Adam's first step is
    lr / (1 + eps / |g|)); a resume after the initial design takes the logged path (not flown
    again) and gives the same history."""
    cfg = cfgm.load(TINY, {"run.out": str(tmp_path / "full"), **SAFE, "safe.gradient_start": 2,
                           "safe.gradient_lr": 0.05})
    space = learn.build_space(cfg)
    objective = MarginBowl(space)
    full = learn.learn(cfg, objective=objective, show_progress="never", echo=None)
    x0, x1 = (np.asarray(r["x"]) for r in full.records[:2])
    np.testing.assert_allclose(x0, space.project(np.asarray(space.base)), rtol=1e-12)
    assert space.names[:2] == ("Kt_xx", "Kt_yy")
    np.testing.assert_allclose(np.log(x1 / x0), [0.05, -0.05], rtol=1e-6)
    part = _cut_log(cfg["run"]["out"], tmp_path / "part", 3)
    said = []
    resumed = learn.learn(cfg, out_dir=part, resume=True, objective=objective, show_progress="never", echo=said.append)
    assert learn.history(resumed.records) == learn.history(full.records)
    assert not any("gradient start" in line for line in said)  # the logged path, not flown again


def test_gradient_start_settings_are_checked():
    import pytest

    with pytest.raises(cfgm.ConfigError, match=r"safe.gradient_start: must be in \[0, learn.n_init = 3\]"):
        cfgm.load(TINY, {**SAFE, "safe.gradient_start": 4})
    with pytest.raises(cfgm.ConfigError, match="needs learn.first_point_default = true"):
        cfgm.load(TINY, {**SAFE, "safe.gradient_start": 2, "learn.first_point_default": False})
    with pytest.raises(cfgm.ConfigError, match="needs safe.enabled = true"):
        cfgm.load(TINY, {**SAFE, "safe.enabled": False, "safe.gradient_start": 2})
    with pytest.raises(cfgm.ConfigError, match="safe.gradient_lr"):
        cfgm.load(TINY, {**SAFE, "safe.gradient_lr": 0.0})
