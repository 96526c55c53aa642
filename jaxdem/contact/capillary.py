"""Capillary liquid bridge (Rabinovich et al. 2005 as implemented in LS-DYNA R8).

Flores-Johnson et al. 2016, eqs. (11)-(13); rupture distance of Lian et al. 1993; docs/physics.md §4.
All functions take arrays and broadcast; SI units, angles in radians.

The force laws are `lsdyna_force` (eq. 11, what LS-DYNA keeps) and `rabinovich_force` (eq. 11
plus the contact-line term of Rabinovich et al. 2005, Langmuir 21:5451), each a function of the
gap, the effective radius R and the bridge volume V; `FORCES` names them. Which one acts, whether
bridges form only on contact (Willett et al. 2000, Langmuir 16:9396; MercuryDPM; `bridge_flag`)
and whether grains bridge to walls (`capillary_force_wall`) are entries of the law table
(`jaxdem.contact.laws`, slots "capillary" and "capillary_wall"; docs/physics.md §3-4).
"""

from __future__ import annotations

import math

import jax.numpy as jnp

__all__ = ["liquid_volume", "bridge_volume", "rupture_distance", "immersion_distance", "capillary_force",
           "capillary_radius", "vol_from_saturation", "vol_from_void_ratio", "capillary_range",
           "capillary_force_rabinovich", "capillary_force_wall", "wall_bridge_volume", "wall_capillary_radius",
           "wall_rupture_distance", "bridge_flag", "lsdyna_force", "rabinovich_force", "FORCES",
           "CAPILLARY_LAWS", "check_capillary_law", "capillary_work"]


def check_capillary_law(law: str) -> str:
    """Return `law` if it names a capillary force law of `FORCES`, else raise ValueError naming
    the keyword `capillary_law` (the make_state / capillary_force_wall convenience)."""
    if law not in FORCES:
        raise ValueError(f"Field 'capillary_law' = {law!r} must be one of {list(FORCES)}")
    return law


def capillary_radius(r1, r2):
    """Effective radius R = 2 r1 r2 / (r1 + r2) [m] (Derjaguin; equal spheres give R = r)."""
    return 2.0 * r1 * r2 / (r1 + r2)


def liquid_volume(cubed_radii, vol):
    """Eq. (13): V = (4/3) pi (sum of the radii cubed) VOL / 10 [m^3], 0 < VOL <= 1.

    `cubed_radii` [m^3] is r1^3 + r2^3 for a pair, r^3 for a sphere-plane bridge (a wall carries no
    film). Arrays or Python floats (then a Python float: the neighbour range is fixed on the host).
    """
    return (4.0 / 3.0) * math.pi * cubed_radii * vol / 10.0


def bridge_volume(r1, r2, vol):
    """Liquid bridge volume of a pair V = (4/3) pi (r1^3 + r2^3) VOL / 10 [m^3], eq. (13)."""
    return liquid_volume(r1**3 + r2**3, vol)


def rupture_distance(volume, contact_angle):
    """Rupture separation d_crit = (1 + theta/2) V^(1/3) [m] (Lian et al. 1993), theta [rad]."""
    return (1.0 + 0.5 * contact_angle) * jnp.cbrt(volume)


def immersion_distance(gap, R, volume):
    """Immersion distance d_sp [m], eq. (12): (ds/2)(-1 + sqrt(1 + 2V/(pi R ds^2))).

    Written as a / (ds + sqrt(ds^2 + 2a)), a = V / (pi R): the same value, finite at ds = 0
    (where it is sqrt(V / (2 pi R))); ds < 0 (overlap) is clipped to 0.
    """
    a = volume / (jnp.pi * R)
    ds = jnp.maximum(gap, 0.0)
    return a / (ds + jnp.sqrt(ds * ds + 2.0 * a))


def capillary_force(gap, r1, r2, *, surface_tension, contact_angle, vol):
    """Attractive capillary force magnitude [N], eq. (11), zero beyond the rupture distance.

    F = 2 pi R gamma cos(theta) / (1 + ds / (2 d_sp)), evaluated in the equivalent form
    F0 (1 - ds / sqrt(ds^2 + 2V/(pi R))) that is finite at ds = 0; F = F0 while overlapping.

    Args:
      gap: Surface separation ds = |x1 - x2| - r1 - r2 [m] (negative: overlap).
      r1, r2: Radii [m]. surface_tension: gamma [N/m]. contact_angle: theta [rad].
      vol: Volume fraction VOL [-] of eq. (13).
    """
    return lsdyna_force(gap, capillary_radius(r1, r2), bridge_volume(r1, r2, vol), surface_tension, contact_angle)


def capillary_work(gap, r1, r2, *, surface_tension, contact_angle, vol):
    """Work [J] to pull a bridge of eq. (11) from the surface gap `gap` to rupture (zero beyond it).

    W = integral of F ds from max(gap, 0) to d_crit, in closed form
    W = F0 [(d_crit - sqrt(d_crit^2 + a)) - (s - sqrt(s^2 + a))], a = 2V/(pi R), s = max(gap, 0),
    F0 = 2 pi R gamma cos(theta): the bridge's share of the cohesive energy a granular body must
    lose to come apart (an overlapping pair counts from touching; its elastic overlap is not part of
    it). Summed over pairs and compared with a kinetic energy it tells whether eqs. (11)-(13) can
    hold a body together (results/capillary_range/bond_energy.py).

    Args: as `capillary_force` (gap [m], radii [m], surface_tension [N/m], contact_angle [rad], VOL [-]).
    """
    R = capillary_radius(r1, r2)
    V = bridge_volume(r1, r2, vol)
    a = 2.0 * V / (jnp.pi * R)
    f0 = 2.0 * jnp.pi * R * surface_tension * jnp.cos(contact_angle)
    dc = rupture_distance(V, contact_angle)
    s = jnp.where(gap > 0.0, jnp.minimum(gap, dc), 0.0)  # d/dgap at 0 is the touching side's, 0
    w = f0 * ((dc - jnp.sqrt(dc * dc + a)) - (s - jnp.sqrt(s * s + a)))
    return jnp.where(gap <= dc, w, 0.0)


def lsdyna_force(gap, R, V, surface_tension, contact_angle):
    """Eq. (11) [N] for a gap [m], an effective radius R [m] and a bridge volume V [m^3], zero
    beyond the rupture distance (see `capillary_force`); gamma [N/m], theta [rad]."""
    f0 = 2.0 * jnp.pi * R * surface_tension * jnp.cos(contact_angle)
    ds = jnp.maximum(gap, 0.0)
    f = f0 * (1.0 - ds / jnp.sqrt(ds * ds + 2.0 * V / (jnp.pi * R)))
    return jnp.where(gap <= rupture_distance(V, contact_angle), f, 0.0)


def rabinovich_force(gap, R, V, surface_tension, contact_angle):
    """Rabinovich et al. 2005 with the contact-line term [N] for a gap [m], R [m] and V [m^3], zero
    beyond the rupture distance (see `capillary_force_rabinovich`); gamma [N/m], theta [rad]."""
    a = V / (jnp.pi * R)
    ds = jnp.maximum(gap, 0.0)
    s = jnp.sqrt(ds * ds + 2.0 * a)
    dsp = a / (ds + s)  # eq. (12) in its form finite at ds = 0
    alpha = jnp.sqrt(2.0 * dsp / R)  # half-filling angle [rad], dsp > 0 whenever V > 0
    meniscus = jnp.cos(contact_angle) * (1.0 - ds / s)  # = cos(theta) / (1 + ds / (2 dsp))
    line = jnp.sin(alpha) * jnp.sin(contact_angle + alpha)
    f = 2.0 * jnp.pi * R * surface_tension * (meniscus + line)
    return jnp.where(gap <= rupture_distance(V, contact_angle), f, 0.0)


#: The capillary force laws by name, each (gap, R, V, surface_tension, contact_angle) -> F [N].
FORCES = {"lsdyna": lsdyna_force, "rabinovich": rabinovich_force}

#: Names of the force laws (the `capillary_law` keyword of make_state).
CAPILLARY_LAWS = tuple(FORCES)


def capillary_force_rabinovich(gap, r1, r2, *, surface_tension, contact_angle, vol):
    """Attractive capillary force [N] of Rabinovich et al. 2005 with the contact-line term.

    F = 2 pi R gamma [cos(theta) / (1 + ds / (2 d_sp)) + sin(alpha) sin(theta + alpha)] for
    0 <= ds <= d_crit, zero beyond; R, V, d_sp and d_crit as in eqs. (11)-(13) (R = 2 r1 r2 /
    (r1 + r2), Derjaguin). The first term is eq. (11) (the meniscus pressure and axial tension
    at the neck, what LS-DYNA keeps); the second is the vertical surface-tension pull along the
    three-phase contact line (Rabinovich et al. 2005, Langmuir 21:5451), of filling angle alpha
    given by the small-angle sphere geometry d_sp = R (1 - cos alpha) ~ R alpha^2 / 2, i.e.
    alpha^2 = 2 d_sp / R (docs/physics.md §4). While overlapping (ds < 0) the ds = 0 value is used.
    The first term is evaluated as cos(theta) (1 - ds / sqrt(ds^2 + 2V/(pi R))) and d_sp as
    a / (ds + sqrt(ds^2 + 2a)), a = V/(pi R), so value and gradient are finite at ds = 0.
    At ds = 0 the force exceeds F0 = 2 pi R gamma cos(theta) by 2 pi R gamma sin(alpha0)
    sin(theta + alpha0), alpha0^2 = 2 sqrt(V / (2 pi R)) / R; at d_crit it drops to zero.

    Args:
      gap: Surface separation ds = |x1 - x2| - r1 - r2 [m] (negative: overlap).
      r1, r2: Radii [m]. surface_tension: gamma [N/m]. contact_angle: theta [rad].
      vol: Volume fraction VOL [-] of eq. (13), 0 < VOL <= 1.
    """
    return rabinovich_force(gap, capillary_radius(r1, r2), bridge_volume(r1, r2, vol), surface_tension, contact_angle)


def wall_capillary_radius(r):
    """Effective radius of a sphere-plane bridge, R = 2 r [m]: the r2 -> infinity limit of
    2 r1 r2 / (r1 + r2) (Derjaguin convention: F0 = 4 pi r gamma cos(theta))."""
    return 2.0 * r


def wall_bridge_volume(r, vol):
    """Sphere-plane bridge volume V = (4/3) pi r^3 VOL / 10 [m^3]: eq. (13) with the grain's share
    only (a wall carries no water film; the particle brings the liquid it would give a pair)."""
    return liquid_volume(r**3, vol)


def wall_rupture_distance(r, vol, contact_angle):
    """Sphere-plane rupture separation (1 + theta/2) V^(1/3) [m] (Lian et al. 1993) with
    `wall_bridge_volume`; never above the pair range `capillary_range(r_max, ...)`, so the wall
    candidate list (reach interaction_range + skin) covers every wall bridge."""
    return rupture_distance(wall_bridge_volume(r, vol), contact_angle)


def capillary_force_wall(gap, r, *, surface_tension, contact_angle, vol, law: str = "lsdyna"):
    """Attractive sphere-plane (particle-wall) capillary force magnitude [N], zero beyond rupture.

    The pair law `law` ("lsdyna": eq. 11, "rabinovich": with the contact-line term) with the
    wall limit R = `wall_capillary_radius` = 2 r and V = `wall_bridge_volume`; cylinders and
    triangles are treated as their local tangent plane (wall curvature neglected, as in the
    contact). The contact-line filling angle keeps the Derjaguin form alpha^2 = 2 d_sp / R, which
    matches the sphere-plate geometry to leading order in alpha.

    Args:
      gap: Surface separation ds = (distance of the centre to the wall) - r [m].
      r: Particle radius [m]. surface_tension: gamma [N/m]. contact_angle: theta [rad].
      vol: VOL [-] of eq. (13). law: a name of `FORCES`, "lsdyna" or "rabinovich" (static).
    """
    fn = FORCES[check_capillary_law(law)]
    return fn(gap, wall_capillary_radius(r), wall_bridge_volume(r, vol), surface_tension, contact_angle)


def bridge_flag(previous, overlap, intact):
    """Bridge state with formation only on contact (Willett et al. 2000; MercuryDPM).

    A bridge forms when the bodies touch (overlap > 0) and persists, once formed, while the gap
    stays within the rupture distance (`intact`); it breaks beyond d_crit and does not re-form
    until the next contact. Args: previous flag (> 0: bridge), overlap [m], intact (bool).
    Returns the new flag (bool).
    """
    return (overlap > 0.0) | ((previous > 0.0) & intact)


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
    """The single-size form of `vol_from_saturation`: VOL = 10 S e / nc (docs/physics.md §4)."""
    if not 0 < saturation < 1:
        raise ValueError(f"Field 'saturation' = {saturation} [-] must lie in (0, 1)")
    if not void_ratio > 0 or not coordination > 0:
        raise ValueError(f"Fields 'void_ratio' = {void_ratio}, 'coordination' = {coordination} must be > 0")
    return 10.0 * saturation * void_ratio / coordination


def capillary_range(r_max, vol, contact_angle):
    """Largest rupture distance d_crit [m] over pairs of radius up to r_max [m] (neighbour cutoff),
    on the host: r_max [m], vol [-], contact_angle [rad] as Python floats."""
    return float((1.0 + 0.5 * contact_angle) * liquid_volume(2.0 * r_max**3, vol) ** (1.0 / 3.0))
