"""The episode reward of SPEC §4: named terms, their weights and the failure reward, in one function."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

# The reward of a failed (or non-finite) episode, and what the GP is told for it.
FAILURE_REWARD = -100.0


@dataclasses.dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (SPEC §4) and the fixed reward of a failed episode."""

    position: float = 100.0  # per metre of summed per-axis RMS position error
    rotation: float = 150.0  # per radian of summed per-axis RMS rotation error
    gains: float = 0.15  # per unit of mean learned gain value
    failure_reward: float = FAILURE_REWARD


def position_term(rms_position_m, w: RewardWeights):
    """-w * E_t with E_t = sum over axes of RMS(e_p) (m)."""
    return -w.position * jnp.sum(rms_position_m, axis=-1)


def rotation_term(rms_rotation_rad, w: RewardWeights):
    return -w.rotation * jnp.sum(rms_rotation_rad, axis=-1)


def gains_term(gains, learned_mask, w: RewardWeights):
    """-w * mean of the learned gain values (mask (12,) selects which of the 12 are learned)."""
    mask = jnp.asarray(learned_mask, gains.dtype)
    return -w.gains * jnp.sum(gains * mask, axis=-1) / jnp.maximum(jnp.sum(mask), 1.0)


def episode_reward(rms_position_m, rms_rotation_rad, gains, learned_mask, failed,
                   w: RewardWeights = RewardWeights()):
    """The reward of one episode and its named terms; the only place the reward is computed.

    Args:
      rms_position_m, rms_rotation_rad: (3,) per-axis RMS errors while tracing.
      gains: (12,); learned_mask: (12,) which gains count in the gains term; failed: bool.
    Returns:
      (reward, terms): the sum of the terms, or `w.failure_reward` if the episode failed or a term
      is not finite (always finite); terms: dict position, rotation, gains.
    """
    terms = dict(position=position_term(rms_position_m, w), rotation=rotation_term(rms_rotation_rad, w),
                 gains=gains_term(gains, learned_mask, w))
    terms = jax.tree_util.tree_map(lambda x: jnp.nan_to_num(x, nan=w.failure_reward), terms)
    r = sum(terms.values())
    r = jnp.where(jnp.isfinite(r), r, w.failure_reward)
    return jnp.where(failed, jnp.asarray(w.failure_reward, r.dtype), r), terms
