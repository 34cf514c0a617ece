"""Failure of an episode: the reason codes and the checks made on every new state (SPEC §4).

A failed episode scores the failure reward (`rewards.FAILURE_REWARD`); the earliest failure is
reported with its reason and time.
"""

from __future__ import annotations

import math

import jax.numpy as jnp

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
    nonfinite = ~(jnp.all(jnp.isfinite(qpos)) & jnp.all(jnp.isfinite(qvel)))
    diverged = ((jnp.linalg.norm(tip - cmd_pos) > spec.max_position_error_m)
                | (jnp.linalg.norm(qvel[:3]) > spec.max_speed_mps)
                | (jnp.linalg.norm(qvel[3:]) > spec.max_angular_speed_radps))
    crash = ((rot[2, 2] < math.cos(spec.max_tilt_rad))
             | (tip[0] - params.wall_x_m > spec.max_penetration_m)
             | (qpos[0] > params.wall_x_m - params.arm_length_m))
    return jnp.select([nonfinite, diverged, crash, lost_contact, saturated_long],
                      [NONFINITE, DIVERGED, CRASH_OR_FLIP, LOST_CONTACT, SATURATION],
                      OK).astype(jnp.int32)


def run_lengths(spec, params, runs, tracing, in_contact, saturated):
    """Update the run-length counters of one control step.

    runs: (steps out of contact while tracing, steps with a clipped rotor), int32 scalars.
    Returns (new runs, lost_contact, saturated_long): the booleans that `failure_reason` takes.
    """
    dt_ctrl = params.timestep_s * spec.control_decimation
    n_no_contact = max(1, int(round(spec.max_no_contact_s / dt_ctrl)))
    n_saturation = max(1, int(round(spec.max_saturation_s / dt_ctrl)))
    no_contact_run = jnp.where(tracing & ~in_contact, runs[0] + 1, 0).astype(jnp.int32)
    sat_run = jnp.where(saturated, runs[1] + 1, 0).astype(jnp.int32)
    return (no_contact_run, sat_run), no_contact_run >= n_no_contact, sat_run >= n_saturation
