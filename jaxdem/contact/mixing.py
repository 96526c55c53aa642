"""Parameter mixing: effective mass, stiffness, radii and friction of one contact.

Particle-particle: eq. (4) of Flores-Johnson et al. 2016 with both bulk moduli; particle-wall: the
wall is infinitely massive and large (docs/physics.md §3): Kn = k_p r_p NORMK, m* = m_p, R_roll = r_p.
Which Params field feeds the rolling coefficient, and R_roll of a pair, are entries of the law
table (`jaxdem.contact.laws`, slots "rolling", "rolling_wall" and "wall_sliding").
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .laws import Laws
from .normal import normal_stiffness
from .rolling import rolling_stiffness

__all__ = ["ContactMix", "mix_particle_particle", "mix_particle_wall", "rolling_coefficient", "sphere_mass",
           "sphere_inertia"]


def sphere_mass(radius, density):
    """Mass of a solid sphere [kg] from radius [m] and density [kg/m^3]."""
    return (4.0 / 3.0) * jnp.pi * radius**3 * density


def sphere_inertia(mass, radius):
    """Moment of inertia 2/5 m r^2 [kg m^2] (docs/physics.md §1)."""
    return 0.4 * mass * radius * radius


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ContactMix:
    """Mixed properties of one contact (all broadcast to the contact's shape).

    Attributes:
      kn: Normal stiffness [N/m]. kt: tangential stiffness [N/m]. meff: effective mass [kg].
      ndamp, tdamp: damping ratios [-]. mu_static, mu_dynamic: friction coefficients [-].
      rolling_coefficient: effective rolling coefficient mu_r [-], the cap being Mr = mu_r r_roll FN:
        fricr (or fricr_wall) under the fricr lever convention, L / r_roll for a fixed lever L [m]
        (`laws.RollingLaw.lever`). r_roll: rolling radius [m]. kr: rolling stiffness [N m/rad].
      inertia_roll: effective rolling inertia [kg m^2]. rdamp: rolling damping ratio [-].
      inertia_spin: effective spin inertia of the relative rotation, I1 I2 / (I1 + I2) with
        I = 2/5 m r^2 (a wall: I1) [kg m^2]; the constant rolling law's limiter uses it (a torque
        M on body 1 and -M on body 2 changes w1 - w2 by M dt / inertia_spin in one step).
    """

    kn: jax.Array
    kt: jax.Array
    meff: jax.Array
    ndamp: jax.Array
    tdamp: jax.Array
    mu_static: jax.Array
    mu_dynamic: jax.Array
    rolling_coefficient: jax.Array
    r_roll: jax.Array
    kr: jax.Array
    inertia_roll: jax.Array
    rdamp: jax.Array
    inertia_spin: jax.Array


def rolling_coefficient(params, r_roll, laws: Laws, wall: bool = False):
    """Effective rolling coefficient mu_r [-] of a contact of rolling radius `r_roll` [m], such that
    the cap is Mr = mu_r r_roll FN, from the Params field the table's entries name: on a wall the
    "rolling_wall" entry's own field (fricd by default, fricr_wall under "own"); else fricr (lever
    "fricr") or rolling_lever / r_roll (lever "fixed", Mr = rolling_lever FN)."""
    if wall and laws.entry("rolling_wall").own:
        return getattr(params, laws.entry("rolling_wall").field)
    if laws.entry("rolling").lever == "fixed":
        return params.rolling_lever / r_roll
    return params.fricr


def mix_particle_particle(r1, m1, r2, m2, params, laws: Laws = Laws()) -> ContactMix:
    """Mix two particles of the `params` material: radii [m], masses [kg]; `laws` picks R_roll and
    the rolling coefficient's field (`jaxdem.contact.laws`)."""
    k = params.bulk_modulus()
    kn = normal_stiffness(k, r1, k, r2, params.NORMK)
    s1, s2 = sphere_inertia(m1, r1), sphere_inertia(m2, r2)
    i1 = s1 + m1 * r1 * r1
    i2 = s2 + m2 * r2 * r2
    rr = laws.entry("rolling").radius(r1, r2)
    mu_r = jnp.broadcast_to(rolling_coefficient(params, rr, laws), kn.shape)
    return ContactMix(
        kn=kn,
        kt=params.SHEARK * kn,
        meff=m1 * m2 / (m1 + m2),
        ndamp=params.NDAMP,
        tdamp=params.TDAMP,
        mu_static=params.fric,
        mu_dynamic=params.fric,
        rolling_coefficient=mu_r,
        r_roll=rr,
        kr=rolling_stiffness(kn, mu_r, rr),
        inertia_roll=i1 * i2 / (i1 + i2),
        rdamp=params.rdamp,
        inertia_spin=s1 * s2 / (s1 + s2),
    )


def mix_particle_wall(r1, m1, params, laws: Laws = Laws()) -> ContactMix:
    """Mix a particle (radius [m], mass [kg]) with a rigid wall (docs/physics.md §3); R_roll = r_p and
    the sliding and rolling coefficients' fields from `laws` (slots "wall_sliding", "rolling_wall")."""
    k = params.bulk_modulus()
    kn = k * r1 * params.NORMK
    mu_r = jnp.broadcast_to(rolling_coefficient(params, r1, laws, wall=True), kn.shape)
    return ContactMix(
        kn=kn,
        kt=params.SHEARK * kn,
        meff=m1,
        ndamp=params.NDAMP,
        tdamp=params.TDAMP,
        mu_static=params.frics,
        mu_dynamic=getattr(params, laws.entry("wall_sliding").dynamic),
        rolling_coefficient=mu_r,
        r_roll=r1,
        kr=rolling_stiffness(kn, mu_r, r1),
        inertia_roll=sphere_inertia(m1, r1) + m1 * r1 * r1,
        rdamp=params.rdamp,
        inertia_spin=sphere_inertia(m1, r1),
    )
