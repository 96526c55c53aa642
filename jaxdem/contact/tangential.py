"""Tangential contact law: spring with history, dashpot, Coulomb cap with static/dynamic friction.

Flores-Johnson et al. 2016, eqs. (6), (8), (9); Cundall & Strack 1979; Luding 2008 (spring
rescaling at the Coulomb limit); docs/physics.md §2-3.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["rotate_to_tangent_plane", "tangential_force", "tangential_force_dashpot_outside", "coulomb_law",
           "coulomb_dashpot_outside_law"]

_TINY = 1e-30


def _norm(v):
    # sqrt of (x + tiny) keeps the derivative finite at v = 0.
    return jnp.sqrt(jnp.sum(v * v, axis=-1, keepdims=True) + _TINY)


def rotate_to_tangent_plane(spring, normal):
    """Project a stored tangential vector onto the plane normal to `normal`, keeping its length.

    The contact frame turns as the pair rotates; the stored spring must stay tangential
    (Luding 2008, eq. 13). spring: [m] or [rad], shape (..., 3); normal: unit, shape (..., 3).
    """
    proj = spring - jnp.sum(spring * normal, axis=-1, keepdims=True) * normal
    old = jnp.sum(spring * spring, axis=-1, keepdims=True)
    new = jnp.sum(proj * proj, axis=-1, keepdims=True)
    scale = jnp.where(new > 0.0, jnp.sqrt(old / jnp.where(new > 0.0, new, 1.0)), 0.0)
    return proj * scale


def _e(x):
    return jnp.expand_dims(jnp.asarray(x), -1)


def tangential_force(spring, v_t, normal, fn, kt, meff, tdamp, mu_static, mu_dynamic, sliding, dt, in_contact):
    """Tangential force on body 1 [N] and the updated history, for one contact.

    Args:
      spring: Stored tangential displacement xi [m], shape (..., 3) (history).
      v_t: Tangential relative velocity of body 1 w.r.t. body 2 at the contact [m/s], (..., 3).
      normal: Unit normal from body 2 to body 1, (..., 3).
      fn: Clipped normal force FN [N] (the Coulomb limit uses it, eq. (9)).
      kt: Tangential stiffness Kt = SHEARK Kn [N/m], eq. (6).
      meff: Effective mass [kg]; tdamp: TDAMP [-] (Dt = 2 TDAMP sqrt(m* Kt), eq. (8)).
      mu_static, mu_dynamic: Friction coefficients [-]. The contact sticks while |Ft| <=
        max(mu_static, mu_dynamic) FN and, once sliding, slides with |Ft| = mu_dynamic FN until the
        trial force falls back under that limit (particle-particle contacts pass fric for both).
        The max: a static limit below the sliding force would make slip *raise* the force above
        the spring's (the contact chatters and pulls harder than it is loaded); Coulomb's law has
        static >= dynamic, so fricd > frics means the wall sticks up to fricd (nothing changes
        when fricd <= frics, the paper's 0.3 / 0.3 included).
      sliding: History flag (1.0 sliding, 0.0 sticking), shape (...).
      dt: Time step [s].
      in_contact: Boolean (...), overlap > 0; the history is cleared where False.

    Returns:
      (force [N] (..., 3), new spring [m] (..., 3), new sliding flag (...)).
    """
    xi = rotate_to_tangent_plane(spring, normal) + v_t * dt
    dtc = 2.0 * tdamp * jnp.sqrt(meff * kt)
    f_trial = -_e(kt) * xi - _e(dtc) * v_t
    mag = _norm(f_trial)[..., 0]
    limit_now = jnp.where(sliding > 0.5, mu_dynamic, jnp.maximum(mu_static, mu_dynamic)) * fn
    slip = mag > limit_now
    scale = jnp.where(slip, mu_dynamic * fn / mag, 1.0)
    f = f_trial * _e(scale)
    # At the limit the spring stores exactly the limit force (Luding 2008): xi = -(F + Dt v_t)/Kt.
    safe_kt = jnp.where(kt > 0, kt, 1.0)
    xi = jnp.where(_e(slip), -(f + _e(dtc) * v_t) / _e(safe_kt), xi)
    xi = jnp.where(_e(in_contact), xi, 0.0)
    f = jnp.where(_e(in_contact), f, 0.0)
    new_sliding = jnp.where(in_contact & slip, 1.0, 0.0).astype(f.dtype)
    return f, xi, new_sliding


def coulomb_law(spring, sliding, geom, mix, fn, dt, in_contact):
    """The "tangential" slot with `tangential_force` (eqs. 6, 8, 9): (force on body 1 [N], new
    spring [m], new sliding flag). The signature of every tangential law of the table: stored
    spring [m] (..., 3), sliding flag (...), `ContactGeometry`, `ContactMix`, FN [N], dt [s], mask."""
    return tangential_force(spring, geom.v_t, geom.normal, fn, mix.kt, mix.meff, mix.tdamp, mix.mu_static,
                            mix.mu_dynamic, sliding, dt, in_contact)


def tangential_force_dashpot_outside(spring, v_t, normal, fn, kt, meff, tdamp, mu_static, mu_dynamic, sliding, dt,
                                     in_contact):
    """Tangential force on body 1 [N] with the Coulomb cap on the spring alone, the dashpot added
    while sticking (the form of LIGGGHTS' tangential_history model).

    The spring force Fs = -Kt xi is capped at the Coulomb limit (static/dynamic as in
    `tangential_force`; the spring then stores exactly the limit, xi = -F/Kt); while it is under
    the limit the force is Fs - Dt v_t, so a sticking contact can carry more than the limit for as
    long as it moves. Arguments and returns as `tangential_force`.
    """
    xi = rotate_to_tangent_plane(spring, normal) + v_t * dt
    dtc = 2.0 * tdamp * jnp.sqrt(meff * kt)
    f_spring = -_e(kt) * xi
    mag = _norm(f_spring)[..., 0]
    limit_now = jnp.where(sliding > 0.5, mu_dynamic, jnp.maximum(mu_static, mu_dynamic)) * fn
    slip = mag > limit_now
    f_cap = f_spring * _e(mu_dynamic * fn / mag)
    safe_kt = jnp.where(kt > 0, kt, 1.0)
    xi = jnp.where(_e(slip), -f_cap / _e(safe_kt), xi)
    f = jnp.where(_e(slip), f_cap, f_spring - _e(dtc) * v_t)
    xi = jnp.where(_e(in_contact), xi, 0.0)
    f = jnp.where(_e(in_contact), f, 0.0)
    new_sliding = jnp.where(in_contact & slip, 1.0, 0.0).astype(f.dtype)
    return f, xi, new_sliding


def coulomb_dashpot_outside_law(spring, sliding, geom, mix, fn, dt, in_contact):
    """The "tangential" slot with `tangential_force_dashpot_outside` (LIGGGHTS' form)."""
    return tangential_force_dashpot_outside(spring, geom.v_t, geom.normal, fn, mix.kt, mix.meff, mix.tdamp,
                                            mix.mu_static, mix.mu_dynamic, sliding, dt, in_contact)
