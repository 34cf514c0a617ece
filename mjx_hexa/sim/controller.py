"""Geometric (port-Hamiltonian) impedance controller on SE(3) with gravity compensation (SPEC §3)."""

from __future__ import annotations

import jax.numpy as jnp

from .small import cross, mm, mtv, mv, total


def skew(v):
    """(3,) -> (3, 3) with skew(a) @ b = a x b."""
    x, y, z = v[0], v[1], v[2]
    o = jnp.zeros_like(x)
    return jnp.stack([jnp.stack([o, -z, y]), jnp.stack([z, o, -x]), jnp.stack([-y, x, o])])


def vee(m):
    """Inverse of skew for the antisymmetric part of m (3, 3) -> (3,)."""
    return jnp.stack([m[2, 1], m[0, 2], m[1, 0]])


def asym(m):
    return 0.5 * (m - m.T)


def co_stiffness(k_diag):
    """G = 1/2 tr(K) I - K for a diagonal stiffness K given by its diagonal (3,)."""
    eye = jnp.eye(3, dtype=k_diag.dtype)
    return eye * (0.5 * total(k_diag)) - eye * k_diag[None, :]


def spring_wrench(rot, pos, kt, kr):
    """Spring wrench on E expressed in E for the relative pose H_CE = (rot, pos).

    Args:
      rot: (3, 3) R_CE; pos: (3,) position of E in C; kt, kr: (3,) physical stiffness diagonals.
    Returns:
      torque (3,), force (3,).
    """
    gt, gr = co_stiffness(kt), co_stiffness(kr)
    pt = skew(pos)
    # The products as elementwise sums (`small`): XLA's GPU backend gives every `@` its own kernel.
    gt_rt_pt = mm(mm(gt, rot.T), pt)
    torque = -vee(2.0 * asym(mm(gr, rot)) + asym(mm(mm(gt_rt_pt, pt), rot)))
    force = -vee(mm(mm(rot.T, asym(mm(gt, pt))), rot) + asym(mm(gt_rt_pt, rot)))
    return torque, force


def spring_energy(rot, pos, kt, kr):
    """Potential energy of the spring (J) whose wrench is `spring_wrench` (coupling stiffness zero)."""
    gt, gr = co_stiffness(kt), co_stiffness(kr)
    pt = skew(pos)
    return (-0.25 * jnp.trace(pt @ gt @ pt) - 0.25 * jnp.trace(pt @ rot @ gt @ rot.T @ pt)
            - jnp.trace(gr @ rot) + jnp.trace(gr))


def impedance_wrench(body_rot, body_pos, body_angvel, body_linvel, cmd_rot, cmd_pos, cmd_angvel,
                     cmd_linvel, kt, kr, kw, kv, tool_offset, mass_kg, gravity_mps2):
    """Body-frame wrench of the impedance controller.

    Args:
      body_rot (3, 3), body_pos (3,): body pose in the world; body_angvel, body_linvel (3,): body
        twist in the body frame (angular, linear velocity of the body origin).
      cmd_rot (3, 3), cmd_pos (3,): command frame C; cmd_angvel, cmd_linvel (3,): its world twist
        (feedforward of the path).
      kt, kr, kw, kv (3,): physical stiffness and damping diagonals.
      tool_offset (3,): end-effector E in the body frame (same orientation as the body).
    Returns:
      force (3,), torque (3,) about the body origin, in the body frame.
    """
    ee_pos = body_pos + mv(body_rot, tool_offset)
    rel_rot = mm(cmd_rot.T, body_rot)
    rel_pos = mtv(cmd_rot, ee_pos - cmd_pos)
    m_e, f_e = spring_wrench(rel_rot, rel_pos, kt, kr)
    # Ad(H_EB)^T: E and B share orientation; move the force's point of action from E to B.
    torque_spring = m_e + cross(tool_offset, f_e)
    # Damper on the body twist relative to the command twist mapped into the body frame.
    torque_damp = -kw * (body_angvel - mtv(body_rot, cmd_angvel))
    force_damp = -kv * (body_linvel - mtv(body_rot, cmd_linvel))
    force_gravity = mtv(body_rot, jnp.array([0.0, 0.0, mass_kg * gravity_mps2], body_rot.dtype))
    return force_gravity + f_e + force_damp, torque_spring + torque_damp
