"""Capillary liquid bridge (Rabinovich et al. 2005 as implemented in LS-DYNA R8).

Flores-Johnson et al. 2016, eqs. (11)-(13); rupture distance of Lian et al. 1993; spec PHYSICS 4.
All functions take arrays and broadcast; angles in radians.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["bridge_volume", "rupture_distance", "immersion_distance", "capillary_force", "capillary_radius"]


def capillary_radius(r1, r2):
    """Effective radius R = 2 r1 r2 / (r1 + r2) [m] (Derjaguin; equal spheres give R = r)."""
    return 2.0 * r1 * r2 / (r1 + r2)


def bridge_volume(r1, r2, vol):
    """Liquid bridge volume V = (4/3) pi (r1^3 + r2^3) VOL / 10 [m^3], eq. (13); 0 < VOL <= 1."""
    return (4.0 / 3.0) * jnp.pi * (r1**3 + r2**3) * vol / 10.0


def rupture_distance(volume, contact_angle):
    """Rupture separation d_crit = (1 + theta/2) V^(1/3) [m] (Lian et al. 1993), theta [rad]."""
    return (1.0 + 0.5 * contact_angle) * jnp.cbrt(volume)


def immersion_distance(gap, R, volume):
    """Immersion distance d_sp [m], eq. (12): (ds/2)(-1 + sqrt(1 + 2V/(pi R ds^2))).

    Written as V / (pi R) / (ds/2 + sqrt(ds^2/4 + V/(2 pi R))): the same value, finite at ds = 0.
    """
    a = volume / (jnp.pi * R)
    ds = jnp.maximum(gap, 0.0)
    return a / (0.5 * ds + jnp.sqrt(0.25 * ds * ds + 0.5 * a))


def capillary_force(gap, r1, r2, *, surface_tension, contact_angle, vol):
    """Attractive capillary force magnitude [N], eq. (11), zero beyond the rupture distance.

    F = 2 pi R gamma cos(theta) / (1 + ds / (2 d_sp)), evaluated in the equivalent form
    F0 (1 - ds / sqrt(ds^2 + 2V/(pi R))) that is finite at ds = 0; F = F0 while overlapping.

    Args:
      gap: Surface separation ds = |x1 - x2| - r1 - r2 [m] (negative: overlap).
      r1, r2: Radii [m]. surface_tension: gamma [N/m]. contact_angle: theta [rad].
      vol: Volume fraction VOL [-] of eq. (13).
    """
    R = capillary_radius(r1, r2)
    V = bridge_volume(r1, r2, vol)
    f0 = 2.0 * jnp.pi * R * surface_tension * jnp.cos(contact_angle)
    ds = jnp.maximum(gap, 0.0)
    f = f0 * (1.0 - ds / jnp.sqrt(ds * ds + 2.0 * V / (jnp.pi * R)))
    return jnp.where(gap <= rupture_distance(V, contact_angle), f, 0.0)
