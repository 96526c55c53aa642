"""Per-contact geometry: overlap, normal, relative velocities (one pair; walls reuse it).

Kept apart from the laws (as in Yade and MercuryDPM) so that particle-particle, particle-wall and
particle-FEM-segment contacts all feed the same law functions.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

__all__ = ["ContactGeometry", "sphere_sphere", "sphere_point"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ContactGeometry:
    """Geometry of one contact between body 1 (a sphere) and body 2 (sphere or wall).

    Attributes:
      normal: Unit normal from body 2 to body 1, shape (..., 3).
      overlap: Overlap d = r1 + r2 - distance [m] (negative: surface gap), shape (...).
      overlap_rate: d(d)/dt [m/s], positive while approaching.
      v_t: Tangential relative velocity of 1 w.r.t. 2 at the contact point [m/s], (..., 3).
      w_roll: Tangential part of the relative angular velocity w1 - w2 [rad/s], (..., 3).
      arm1: Distance from the centre of body 1 to the contact point [m]: r1 - d/2 for two spheres
        (the point in the middle of the overlap), r1 against a wall.
      arm2: Same for body 2 [m]: r2 - d/2 (0 for walls: they take no torque here).
    """

    normal: jax.Array
    overlap: jax.Array
    overlap_rate: jax.Array
    v_t: jax.Array
    w_roll: jax.Array
    arm1: jax.Array
    arm2: jax.Array


def _tangential(v, n):
    return v - jnp.sum(v * n, axis=-1, keepdims=True) * n


def sphere_sphere(x1, v1, w1, r1, x2, v2, w2, r2) -> ContactGeometry:
    """Geometry of two spheres (positions [m], velocities [m/s], angular velocities [rad/s], radii [m])."""
    dx = x1 - x2
    dist2 = jnp.sum(dx * dx, axis=-1, keepdims=True)
    # Padded or coincident pairs: a finite fake normal keeps values and gradients NaN-free.
    safe = dist2 > 0.0
    dist = jnp.sqrt(jnp.where(safe, dist2, 1.0))
    n = jnp.where(safe, dx / dist, jnp.array([0.0, 0.0, 1.0], dx.dtype))
    dist = jnp.where(safe, dist, 0.0)[..., 0]
    overlap = r1 + r2 - dist
    # The contact point lies in the middle of the overlap: lever arms r - d/2 that sum to the
    # centre distance, so the friction torques and the moment of the force pair cancel (angular
    # momentum is conserved exactly).
    arm1, arm2 = r1 - 0.5 * overlap, r2 - 0.5 * overlap
    dv = v1 - v2
    rel = dv - jnp.cross(arm1[..., None] * w1 + arm2[..., None] * w2, n)
    return ContactGeometry(
        normal=n,
        overlap=overlap,
        overlap_rate=-jnp.sum(dv * n, axis=-1),
        v_t=_tangential(rel, n),
        w_roll=_tangential(w1 - w2, n),
        arm1=arm1,
        arm2=arm2,
    )


def sphere_point(x1, v1, w1, r1, point, v_point, normal, distance) -> ContactGeometry:
    """Geometry of a sphere against a wall whose closest surface point is `point`.

    Args:
      x1, v1, w1, r1: Sphere centre [m], velocity [m/s], angular velocity [rad/s], radius [m].
      point: Closest point on the wall [m], (..., 3); v_point: wall velocity there [m/s].
      normal: Unit normal from the wall towards the sphere centre, (..., 3).
      distance: Signed distance centre - surface along `normal` [m], (...).
    """
    overlap = r1 - distance
    dv = v1 - v_point
    rel = dv - jnp.cross(r1[..., None] * w1, normal)
    return ContactGeometry(
        normal=normal,
        overlap=overlap,
        overlap_rate=-jnp.sum(dv * normal, axis=-1),
        v_t=_tangential(rel, normal),
        w_roll=_tangential(w1, normal),
        arm1=r1,
        arm2=jnp.zeros_like(r1),
    )
