"""Total force and torque on every particle for one step (pairs, walls, gravity excluded).

Pairs are evaluated once each (half list) and reduced to particles by scatter-add; walls are
evaluated densely per (particle, wall). Both go through `jaxdem.contact.evaluate`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .contact import capillary as _cap
from .contact.geometry import sphere_sphere
from .contact.mixing import mix_particle_particle, mix_particle_wall, sphere_inertia, sphere_mass
from .contact.model import evaluate
from .walls import wall_geometry_entries

__all__ = ["ForceResult", "compute_forces"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ForceResult:
    """Forces of one step.

    Attributes:
      force: Contact force on each particle [N], (N, 3).
      torque: Contact torque on each particle [N m], (N, 3).
      pair_history, wall_history: Updated per-contact histories.
      wall_force: Force of the particles on each wall [N], (W, 3).
      max_overlap_ratio: Largest overlap / smaller radius over all contacts [-].
      n_contacts: Number of particle-particle contacts with overlap > 0.
      wall_entry_force: Force of each (particle, wall) entry on its particle [N], (E, 3); the
        wall feels the opposite (zero for entries out of contact).
      wall_entry_weights: Barycentric weights of the contact point on the entry's triangle,
        (E, 3) (zero for planes and cylinders): the FEM coupling hands the reaction to nodes.
    """

    force: jax.Array
    torque: jax.Array
    pair_history: dict
    wall_history: dict
    wall_force: jax.Array
    max_overlap_ratio: jax.Array
    n_contacts: jax.Array
    wall_entry_force: jax.Array
    wall_entry_weights: jax.Array


def compute_forces(state, params, config, dt) -> ForceResult:
    """Contact forces and torques for `state` (traceable; `config` static)."""
    N = state.n
    x, v, w, r = state.position, state.velocity, state.angular_velocity, state.radius
    m = sphere_mass(r, params.density)
    # One row gather per side instead of one per field: gathers dominate on CPU.
    packed = jnp.concatenate([x, v, w, r[:, None], m[:, None]], axis=1)
    pl = state.pairs
    valid = pl.i < N
    ii = jnp.where(valid, pl.i, 0)
    jj = jnp.where(valid, pl.j, 0)
    a, b = packed[ii], packed[jj]
    r1, r2 = a[:, 9], b[:, 9]
    geom = sphere_sphere(a[:, 0:3], a[:, 3:6], a[:, 6:9], r1, b[:, 0:3], b[:, 3:6], b[:, 6:9], r2)
    mix = mix_particle_particle(r1, a[:, 10], r2, b[:, 10], params)
    law = getattr(config, "capillary_law", "lsdyna")
    rolling_law = getattr(config, "rolling_law", "spring")
    on_contact = config.capillary and getattr(config, "capillary_on_contact", False)

    def capillary(g):
        return _cap.pair_force_fn(law)(-g.overlap, r1, r2, surface_tension=params.surface_tension,
                                       contact_angle=params.contact_angle, vol=params.VOL)

    def intact(g):
        return -g.overlap <= _cap.rupture_distance(_cap.bridge_volume(r1, r2, params.VOL), params.contact_angle)

    cap_fn = capillary if config.capillary else None
    res = evaluate(geom, mix, state.pair_history, dt, rolling=config.rolling, rolling_law=rolling_law,
                   capillary_fn=cap_fn, valid=valid, capillary_intact_fn=intact if on_contact else None)
    ft = jnp.concatenate([jnp.concatenate([res.force, res.torque1], 1), jnp.concatenate([-res.force, res.torque2], 1)])
    acc = jax.ops.segment_sum(ft, jnp.concatenate([ii, jj]), N)
    contact = valid & (geom.overlap > 0)
    ratio = jnp.max(jnp.where(contact, geom.overlap / jnp.minimum(r1, r2), 0.0), initial=0.0)
    n_contacts = jnp.sum(contact)

    W = sum(state.walls.counts)
    wall_history = state.wall_history
    wall_force = jnp.zeros((W, 3), x.dtype)
    E = pl.wall_p.shape[0]
    entry_force = jnp.zeros((E, 3), x.dtype)
    entry_weights = jnp.zeros((E, 3), x.dtype)
    if W:
        # Only the (particle, wall) entries within reach at the last rebuild are evaluated.
        wvalid = pl.wall_p < N
        pp = jnp.where(wvalid, pl.wall_p, 0)
        c = packed[pp]
        rw = c[:, 9]
        wg, wok, wts = wall_geometry_entries(c[:, 0:3], c[:, 3:6], c[:, 6:9], rw, state.walls, pl.wall_w)
        wvalid = wvalid & wok & state.active[pp]
        P, C, T = state.walls.counts
        if T:
            wvalid = _one_triangle_contact(wvalid, wg.overlap, pp, pl.wall_w, P + C, state.walls.tri_surface)
        wmix = mix_particle_wall(rw, c[:, 10], params)
        wcap = wintact = None
        if config.capillary and getattr(config, "capillary_walls", False):
            # Sphere-plane bridges (R = 2 r, the grain's share of eq. 13): spec PHYSICS 3 option.
            def _wall_capillary(g):
                return _cap.capillary_force_wall(-g.overlap, rw, surface_tension=params.surface_tension,
                                                 contact_angle=params.contact_angle, vol=params.VOL, law=law)

            wcap = _wall_capillary
            if on_contact:
                def _wall_bridge_intact(g):
                    return -g.overlap <= _cap.wall_rupture_distance(rw, params.VOL, params.contact_angle)

                wintact = _wall_bridge_intact
        wres = evaluate(wg, wmix, state.wall_history, dt, rolling=config.rolling, rolling_law=rolling_law,
                        valid=wvalid, capillary_fn=wcap, capillary_intact_fn=wintact)
        acc = acc + jax.ops.segment_sum(jnp.concatenate([wres.force, wres.torque1], 1), pp, N,
                                        indices_are_sorted=True)
        wall_history = wres.history
        entry_force = jnp.where(wvalid[:, None], wres.force, 0.0)
        if T:
            entry_weights = jnp.where((pl.wall_w >= P + C)[:, None], wts, 0.0)
        wall_force = -jax.ops.segment_sum(wres.force, pl.wall_w, W)
        wcontact = wvalid & (wg.overlap > 0)
        ratio = jnp.maximum(ratio, jnp.max(jnp.where(wcontact, wg.overlap / rw, 0.0), initial=0.0))
    return ForceResult(force=acc[:, 0:3], torque=acc[:, 3:6], pair_history=res.history, wall_history=wall_history,
                       wall_force=wall_force, max_overlap_ratio=ratio, n_contacts=n_contacts,
                       wall_entry_force=entry_force, wall_entry_weights=entry_weights)


def _one_triangle_contact(valid, overlap, p, w, first_tri, tri_surface):
    """Keep, per particle and triangle surface, only its deepest triangle contact (lowest index on ties).

    A grain on the seam of two triangles (or a vertex fan) touches each at the same closest
    point; counting each would multiply the force. One contact per grain per surface is exact
    for convex surfaces (plates, bar faces); a grain in a concave corner of one surface feels
    only the deeper face, so surfaces that meet at an angle (a bar face and a sleeve) are given
    different surface ids. Entries are sorted by (particle, wall) and each surface is a
    contiguous block of triangles, so a (particle, surface) group is a run of entries.
    """
    E = p.shape[0]
    is_tri = valid & (w >= first_tri)
    surf = jnp.where(w >= first_tri, tri_surface[jnp.clip(w - first_tri, 0, tri_surface.shape[0] - 1)], -1)
    new_run = jnp.concatenate([jnp.ones((1,), bool), (p[1:] != p[:-1]) | (surf[1:] != surf[:-1])])
    seg = jnp.cumsum(new_run) - 1
    ov = jnp.where(is_tri, overlap, -jnp.inf)
    best = jax.ops.segment_max(ov, seg, E, indices_are_sorted=True)
    cand = is_tri & (ov >= best[seg])
    big = jnp.iinfo(jnp.int32).max
    first = jax.ops.segment_min(jnp.where(cand, w, big), seg, E, indices_are_sorted=True)
    keep = cand & (w == first[seg])
    return jnp.where(w >= first_tri, keep, valid)


def particle_mass_inertia(radius, params):
    """Mass [kg] and moment of inertia [kg m^2] of each particle."""
    m = sphere_mass(radius, params.density)
    return m, sphere_inertia(m, radius)
