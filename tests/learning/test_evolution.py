"""The CMA-ES baseline (mjx_hexa.learning.evolution) on the closed-form Bowl stand-in: it finds the
bowl's minimum, runs are reproducible and independent, failures are scored with the failure reward,
resume is a replay, and bad settings are refused by name."""

import numpy as np
import pytest

pytest.importorskip("cma")

from mjx_hexa.learning import evolution  # noqa: E402
from mjx_hexa.learning.driver import ReplayMismatch  # noqa: E402
from mjx_hexa.sim.gains import DEFAULT_GAINS, search_space  # noqa: E402
from tests.app.stand_in import PEAK, Bowl  # noqa: E402

SPACE = search_space("2d")
BOWL = Bowl(SPACE)
X0 = SPACE.project(DEFAULT_GAINS)  # (6, 6): E_t 2.0 + 0.002 (9 + 4) -> 4.6 cm


def keys(*seeds):
    return np.array([[0, s] for s in seeds], np.uint32)


def run(config, seeds=(1, 2), **kw):
    return evolution.run(config, BOWL, None, None, keys(*seeds), X0, **kw)


def test_finds_the_bowl_minimum():
    out = run(evolution.CMAESConfig(popsize=8, num_rounds=25, sigma0=0.1), seeds=(1, 2, 3))
    # The bowl's reward is -100 E_t with E_t = 2 cm + 0.002 |x - PEAK|^2; at x0 it is -4.6.
    np.testing.assert_allclose(out.best_x, np.tile(PEAK, (3, 1)), atol=0.1)
    assert np.all(out.best_y > -2.02)
    assert out.x.shape == (3, 200, 2) and out.history.y.shape == (3, 200)


def test_runs_are_reproducible_and_independent():
    cfg = evolution.CMAESConfig(popsize=4, num_rounds=3)
    a, b = run(cfg, seeds=(5, 6)), run(cfg, seeds=(5, 6))
    np.testing.assert_array_equal(a.x, b.x)
    alone = run(cfg, seeds=(6,))
    np.testing.assert_array_equal(alone.x[0], a.x[1])  # its own generator: the other run changes nothing
    assert not np.array_equal(a.x[0], a.x[1])


def test_failures_are_scored_with_the_failure_reward():
    # Start near the failing corner (Kt_xx + Kt_yy > 24) with a wide step: some candidates fail.
    lower, upper = BOWL.bounds
    x0 = np.minimum(np.array([13.0, 13.0]), upper)
    out = evolution.run(evolution.CMAESConfig(popsize=8, num_rounds=2, sigma0=0.5), BOWL, None, None,
                        keys(3), x0)
    failed = out.history.failed
    assert failed.any() and (~failed).any()
    np.testing.assert_array_equal(out.history.y[failed], BOWL.failure_value)
    assert not np.any(np.isnan(out.history.y))


def test_resume_is_a_replay():
    cfg = evolution.CMAESConfig(popsize=4, num_rounds=4)
    rounds = []
    full = run(cfg, on_round=rounds.append)
    replay = [(r.x, r.obs) for r in rounds[:2]]
    resumed_rounds = []
    resumed = run(cfg, replay=replay, on_round=resumed_rounds.append)
    np.testing.assert_array_equal(resumed.x, full.x)
    np.testing.assert_array_equal(resumed.history.y, full.history.y)
    assert [r.replayed for r in resumed_rounds] == [True, True, False, False]
    with pytest.raises(ReplayMismatch, match="round 1"):
        run(cfg, seeds=(7, 8), replay=replay)


@pytest.mark.parametrize("field, value, match", [
    ("popsize", 1, "popsize must be an integer >= 2"),
    ("num_rounds", 0, "num_rounds must be an integer >= 1"),
    ("sigma0", 0.0, r"sigma0 must be in \(0, 1\]"),
    ("sigma0", 1.5, r"sigma0 must be in \(0, 1\]"),
])
def test_bad_settings_are_refused_by_name(field, value, match):
    with pytest.raises(ValueError, match=match):
        evolution.CMAESConfig(**{field: value})


def test_start_outside_the_bounds_is_refused():
    with pytest.raises(ValueError, match="x0: start points must lie inside the bounds"):
        evolution.run(evolution.CMAESConfig(), BOWL, None, None, keys(1), np.array([-1.0, 6.0]))
