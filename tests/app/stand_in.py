"""Stand-in objectives for the app tests: closed-form observations of the gains, no MJX. They are
objectives as the learning driver takes them (bounds, failure_value, `__call__(scene, x, tasks)`,
jittable), so a learn run on them compiles only gp_jax's rounds."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from mjx_hexa.learning.objective import AUX_FIELDS, Observation
from mjx_hexa.sim import failure
from mjx_hexa.sim.gains import SearchSpace
from mjx_hexa.sim.rewards import FAILURE_REWARD

PEAK = (9.0, 4.0)  # (Kt_xx, Kt_yy) of the bowl's minimum


def _observation(reward, failed, tracking_error_m):
    f64 = lambda a: jnp.asarray(a, jnp.float64)  # noqa: E731
    z = jnp.zeros_like(f64(reward))
    aux = {name: z for name in AUX_FIELDS}
    aux.update(tracking_error_m=f64(tracking_error_m),
               failure_reason=jnp.where(failed, failure.LOST_CONTACT, failure.OK).astype(jnp.int32),
               failure_time_s=jnp.where(failed, 0.5, -1.0), peak_contact_force_n=z + 1.0,
               mean_contact_force_n=z + 0.5, contact_fraction=z + 1.0)
    aux["terms"] = dict(position=jnp.where(failed, z, f64(reward)), rotation=z, gains=z)
    return Observation(y=jnp.where(failed, FAILURE_REWARD, f64(reward)), failed=failed, aux=aux)


@dataclasses.dataclass(frozen=True)
class _StandIn:
    space: SearchSpace

    @property
    def bounds(self) -> np.ndarray:
        return np.stack(self.space.lower_upper())

    @property
    def failure_value(self) -> float:
        return FAILURE_REWARD


class Bowl(_StandIn):
    """E_t is a bowl over (Kt_xx, Kt_yy) with its minimum 2 cm at PEAK, reward -100 E_t;
    Kt_xx + Kt_yy > 24 fails with lost_contact, so runs have failures to mark."""

    def __call__(self, scene, x, tasks) -> Observation:
        g = self.space.expand(x)
        et = 0.02 + 0.002 * ((g[..., 0] - PEAK[0]) ** 2 + (g[..., 1] - PEAK[1]) ** 2)
        return _observation(-100.0 * et, g[..., 0] + g[..., 1] > 24.0, et)


class LogPeak(_StandIn):
    """Reward -sum_i log(g_i / 5)^2 over the 12 gains (peak at gains of 5); never fails."""

    def __call__(self, scene, x, tasks) -> Observation:
        r = -jnp.sum(jnp.log(self.space.expand(x) / 5.0) ** 2, axis=-1)
        return _observation(r, jnp.zeros(r.shape, bool), -r)


def bowl_for(cfg: dict) -> Bowl:
    from mjx_hexa.app import learn

    return Bowl(learn.build_space(cfg))


def log_peak_for(cfg: dict) -> LogPeak:
    from mjx_hexa.app import learn

    return LogPeak(learn.build_space(cfg))
