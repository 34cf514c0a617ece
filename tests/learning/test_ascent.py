"""Gradient ascent (mjx_hexa.learning.ascent) on a closed-form objective: the start is the first
iterate, Adam's first step moves each log value by lr along the gradient's sign, the path climbs
to the optimum, a failed iterate's non-finite gradient moves nothing, and bad settings are named."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gp_jax
from mjx_hexa.learning import Observation, ascent

F64 = jnp.float64


@dataclasses.dataclass(frozen=True)
class LogBowl:
    """y = -|log x - log c|^2 on [0.01, 100]^2, c the run's task (tasks: (R, 2)); an x_0 above
    `fail_above` fails (y = -100, NaN as the gradient of the failed branch)."""

    fail_above: float = 1e9

    @property
    def bounds(self):
        return np.stack([np.full(2, 0.01), np.full(2, 100.0)])

    def __call__(self, scene, x, tasks):
        d2 = jnp.sum((jnp.log(x) - jnp.log(tasks[:, None, :])) ** 2, axis=-1)
        failed = x[..., 0] > self.fail_above
        y = jnp.where(failed, jnp.nan * d2, -d2)  # a NaN gradient where it fails
        return Observation(y=jnp.where(failed, -100.0, y), failed=failed, aux=dict(d2=d2))


TASKS = np.asarray([[2.0, 0.5], [0.3, 3.0]])
KEYS = np.asarray(jax.vmap(jax.random.PRNGKey)(jnp.arange(2)))
X0 = np.ones((2, 2))


def _run(objective=LogBowl(), **kw):
    kw = dict(dict(steps=40, lr=0.1), **kw)
    with gp_jax.float64():  # the exact estimate's dtype through contact; here: exact closed forms
        path = jax.jit(lambda x0, t, k: ascent.ascent(objective, None, x0, t, k, **kw))(
            jnp.asarray(X0, F64), jnp.asarray(TASKS, F64), KEYS)
        return jax.tree_util.tree_map(np.asarray, path)


def test_exact_ascent_starts_at_x0_steps_by_lr_and_reaches_the_optimum():
    path = _run()
    assert path.x.shape == (2, 40, 2) and path.obs.y.shape == (2, 40)
    np.testing.assert_array_equal(path.x[:, 0], X0)
    # Adam's first step is lr * sign(gradient) in log space; the gradient of -|z - log c|^2 at
    # z = 0 is 2 log c
    np.testing.assert_allclose(np.log(path.x[:, 1]), 0.1 * np.sign(np.log(TASKS)), rtol=1e-6)
    # each step's observation is at the iterate it starts from
    np.testing.assert_allclose(path.obs.aux["d2"], np.sum((np.log(path.x) - np.log(TASKS)[:, None]) ** 2, -1),
                               rtol=1e-12)
    assert np.all(np.diff(path.obs.y[:, :6], axis=1) > 0)  # it climbs while far from the optimum
    np.testing.assert_allclose(_run(steps=300).last, TASKS, rtol=0.02)


def test_smoothed_ascent_climbs_too():
    path = _run(estimate="smoothed", steps=60, pairs=4, sigma=0.05)
    assert np.all(path.obs.y[:, -1] > path.obs.y[:, 0] + 0.9 * (-path.obs.y[:, 0]))


def test_a_failed_iterate_has_no_gradient():
    # every point fails: the NaN gradient counts as zero, so the path stays at its start
    path = _run(objective=LogBowl(fail_above=0.0), steps=3)
    assert np.all(path.obs.failed)
    np.testing.assert_array_equal(path.x, np.broadcast_to(X0[:, None], (2, 3, 2)))


@pytest.mark.parametrize("kw, match", [
    (dict(estimate="reverse"), "ascent estimate: must be one of"),
    (dict(steps=0), "ascent steps: must be an integer >= 1"),
    (dict(lr=0.0), "ascent lr: must be > 0"),
    (dict(estimate="smoothed", pairs=0), "ascent pairs, sigma"),
])
def test_bad_settings_are_named(kw, match):
    with pytest.raises(ValueError, match=match):
        _run(**kw)


def test_start_design_refuses_a_float32_scene():
    @dataclasses.dataclass(frozen=True)
    class Scene32:
        dtype: object = jnp.float32

    with pytest.raises(ValueError, match="start_design: scene dtype float32"):
        ascent.start_design(LogBowl(), Scene32(), X0[0], TASKS, KEYS, steps=2, lr=0.1)
