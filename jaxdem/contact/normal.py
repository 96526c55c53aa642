"""Normal contact law: linear spring-dashpot with tension clipping.

Flores-Johnson et al. 2016, eqs. (3), (4), (7), (8); docs/physics.md §2.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["normal_stiffness", "normal_damping_coefficient", "normal_force", "restitution_coefficient",
           "linear_law"]


def normal_stiffness(k1, r1, k2, r2, normk):
    """Pair normal stiffness Kn [N/m], eq. (4): Kn = k1 r1 k2 r2 / (k1 r1 + k2 r2) * NORMK.

    Args:
      k1, k2: Compression (bulk) moduli [Pa]; pass `jnp.inf` for a rigid wall.
      r1, r2: Radii [m]; pass `jnp.inf` for a wall (its limit is k1 r1 NORMK).
      normk: Penalty factor NORMK [-].
    """
    a = k1 * r1
    b = k2 * r2
    # The wall limit (b -> inf) is a; written so that inf / inf never appears.
    return jnp.where(jnp.isinf(b), a, a * b / (a + jnp.where(jnp.isinf(b), 1.0, b))) * normk


def normal_damping_coefficient(kn, meff, ndamp):
    """Normal dashpot Dn = 2 NDAMP sqrt(m* Kn) [N s/m], eq. (8)."""
    return 2.0 * ndamp * jnp.sqrt(meff * kn)


def normal_force(overlap, overlap_rate, kn, meff, ndamp):
    """Magnitude of the normal contact force [N], eqs. (3) and (7), clipped at zero.

    Args:
      overlap: d = r1 + r2 - |x1 - x2| [m]; no force where d <= 0.
      overlap_rate: d(d)/dt [m/s], positive while approaching.
      kn: Normal stiffness [N/m]; meff: effective mass m1 m2/(m1 + m2) [kg]; ndamp: NDAMP [-].

    Returns:
      FN = max(0, Kn d + Dn d_dot) [N] where d > 0, else 0. The clip is the spec's choice: a
      contact never pulls (restitution then follows `restitution_coefficient`).
    """
    dn = normal_damping_coefficient(kn, meff, ndamp)
    f = kn * overlap + dn * overlap_rate
    return jnp.where(overlap > 0.0, jnp.maximum(f, 0.0), 0.0)


def restitution_coefficient(ndamp, clipped: bool = True):
    """Closed-form head-on restitution coefficient of the linear spring-dashpot (docs/physics.md §2).

    With the tension clip the contact ends when the force reaches zero:
    e = exp(-zeta psi / sqrt(1 - zeta^2)), psi = pi - atan2(2 zeta sqrt(1 - zeta^2), 1 - 2 zeta^2);
    without it, e = exp(-pi zeta / sqrt(1 - zeta^2)). zeta = NDAMP < 1.
    """
    z = jnp.asarray(ndamp)
    s = jnp.sqrt(1.0 - z * z)
    if clipped:
        psi = jnp.pi - jnp.arctan2(2.0 * z * s, 1.0 - 2.0 * z * z)
        return jnp.exp(-z * psi / s)
    return jnp.exp(-jnp.pi * z / s)


def linear_law(geom, mix):
    """The "normal" slot with `normal_force`: FN [N] of a `ContactGeometry` and its `ContactMix`
    (eqs. 3, 7, 8). The signature of every normal law of the table."""
    return normal_force(geom.overlap, geom.overlap_rate, mix.kn, mix.meff, mix.ndamp)
