"""Reward of SPEC §4 as named terms, failure reasons, and the logistic reward conditioning."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

# Failure reason codes (Metrics.failure_reason). The earliest failure in an episode is reported.
OK = 0
NONFINITE = 1
DIVERGED = 2
CRASH_OR_FLIP = 3
LOST_CONTACT = 4
SATURATION = 5
FAILURE_NAMES = {
    OK: "ok",
    NONFINITE: "nonfinite",
    DIVERGED: "diverged",
    CRASH_OR_FLIP: "crash_or_flip",
    LOST_CONTACT: "lost_contact",
    SATURATION: "saturation",
}


@dataclasses.dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (SPEC §4) and the fixed reward of a failed episode."""

    position: float = 100.0  # per metre of summed per-axis RMS position error
    rotation: float = 150.0  # per radian of summed per-axis RMS rotation error
    gains: float = 0.15  # per unit of mean learned gain value
    failure_reward: float = -100.0


def position_term(rms_position_m, w: RewardWeights):
    """-w * E_t with E_t = sum over axes of RMS(e_p) (m)."""
    return -w.position * jnp.sum(rms_position_m, axis=-1)


def rotation_term(rms_rotation_rad, w: RewardWeights):
    return -w.rotation * jnp.sum(rms_rotation_rad, axis=-1)


def gains_term(gains, learned_mask, w: RewardWeights):
    """-w * mean of the learned gain values (mask (12,) selects which of the 12 are learned)."""
    mask = jnp.asarray(learned_mask, gains.dtype)
    return -w.gains * jnp.sum(gains * mask, axis=-1) / jnp.maximum(jnp.sum(mask), 1.0)


def total_reward(terms: dict, failed, w: RewardWeights):
    """Sum of the terms, or the fixed failure reward; always finite."""
    r = sum(terms.values())
    r = jnp.where(jnp.isfinite(r), r, w.failure_reward)
    return jnp.where(failed, jnp.asarray(w.failure_reward, r.dtype), r)


def logistic_conditioning(reward, r0, steepness=0.5):
    """S = 1 / (1 + exp(-l (r - r0))): the thesis's bounded reward the GP models (SPEC §4)."""
    return 1.0 / (1.0 + jnp.exp(-steepness * (reward - r0)))
