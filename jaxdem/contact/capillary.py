"""Capillary liquid bridge (Rabinovich et al. 2005 as implemented in LS-DYNA R8).

Flores-Johnson et al. 2016, eqs. (11)-(13); rupture distance of Lian et al. 1993; spec PHYSICS 4.
All functions take arrays and broadcast; angles in radians.
"""

from __future__ import annotations

import math

import jax.numpy as jnp

__all__ = ["bridge_volume", "rupture_distance", "immersion_distance", "capillary_force", "capillary_radius",
           "vol_from_saturation", "vol_from_void_ratio", "capillary_range"]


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


def vol_from_saturation(saturation, porosity, coordination, mean_radius, specimen_volume, n_particles):
    """VOL of eq. (13) from the water saturation, eqs. (14)-(15) (Flores-Johnson et al. 2016).

    V_W = S phi V (eq. 14), N_LB = nc Np / 2 (eq. 15), V_LB = V_W / N_LB, then eq. (13) inverted
    with r1 = r2 = mean radius: VOL = 10 V_LB / ((4/3) pi 2 r^3).

    Args:
      saturation: S in (0, 1) [-]. porosity: phi [-]. coordination: nc [-].
      mean_radius: [m]. specimen_volume: V [m^3]. n_particles: Np [-].
    """
    for name, v, ok in (("saturation", saturation, 0 < saturation < 1), ("porosity", porosity, 0 < porosity < 1),
                        ("coordination", coordination, coordination > 0), ("mean_radius", mean_radius, mean_radius > 0),
                        ("specimen_volume", specimen_volume, specimen_volume > 0), ("n_particles", n_particles, n_particles > 0)):
        if not ok:
            raise ValueError(f"Field '{name}' = {v} is out of range (saturation and porosity in (0, 1), others > 0)")
    vw = saturation * porosity * specimen_volume
    nlb = 0.5 * coordination * n_particles
    vlb = vw / nlb
    return float(10.0 * vlb / (4.0 / 3.0 * math.pi * 2.0 * mean_radius**3))


def vol_from_void_ratio(saturation, void_ratio, coordination):
    """The single-size form of `vol_from_saturation`: VOL = 10 S e / nc (spec PHYSICS 4)."""
    if not 0 < saturation < 1:
        raise ValueError(f"Field 'saturation' = {saturation} [-] must lie in (0, 1)")
    if not void_ratio > 0 or not coordination > 0:
        raise ValueError(f"Fields 'void_ratio' = {void_ratio}, 'coordination' = {coordination} must be > 0")
    return 10.0 * saturation * void_ratio / coordination


def capillary_range(r_max, vol, contact_angle):
    """Largest rupture distance d_crit [m] over pairs of radius up to r_max [m] (neighbour cutoff)."""
    return float((1.0 + 0.5 * contact_angle) * ((4.0 / 3.0) * math.pi * 2.0 * r_max**3 * vol / 10.0) ** (1.0 / 3.0))
