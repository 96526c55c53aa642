"""Walls: infinite planes, finite cylinders (inside or outside) and triangle surfaces.

A wall only provides geometry (closest point, normal, distance, velocity there); the force comes
from the same laws as particle-particle contacts with the wall limit of the mixing rules (docs/physics.md §3). Every wall moves with a prescribed velocity (the slump-test tube lift). Triangle
surfaces also return barycentric weights, so the FEM coupling can hand the reaction to nodes.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .contact import geometry as _geometry

__all__ = ["Walls", "make_walls", "cast_walls", "plane_closest", "cylinder_closest", "triangle_closest", "advance_walls"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Walls:
    """All walls of a simulation (traced; counts are fixed by the array shapes).

    Attributes:
      plane_point: A point on each plane [m], (P, 3).
      plane_normal: Unit normal of each plane, pointing to the particle side, (P, 3).
      plane_velocity: Translation velocity [m/s], (P, 3).
      cyl_base: Point on the axis at the cylinder's lower end [m], (C, 3).
      cyl_axis: Unit axis direction, (C, 3).
      cyl_radius: Radius of the cylindrical surface [m], (C,).
      cyl_length: Length along the axis [m], (C,).
      cyl_side: +1 particles inside (a tube), -1 outside (a post), (C,).
      cyl_velocity: Translation velocity [m/s], (C, 3).
      tri_vertices: Triangle corners [m], (T, 3, 3); particles contact either face.
      tri_velocity: Corner velocities [m/s], (T, 3, 3).
      tri_surface: Surface id of each triangle, (T,) int32. A grain keeps one contact per
        surface (its deepest triangle); the triangles of one surface are contiguous.
      tri_inverse_mass: Inverse mass of each corner [1/kg], (T, 3); 0 = rigid. An FEM face's
        corners carry their nodes' lumped masses, so a contact's dashpot uses the reduced mass of
        grain and face (docs/physics.md §7).
    """

    plane_point: jax.Array
    plane_normal: jax.Array
    plane_velocity: jax.Array
    cyl_base: jax.Array
    cyl_axis: jax.Array
    cyl_radius: jax.Array
    cyl_length: jax.Array
    cyl_side: jax.Array
    cyl_velocity: jax.Array
    tri_vertices: jax.Array
    tri_velocity: jax.Array
    tri_surface: jax.Array
    tri_inverse_mass: jax.Array

    @property
    def counts(self) -> tuple[int, int, int]:
        """(planes, cylinders, triangles)."""
        return self.plane_point.shape[0], self.cyl_base.shape[0], self.tri_vertices.shape[0]


def _arr(x, shape, dtype, name):
    a = np.asarray(x, dtype=float).reshape(shape) if x is not None else np.zeros(shape)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"Wall field '{name}' must be finite, got {a.tolist()}")
    # Kept in float64 numpy until `make_state` casts to the run's dtype, so unit normals built in
    # a float32 session are not rounded before a float64 run uses them.
    return a if dtype is None else jnp.asarray(a, dtype)


def make_walls(planes=(), cylinders=(), triangles=None, triangle_velocity=None, triangle_surface=None,
               triangle_inverse_mass=None, dtype=None) -> Walls:
    """Build `Walls` from plain descriptions (validated eagerly).

    Args:
      planes: Sequence of dicts {point [m] (3,), normal (3,), velocity [m/s] (3,) optional}.
      cylinders: Sequence of dicts {base [m] (3,), axis (3,), radius [m], length [m],
        inside (bool, default True), velocity [m/s] (3,) optional}.
      triangles: Optional array of triangle corners [m], (T, 3, 3).
      triangle_velocity: Optional corner velocities [m/s], (T, 3, 3).
      triangle_surface: Optional surface id of each triangle (T,) int (default: all one surface);
        ids must be non-decreasing (each surface a contiguous block).
      triangle_inverse_mass: Optional inverse corner masses [1/kg], (T, 3), >= 0 (default 0:
        rigid triangles).
      dtype: Floating dtype, or None (default) to keep float64 numpy arrays until `make_state`.
    """
    pp, pn, pv = [], [], []
    for k, p in enumerate(planes):
        n = np.asarray(p["normal"], float)
        if n.shape != (3,) or np.linalg.norm(n) == 0:
            raise ValueError(f"planes[{k}].normal must be a non-zero 3-vector, got {p['normal']}")
        pp.append(p["point"]); pn.append(n / np.linalg.norm(n)); pv.append(p.get("velocity", (0, 0, 0)))
    cb, ca, cr, cl, cs, cv = [], [], [], [], [], []
    for k, c in enumerate(cylinders):
        a = np.asarray(c.get("axis", (0, 0, 1)), float)
        if a.shape != (3,) or np.linalg.norm(a) == 0:
            raise ValueError(f"cylinders[{k}].axis must be a non-zero 3-vector, got {c.get('axis')}")
        if not float(c["radius"]) > 0:
            raise ValueError(f"cylinders[{k}].radius = {c['radius']} [m] must be > 0")
        if not float(c["length"]) > 0:
            raise ValueError(f"cylinders[{k}].length = {c['length']} [m] must be > 0")
        cb.append(c["base"]); ca.append(a / np.linalg.norm(a)); cr.append(c["radius"]); cl.append(c["length"])
        cs.append(1.0 if c.get("inside", True) else -1.0); cv.append(c.get("velocity", (0, 0, 0)))
    P, C = len(pp), len(cb)
    tv = np.zeros((0, 3, 3)) if triangles is None else np.asarray(triangles, float)
    if tv.ndim != 3 or tv.shape[1:] != (3, 3):
        raise ValueError(f"triangles must have shape (T, 3, 3) [m], got {tv.shape}")
    T = tv.shape[0]
    ts = np.zeros(T, np.int32) if triangle_surface is None else np.asarray(triangle_surface).astype(np.int32)
    if triangle_inverse_mass is not None and np.any(np.asarray(triangle_inverse_mass, float) < 0):
        raise ValueError("Wall field 'triangle inverse mass' [1/kg] must be >= 0 (0 = rigid)")
    if ts.shape != (T,) or (T > 1 and np.any(np.diff(ts) < 0)):
        raise ValueError(f"triangle_surface must be a non-decreasing (T,) = ({T},) integer array, got shape {ts.shape}")
    return Walls(
        plane_point=_arr(pp, (P, 3), dtype, "plane point"),
        plane_normal=_arr(pn, (P, 3), dtype, "plane normal"),
        plane_velocity=_arr(pv, (P, 3), dtype, "plane velocity"),
        cyl_base=_arr(cb, (C, 3), dtype, "cylinder base"),
        cyl_axis=_arr(ca, (C, 3), dtype, "cylinder axis"),
        cyl_radius=_arr(cr, (C,), dtype, "cylinder radius"),
        cyl_length=_arr(cl, (C,), dtype, "cylinder length"),
        cyl_side=_arr(cs, (C,), dtype, "cylinder side"),
        cyl_velocity=_arr(cv, (C, 3), dtype, "cylinder velocity"),
        tri_vertices=_arr(tv, (T, 3, 3), dtype, "triangles"),
        tri_velocity=_arr(triangle_velocity, (T, 3, 3), dtype, "triangle velocity"),
        tri_surface=ts if dtype is None else jnp.asarray(ts),
        tri_inverse_mass=_arr(triangle_inverse_mass, (T, 3), dtype, "triangle inverse mass"),
    )


def cast_walls(walls: Walls, dtype) -> Walls:
    """`walls` as jax arrays, floating fields in `dtype` (surface ids stay int32)."""
    def cast(a):
        a = np.asarray(a) if not isinstance(a, jax.Array) else a
        return jnp.asarray(a, dtype) if jnp.issubdtype(a.dtype, jnp.floating) else jnp.asarray(a, jnp.int32)
    return jax.tree_util.tree_map(cast, walls)


def advance_walls(walls: Walls, dt) -> Walls:
    """Move every wall by its velocity over dt [s]."""
    return dataclasses.replace(
        walls,
        plane_point=walls.plane_point + walls.plane_velocity * dt,
        cyl_base=walls.cyl_base + walls.cyl_velocity * dt,
        tri_vertices=walls.tri_vertices + walls.tri_velocity * dt,
    )


def plane_closest(x, point, normal):
    """Closest point, unit normal and signed distance [m] of centre x to a plane (one pair)."""
    dist = jnp.sum((x - point) * normal, axis=-1)
    return x - dist[..., None] * normal, normal, dist


def cylinder_closest(x, base, axis, radius, length, side):
    """Closest point on a finite cylindrical shell, the normal towards x and the distance [m].

    Within the axial extent the distance is signed (side +1: positive inside); beyond an end the
    closest point is on the rim circle, so grains under a lifted tube meet its edge correctly.
    """
    rel = x - base
    h = jnp.sum(rel * axis, axis=-1)
    radial = rel - h[..., None] * axis
    rho2 = jnp.sum(radial * radial, axis=-1)
    ok = rho2 > 0.0
    rho = jnp.sqrt(jnp.where(ok, rho2, 1.0))
    e_r = jnp.where(ok[..., None], radial / rho[..., None], _any_perpendicular(axis))
    rho = jnp.where(ok, rho, 0.0)
    hc = jnp.clip(h, 0.0, length)
    point = base + hc[..., None] * axis + radius[..., None] * e_r
    d = x - point
    dd2 = jnp.sum(d * d, axis=-1)
    okd = dd2 > 0.0
    dd = jnp.sqrt(jnp.where(okd, dd2, 1.0))
    in_range = (h >= 0.0) & (h <= length)
    n_side = -side[..., None] * e_r
    normal = jnp.where(in_range[..., None] | ~okd[..., None], n_side, d / dd[..., None])
    dist = jnp.where(in_range, side * (radius - rho), dd)
    return point, normal, dist


def _any_perpendicular(axis):
    trial = jnp.where(jnp.abs(axis[..., :1]) < 0.9, jnp.array([1.0, 0.0, 0.0], axis.dtype),
                      jnp.array([0.0, 1.0, 0.0], axis.dtype))
    p = trial - jnp.sum(trial * axis, axis=-1, keepdims=True) * axis
    return p / jnp.linalg.norm(p, axis=-1, keepdims=True)


def triangle_closest(x, tri):
    """Closest point of triangle `tri` (3, 3) to x (3,) and its barycentric weights (3,).

    Region tests of Ericson, Real-Time Collision Detection (2005), section 5.1.5, written
    branch-free so it vectorises. Returns (point [m], normal towards x, distance [m], weights).
    """
    a, b, c = tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]
    ab, ac, ap = b - a, c - a, x - a
    dot = lambda u, v: jnp.sum(u * v, axis=-1)
    d1, d2 = dot(ab, ap), dot(ac, ap)
    bp = x - b
    d3, d4 = dot(ab, bp), dot(ac, bp)
    cp = x - c
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    safe = lambda q: jnp.where(q == 0.0, 1.0, q)
    # Face interior.
    denom = safe(va + vb + vc)
    v_f, w_f = vb / denom, vc / denom
    wts = jnp.stack([1.0 - v_f - w_f, v_f, w_f], axis=-1)
    # Edge BC.
    t_bc = (d4 - d3) / safe((d4 - d3) + (d5 - d6))
    wts = jnp.where(((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0))[..., None],
                    jnp.stack([jnp.zeros_like(t_bc), 1.0 - t_bc, t_bc], -1), wts)
    # Edge AC.
    t_ac = d2 / safe(d2 - d6)
    wts = jnp.where(((vb <= 0) & (d2 >= 0) & (d6 <= 0))[..., None],
                    jnp.stack([1.0 - t_ac, jnp.zeros_like(t_ac), t_ac], -1), wts)
    # Edge AB.
    t_ab = d1 / safe(d1 - d3)
    wts = jnp.where(((vc <= 0) & (d1 >= 0) & (d3 <= 0))[..., None],
                    jnp.stack([1.0 - t_ab, t_ab, jnp.zeros_like(t_ab)], -1), wts)
    one, zero = jnp.ones_like(d1), jnp.zeros_like(d1)
    wts = jnp.where(((d6 >= 0) & (d5 <= d6))[..., None], jnp.stack([zero, zero, one], -1), wts)
    wts = jnp.where(((d3 >= 0) & (d4 <= d3))[..., None], jnp.stack([zero, one, zero], -1), wts)
    wts = jnp.where(((d1 <= 0) & (d2 <= 0))[..., None], jnp.stack([one, zero, zero], -1), wts)
    point = jnp.sum(wts[..., None] * tri, axis=-2)
    d = x - point
    dist2 = jnp.sum(d * d, axis=-1)
    ok = dist2 > 0.0
    dist = jnp.sqrt(jnp.where(ok, dist2, 1.0))
    face_n = jnp.cross(ab, ac)
    face_n = face_n / jnp.linalg.norm(face_n, axis=-1, keepdims=True)
    normal = jnp.where(ok[..., None], d / dist[..., None], face_n)
    return point, normal, jnp.where(ok, dist, 0.0), wts


def wall_geometry(x, v, w, r, walls: Walls):
    """Contact geometry of every particle against every wall.

    Args: x, v, w: (N, 3) positions [m], velocities [m/s], angular velocities [rad/s];
      r: (N,) radii [m].

    Returns:
      (ContactGeometry with leading shape (N, W), valid mask (N, W), triangle weights (N, T, 3)),
      walls ordered planes, cylinders, triangles.
    """
    xs, vs, ws, rs = x[:, None, :], v[:, None, :], w[:, None, :], r[:, None]
    pts, nrm, dst, vel = [], [], [], []
    P, C, T = walls.counts
    if P:
        p, n, d = plane_closest(xs, walls.plane_point[None], walls.plane_normal[None])
        pts.append(p); nrm.append(n); dst.append(d); vel.append(jnp.broadcast_to(walls.plane_velocity[None], p.shape))
    if C:
        p, n, d = cylinder_closest(xs, walls.cyl_base[None], walls.cyl_axis[None], walls.cyl_radius[None],
                                   walls.cyl_length[None], walls.cyl_side[None])
        pts.append(p); nrm.append(n); dst.append(d); vel.append(jnp.broadcast_to(walls.cyl_velocity[None], p.shape))
    wts = None
    if T:
        p, n, d, wts = triangle_closest(xs, walls.tri_vertices[None])
        pts.append(p); nrm.append(n); dst.append(d)
        vel.append(jnp.sum(wts[..., None] * walls.tri_velocity[None], axis=-2))
    shapes = [q.shape for q in pts]
    point = jnp.concatenate(pts, axis=1)
    normal = jnp.concatenate([jnp.broadcast_to(q, s) for q, s in zip(nrm, shapes)], axis=1)
    dist = jnp.concatenate([jnp.broadcast_to(q, s[:-1]) for q, s in zip(dst, shapes)], axis=1)
    vpt = jnp.concatenate([jnp.broadcast_to(q, s) for q, s in zip(vel, shapes)], axis=1)
    rb = jnp.broadcast_to(rs, dist.shape)
    geom = _geometry.sphere_point(jnp.broadcast_to(xs, point.shape), jnp.broadcast_to(vs, point.shape),
                                  jnp.broadcast_to(ws, point.shape), rb, point, vpt, normal, dist)
    # A centre more than one radius behind a surface has passed through it: no contact.
    valid = dist > -rb
    return geom, valid, wts


def wall_geometry_entries(x, v, w, r, walls: Walls, widx):
    """Contact geometry for a list of (particle, wall) entries.

    Args: x, v, w: (E, 3) centre [m], velocity [m/s], angular velocity [rad/s] of each entry's
      particle; r: (E,) radii [m]; widx: (E,) global wall index (planes, then cylinders, then
      triangles).

    Returns:
      (ContactGeometry with leading shape (E,), valid mask (E,), triangle weights (E, 3) or None).
    """
    P, C, T = walls.counts
    pts, nrm, dst, vel, kinds = [], [], [], [], []
    if P:
        k = jnp.clip(widx, 0, P - 1)
        p, n, d = plane_closest(x, walls.plane_point[k], walls.plane_normal[k])
        pts.append(p); nrm.append(n); dst.append(d); vel.append(walls.plane_velocity[k]); kinds.append(widx < P)
    if C:
        k = jnp.clip(widx - P, 0, C - 1)
        p, n, d = cylinder_closest(x, walls.cyl_base[k], walls.cyl_axis[k], walls.cyl_radius[k],
                                   walls.cyl_length[k], walls.cyl_side[k])
        pts.append(p); nrm.append(n); dst.append(d); vel.append(walls.cyl_velocity[k])
        kinds.append((widx >= P) & (widx < P + C))
    wts = None
    if T:
        k = jnp.clip(widx - P - C, 0, T - 1)
        p, n, d, wts = triangle_closest(x, walls.tri_vertices[k])
        pts.append(p); nrm.append(n); dst.append(d)
        vel.append(jnp.sum(wts[..., None] * walls.tri_velocity[k], axis=-2)); kinds.append(widx >= P + C)
    point, normal, dist, vpt = pts[0], nrm[0], dst[0], vel[0]
    for q in range(1, len(pts)):
        sel = kinds[q]
        point = jnp.where(sel[:, None], pts[q], point)
        normal = jnp.where(sel[:, None], nrm[q], normal)
        dist = jnp.where(sel, dst[q], dist)
        vpt = jnp.where(sel[:, None], vel[q], vpt)
    geom = _geometry.sphere_point(x, v, w, r, point, vpt, normal, dist)
    return geom, dist > -r, wts


def wall_displacement2(a: Walls, b: Walls):
    """Largest squared displacement [m^2] of any wall between two snapshots."""
    out = jnp.zeros((), a.plane_point.dtype)
    for u, q in ((a.plane_point, b.plane_point), (a.cyl_base, b.cyl_base), (a.tri_vertices, b.tri_vertices)):
        if u.size:
            d = (u - q).reshape(-1, 3)
            out = jnp.maximum(out, jnp.max(jnp.sum(d * d, axis=-1)))
    return out


def quads_to_triangles(vertices, quads):
    """Split bilinear quad faces into triangles for the contact search.

    Args:
      vertices: Node coordinates [m], (V, 3). quads: node indices, (Q, 4), counter-clockwise.

    Returns:
      (triangles [m] (2Q, 3, 3), node indices of each triangle corner (2Q, 3)), so a contact's
      barycentric weights hand its reaction to the quad's nodes (FEM coupling).
    """
    v = np.asarray(vertices, float)
    q = np.asarray(quads, int)
    if v.ndim != 2 or v.shape[1] != 3 or q.ndim != 2 or q.shape[1] != 4:
        raise ValueError(f"vertices must be (V, 3) [m] and quads (Q, 4), got {v.shape} and {q.shape}")
    if q.size and (q.min() < 0 or q.max() >= len(v)):
        raise ValueError("quads index a vertex that does not exist")
    nodes = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]], axis=0)
    return v[nodes], nodes
