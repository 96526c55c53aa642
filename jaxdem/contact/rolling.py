"""Rolling resistance capped at Mr = mu_r R_roll FN: the law functions of the "rolling" slot.

Flores-Johnson et al. 2016, eq. (10) with the length the paper's form lacks (docs/physics.md §2). The
effective coefficient mu_r (`ContactMix.rolling_coefficient`) is fricr, or L / R_roll for a fixed
lever L [m]: which one is the lever convention of the law-table entry (`jaxdem.contact.laws`).

- `spring_law` (entries "spring", "spring_lever"; the default): the elastic-plastic
  spring-dashpot of Ai, Chen, Rotter & Ooi 2011 (Powder Technol. 206, 269), "type C" (LIGGGHTS
  `epsd`): elastic below Mr, so a rolled contact stores energy (at most Mr^2 / (2 k_r)) that it
  can give back.
- `constant_law` (entries "constant", "constant_lever"): Ai et al.'s "type A" constant
  directional torque -Mr w/|w| (LIGGGHTS `cdt`), purely dissipative, with a limiter: per contact, the torque never exceeds the one that stops the
  relative rotation in one step (I_spin |w| / dt), so it cannot reverse the spin. On a slope
  below atan(fricr) a sphere then creeps at a small steady speed of the order of one step of the
  driving torque (0.2 mm grain at 4 deg, fricr 0.1: 1.3e-3 rad/s, 2.6e-7 m/s at dt = 1.5e-7 s;
  tests/test_friction.py) instead of standing still: the price of a law without memory.
"""

from __future__ import annotations

import jax.numpy as jnp

from .tangential import _e, _norm, rotate_to_tangent_plane

__all__ = ["rolling_radius", "particle_rolling_radius", "rolling_stiffness", "rolling_torque", "rolling_torque_constant",
           "rolling_torque_dashpot_outside", "spring_dashpot_outside_law", "spring_law",
           "constant_law"]


def rolling_radius(r1, r2):
    """Rolling radius R_roll = r1 r2 / (r1 + r2) [m]; a wall (r2 = inf) gives r1."""
    return jnp.where(jnp.isinf(r2), r1, r1 * r2 / (r1 + jnp.where(jnp.isinf(r2), 1.0, r2)))


def particle_rolling_radius(r1, r2):
    """Rolling radius R_roll = min(r1, r2) [m], the particle radius of Yade's rolling lever
    (CohFrictPhys: maxRollPl = min(eta_r r1, eta_r r2)); equal spheres give r, twice the reduced
    radius of `rolling_radius`. A wall (r2 = inf) gives r1."""
    return jnp.minimum(r1, r2)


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
      rdamp: Rolling damping ratio [-]; fricr: effective rolling coefficient mu_r [-] (the cap is
        fricr r_roll FN); r_roll: rolling radius [m].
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


def rolling_torque_constant(w_roll, fn, inertia_spin, fricr, r_roll, dt, in_contact):
    """Constant directional rolling torque on body 1 [N m] with a no-reversal limiter (type A).

    M = -min(fricr R_roll FN, I_spin |w| / dt) w / |w|  (Ai et al. 2011, eq. 3; the limiter as in
    the constant-torque models with a moment limiter). No history. The limiter uses the spin
    inertia, not the rolling inertia about the contact point (I + m r^2): within one explicit step
    the torque turns the bodies alone, and a cap of I_roll |w| / dt reverses the spin every step
    (a period-2 chatter, seen on a sphere rolling to a stop).

    Args:
      w_roll: Relative rolling angular velocity w1 - w2 projected on the tangent plane [rad/s], (..., 3).
      fn: Clipped normal force [N]. inertia_spin: Effective spin inertia [kg m^2]
        (`ContactMix.inertia_spin`: I1 I2 / (I1 + I2), I = 2/5 m r^2).
      fricr: Effective rolling coefficient mu_r [-]. r_roll: Rolling radius [m]. dt: Time step [s].
      in_contact: Boolean (...).

    Returns:
      Torque on body 1 [N m], (..., 3); body 2 gets the opposite. Zero (and NaN-free in value and
      derivative) at w = 0.
    """
    speed = _norm(w_roll)[..., 0]
    mag = jnp.minimum(fricr * r_roll * fn, inertia_spin * speed / dt)
    m = -w_roll * _e(mag / speed)
    return jnp.where(_e(in_contact), m, 0.0)


def spring_law(spring, geom, mix, fn, dt, in_contact):
    """The "rolling" slot with `rolling_torque` (type C): (torque on body 1 [N m], new spring [rad]).

    The signature of every rolling law of the table: stored rolling rotation [rad] (..., 3),
    `ContactGeometry`, `ContactMix`, clipped normal force [N], time step [s], contact mask.
    """
    return rolling_torque(spring, geom.w_roll, geom.normal, fn, mix.kr, mix.inertia_roll, mix.rdamp,
                          mix.rolling_coefficient, mix.r_roll, dt, in_contact)


def constant_law(spring, geom, mix, fn, dt, in_contact):
    """The "rolling" slot with `rolling_torque_constant` (type A); its history stays zero."""
    m = rolling_torque_constant(geom.w_roll, fn, mix.inertia_spin, mix.rolling_coefficient, mix.r_roll, dt,
                                in_contact)
    return m, jnp.zeros_like(spring)


def rolling_torque_dashpot_outside(spring, w_roll, normal, fn, kr, inertia_roll, rdamp, fricr, r_roll, dt,
                                   in_contact):
    """Rolling torque on body 1 [N m] with the cap on the rolling spring alone and the damper added
    only below full mobilisation (Ai et al. 2011 type C as LIGGGHTS' rolling_epsd writes it):
    Mk = -kr theta capped at fricr R_roll FN (the spring then stores the limit); below the cap
    M = Mk - Cr w_roll. Arguments and returns as `rolling_torque`."""
    theta = rotate_to_tangent_plane(spring, normal) + w_roll * dt
    cr = 2.0 * rdamp * jnp.sqrt(inertia_roll * kr)
    m_spring = -_e(kr) * theta
    mag = _norm(m_spring)[..., 0]
    m_max = fricr * r_roll * fn
    full = mag > m_max
    m_cap = m_spring * _e(m_max / mag)
    safe_kr = jnp.where(kr > 0, kr, 1.0)
    theta = jnp.where(_e(full), -m_cap / _e(safe_kr), theta)
    m = jnp.where(_e(full), m_cap, m_spring - _e(cr) * w_roll)
    theta = jnp.where(_e(in_contact & (kr > 0)), theta, 0.0)
    m = jnp.where(_e(in_contact), m, 0.0)
    return m, theta


def spring_dashpot_outside_law(spring, geom, mix, fn, dt, in_contact):
    """The "rolling" slot with `rolling_torque_dashpot_outside` (type C, LIGGGHTS' form)."""
    return rolling_torque_dashpot_outside(spring, geom.w_roll, geom.normal, fn, mix.kr, mix.inertia_roll, mix.rdamp,
                                          mix.rolling_coefficient, mix.r_roll, dt, in_contact)
