"""Failure of an episode: the reason codes and the checks made on every new state (SPEC §4), and
the signed safety margins of the same checks (> 0 inside every threshold), per step and per episode.

A failed episode scores the failure reward (`rewards.FAILURE_REWARD`); the earliest failure is
reported with its reason and time, and its margin is <= 0 (`episode_margin`).
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from .small import any_, norm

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


def failure_reason(spec, params, qpos, qvel, rot, tip, cmd_pos, lost_contact, saturated_long):
    """Reason code (int32 scalar, OK if none) of a state, checked in order of severity.

    Args:
      spec: EpisodeSpec (thresholds); params: HexaParams (wall position, arm length).
      qpos (7,), qvel (6,): the new free-joint state; rot (3, 3), tip (3,): its body rotation and
        tool-tip position; cmd_pos (3,): the command it was driven to.
      lost_contact, saturated_long: bool, the run-length checks kept by the episode (out of contact
        for max_no_contact_s while tracing; a rotor clipped for max_saturation_s).
    """
    nonfinite = any_(~jnp.isfinite(qpos)) | any_(~jnp.isfinite(qvel))
    diverged = ((norm(tip - cmd_pos) > spec.max_position_error_m)
                | (norm(qvel[:3]) > spec.max_speed_mps)
                | (norm(qvel[3:]) > spec.max_angular_speed_radps))
    crash = ((rot[2, 2] < math.cos(spec.max_tilt_rad))
             | (tip[0] - params.wall_x_m > spec.max_penetration_m)
             | (qpos[0] > params.wall_x_m - params.arm_length_m))
    # The first check that holds (jnp.select's rule), as a chain of selects: jnp.select finds it
    # with an argmax, a reduction that is a kernel of its own in every GPU step.
    reason = jnp.int32(OK)
    for check, code in reversed(((nonfinite, NONFINITE), (diverged, DIVERGED), (crash, CRASH_OR_FLIP),
                                 (lost_contact, LOST_CONTACT), (saturated_long, SATURATION))):
        reason = jnp.where(check, jnp.int32(code), reason)
    return reason


def run_limits(spec, params) -> tuple[int, int]:
    """(control steps out of contact, control steps with a clipped rotor) at which a run fails."""
    dt_ctrl = params.timestep_s * spec.control_decimation
    return (max(1, int(round(spec.max_no_contact_s / dt_ctrl))),
            max(1, int(round(spec.max_saturation_s / dt_ctrl))))


def run_lengths(spec, params, runs, tracing, in_contact, saturated):
    """Update the run-length counters of one control step.

    runs: (steps out of contact while tracing, steps with a clipped rotor), int32 scalars.
    Returns (new runs, lost_contact, saturated_long): the booleans that `failure_reason` takes.
    """
    n_no_contact, n_saturation = run_limits(spec, params)
    no_contact_run = jnp.where(tracing & ~in_contact, runs[0] + 1, 0).astype(jnp.int32)
    sat_run = jnp.where(saturated, runs[1] + 1, 0).astype(jnp.int32)
    return (no_contact_run, sat_run), no_contact_run >= n_no_contact, sat_run >= n_saturation


# --------------------------------------------------------------------------- safety margins
# One margin per check of `failure_reason` (nonfinite aside: a non-finite state has margin -1).
MARGIN_NAMES = ("position_error", "speed", "angular_speed", "tilt", "penetration", "body_to_wall",
                "no_contact", "saturation")


def step_margins(spec, params, qpos, qvel, rot, tip, cmd_pos, runs) -> dict:
    """Signed margins of one new state to each failure threshold, in units of that threshold.

    Each is (limit - value) / scale with the value and limit of `failure_reason`'s own comparison,
    so its sign is the check's: a continuous check (value > limit fails) fails iff its margin < 0,
    a run-length check (run >= limit fails) iff its margin <= 0. Scales: the limit itself (position
    error, speeds, penetration, the run lengths), 1 - cos(max_tilt) for the tilt (margin 1 when
    level), the arm length for the body's distance to the wall.

    Args: as `failure_reason`; runs: the counters *after* this step's `run_lengths`.
    Returns: dict MARGIN_NAMES -> scalar (NaN where the state is not finite).
    """
    n_no_contact, n_saturation = run_limits(spec, params)
    cos_tilt = math.cos(spec.max_tilt_rad)
    body_limit = params.wall_x_m - params.arm_length_m
    return dict(
        position_error=(spec.max_position_error_m - norm(tip - cmd_pos)) / spec.max_position_error_m,
        speed=(spec.max_speed_mps - norm(qvel[:3])) / spec.max_speed_mps,
        angular_speed=(spec.max_angular_speed_radps - norm(qvel[3:])) / spec.max_angular_speed_radps,
        tilt=(rot[2, 2] - cos_tilt) / (1.0 - cos_tilt),
        penetration=(spec.max_penetration_m - (tip[0] - params.wall_x_m)) / spec.max_penetration_m,
        body_to_wall=(body_limit - qpos[0]) / params.arm_length_m,
        no_contact=(n_no_contact - runs[0]) / n_no_contact,
        saturation=(n_saturation - runs[1]) / n_saturation,
    )


def episode_margin(margins: dict, failed, failure_time_s, duration_s):
    """The one safety margin of an episode, in [-1, 1]: > 0 safe, <= 0 failed.

    margins: MARGIN_NAMES -> the minimum of `step_margins` over the steps the episode lived (its
    failing step included). Safe episode: the binding (smallest) margin. Failed episode: the more
    negative of that and -(share of the episode lost), failure_time_s / duration_s - 1, so an early
    failure reads as more unsafe than a late one (a run-length failure stops at margin 0 itself).
    NaN (a non-finite state) and anything below -1 read as -1.

    Relation to the failure flag: failed => margin <= 0, margin < 0 => failed; a safe episode has
    margin 0 only if a continuous check's value equals its limit exactly.
    """
    m = jnp.min(jnp.stack([margins[k] for k in MARGIN_NAMES]))
    lost = jnp.minimum(failure_time_s / duration_s - 1.0, 0.0).astype(m.dtype)
    m = jnp.where(failed, jnp.minimum(m, lost), m)
    return jnp.clip(jnp.where(jnp.isnan(m), -1.0, m), -1.0, 1.0)
