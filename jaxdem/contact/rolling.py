"""Rolling resistance: elastic-plastic rolling spring capped at Mr = fricr R_roll FN.

Flores-Johnson et al. 2016, eq. (10) with the length the paper's form lacks (spec PHYSICS 2);
the spring-dashpot-with-cap form is Ai, Chen, Rotter & Ooi 2011 (Powder Technol. 206, 269),
"type C": it holds a sphere still on a slope up to atan(fricr) without oscillating or reversing
its spin, which a plain torque -Mr w/|w| cannot do at rest.
"""

from __future__ import annotations

import jax.numpy as jnp

from .tangential import _e, _norm, rotate_to_tangent_plane

__all__ = ["rolling_radius", "rolling_stiffness", "rolling_torque"]


def rolling_radius(r1, r2):
    """Rolling radius R_roll = r1 r2 / (r1 + r2) [m]; a wall (r2 = inf) gives r1."""
    return jnp.where(jnp.isinf(r2), r1, r1 * r2 / (r1 + jnp.where(jnp.isinf(r2), 1.0, r2)))


def rolling_stiffness(kn, fricr, r_roll):
    """Rolling spring stiffness k_r = 2.25 Kn fricr^2 R_roll^2 [N m/rad] (Ai et al. 2011, eq. 16)."""
    return 2.25 * kn * fricr * fricr * r_roll * r_roll


def rolling_torque(spring, w_roll, normal, fn, kr, inertia_roll, rdamp, fricr, r_roll, dt, in_contact):
    """Rolling-resistance torque on body 1 [N m] (body 2 gets the opposite) and new history.

    Args:
      spring: Stored relative rolling rotation [rad], shape (..., 3), tangent to the contact.
      w_roll: Relative rolling angular velocity w1 - w2 projected on the tangent plane [rad/s].
      normal: Unit contact normal (..., 3).
      fn: Clipped normal force [N].
      kr: Rolling stiffness [N m/rad] (`rolling_stiffness`).
      inertia_roll: Effective rolling inertia [kg m^2] (Ai et al. 2011, eq. 19), for the damper.
      rdamp: Rolling damping ratio [-]; fricr: rolling coefficient [-]; r_roll: rolling radius [m].
      dt: Time step [s]; in_contact: Boolean (...).

    Returns:
      (torque on body 1 [N m] (..., 3), new spring [rad] (..., 3)).
    """
    theta = rotate_to_tangent_plane(spring, normal) + w_roll * dt
    cr = 2.0 * rdamp * jnp.sqrt(inertia_roll * kr)
    m_trial = -_e(kr) * theta - _e(cr) * w_roll
    mag = _norm(m_trial)[..., 0]
    m_max = fricr * r_roll * fn
    full = mag > m_max
    m = jnp.where(_e(full), m_trial * _e(m_max / mag), m_trial)
    # Fully mobilised: the spring stores the limit torque, so it cannot spring back past zero.
    safe_kr = jnp.where(kr > 0, kr, 1.0)
    theta = jnp.where(_e(full), -m / _e(safe_kr), theta)
    theta = jnp.where(_e(in_contact & (kr > 0)), theta, 0.0)
    m = jnp.where(_e(in_contact), m, 0.0)
    return m, theta
