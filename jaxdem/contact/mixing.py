"""Parameter mixing: effective mass, stiffness, radii and friction of one contact.

Particle-particle: eq. (4) of Flores-Johnson et al. 2016 with both bulk moduli; particle-wall: the
wall is infinitely massive and large (spec PHYSICS 3): Kn = k_p r_p NORMK, m* = m_p, R_roll = r_p.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .normal import normal_stiffness
from .rolling import rolling_radius, rolling_stiffness

__all__ = ["ContactMix", "mix_particle_particle", "mix_particle_wall", "sphere_mass", "sphere_inertia"]


def sphere_mass(radius, density):
    """Mass of a solid sphere [kg] from radius [m] and density [kg/m^3]."""
    return (4.0 / 3.0) * jnp.pi * radius**3 * density


def sphere_inertia(mass, radius):
    """Moment of inertia 2/5 m r^2 [kg m^2] (spec PHYSICS 1)."""
    return 0.4 * mass * radius * radius


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ContactMix:
    """Mixed properties of one contact (all broadcast to the contact's shape).

    Attributes:
      kn: Normal stiffness [N/m]. kt: tangential stiffness [N/m]. meff: effective mass [kg].
      ndamp, tdamp: damping ratios [-]. mu_static, mu_dynamic: friction coefficients [-].
      fricr: rolling coefficient [-]. r_roll: rolling radius [m]. kr: rolling stiffness [N m/rad].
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
    fricr: jax.Array
    r_roll: jax.Array
    kr: jax.Array
    inertia_roll: jax.Array
    rdamp: jax.Array
    inertia_spin: jax.Array


def mix_particle_particle(r1, m1, r2, m2, params) -> ContactMix:
    """Mix two particles of the `params` material: radii [m], masses [kg]."""
    k = params.bulk_modulus()
    kn = normal_stiffness(k, r1, k, r2, params.NORMK)
    s1, s2 = sphere_inertia(m1, r1), sphere_inertia(m2, r2)
    i1 = s1 + m1 * r1 * r1
    i2 = s2 + m2 * r2 * r2
    rr = rolling_radius(r1, r2)
    fricr = jnp.broadcast_to(params.rolling_coefficient(rr), kn.shape)
    return ContactMix(
        kn=kn,
        kt=params.SHEARK * kn,
        meff=m1 * m2 / (m1 + m2),
        ndamp=params.NDAMP,
        tdamp=params.TDAMP,
        mu_static=params.fric,
        mu_dynamic=params.fric,
        fricr=fricr,
        r_roll=rr,
        kr=rolling_stiffness(kn, fricr, rr),
        inertia_roll=i1 * i2 / (i1 + i2),
        rdamp=params.rdamp,
        inertia_spin=s1 * s2 / (s1 + s2),
    )


def mix_particle_wall(r1, m1, params) -> ContactMix:
    """Mix a particle (radius [m], mass [kg]) with a rigid wall (spec PHYSICS 3)."""
    k = params.bulk_modulus()
    kn = k * r1 * params.NORMK
    fricr = jnp.broadcast_to(params.rolling_coefficient(r1, wall=True), kn.shape)
    return ContactMix(
        kn=kn,
        kt=params.SHEARK * kn,
        meff=m1,
        ndamp=params.NDAMP,
        tdamp=params.TDAMP,
        mu_static=params.frics,
        mu_dynamic=params.fricd,
        fricr=fricr,
        r_roll=r1,
        kr=rolling_stiffness(kn, fricr, r1),
        inertia_roll=sphere_inertia(m1, r1) + m1 * r1 * r1,
        rdamp=params.rdamp,
        inertia_spin=sphere_inertia(m1, r1),
    )
