"""Total force and torque on every particle for one step (pairs, walls, gravity excluded).

Pairs are evaluated once each (half list) and reduced to particles by scatter-add; walls are
evaluated per (particle, wall) candidate entry. Both go through `jaxdem.contact.evaluate` with
the law table `config.laws` (`jaxdem.contact.laws`), or through the compiled kernel for the
entries it implements (`jaxdem.pair_kernel`).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from .contact import capillary as _cap
from .contact.geometry import sphere_sphere
from .contact.mixing import mix_particle_particle, mix_particle_wall, sphere_inertia, sphere_mass
from .contact.model import evaluate
from . import pair_kernel as _kernel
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


def law_dtype(config):
    """dtype of the law arithmetic and of the per-contact history: float32 in the float32 and
    mixed modes, float64 in the float64 mode (`jaxdem.state.Config.dtype`)."""
    return jnp.float64 if config.dtype == "float64" else jnp.float32


def _bridge_fns(cap, R, V, pq):
    """(force of a bridge of radius R [m] and volume V [m^3] at a contact's gap, the bridge-intact
    test for an on-contact entry or None) of the capillary entry `cap`."""
    def force(g):
        return cap.force(-g.overlap, R, V, pq.surface_tension, pq.contact_angle)

    def intact(g):
        return -g.overlap <= _cap.rupture_distance(V, pq.contact_angle)

    return force, intact if cap.on_contact else None


def _cast(tree, dtype):
    return jax.tree_util.tree_map(lambda t: t.astype(dtype) if jnp.issubdtype(t.dtype, jnp.floating) else t, tree)


def _pair_laws(config, x, v, w, r, m, i, j, history, params):
    """The laws on every slot (i, j) of the pair list, summed per particle (pure JAX).

    Geometry is computed in the particle dtype, the laws in `law_dtype(config)`: in the mixed
    mode the overlap, far below float32's resolution of a coordinate for a resting contact,
    comes from float64 positions. Returns (force and torque per particle (N, 6), new history,
    largest overlap / smaller radius, touching pairs).
    """
    N = x.shape[0]
    P, Q = x.dtype, law_dtype(config)
    valid = i < N
    ii = jnp.where(valid, i, 0)
    jj = jnp.where(valid, j, 0)
    # One row gather per side instead of one per field: gathers dominate on CPU.
    packed = jnp.concatenate([x, v, w, r[:, None], m[:, None]], axis=1)
    a, b = packed[ii], packed[jj]
    r1, r2 = a[:, 9], b[:, 9]
    geom = sphere_sphere(a[:, 0:3], a[:, 3:6], a[:, 6:9], r1, b[:, 0:3], b[:, 3:6], b[:, 6:9], r2)
    overlap = geom.overlap
    pq = _cast(params, Q)
    r1q, r2q = r1.astype(Q), r2.astype(Q)
    laws = config.laws
    mix = mix_particle_particle(r1q, a[:, 10].astype(Q), r2q, b[:, 10].astype(Q), pq, laws)
    cap = laws.entry("capillary")
    capillary = intact = None
    if cap.force is not None:
        # Pair bridges, eqs. (11)-(13): R = 2 r1 r2 / (r1 + r2), V of both grains.
        capillary, intact = _bridge_fns(cap, _cap.capillary_radius(r1q, r2q), _cap.bridge_volume(r1q, r2q, pq.VOL), pq)

    res = evaluate(_cast(geom, Q), mix, history, pq.dt, laws=laws, capillary_fn=capillary, valid=valid,
                   capillary_intact_fn=intact)
    ft = jnp.concatenate([jnp.concatenate([res.force, res.torque1], 1), jnp.concatenate([-res.force, res.torque2], 1)])
    acc = jax.ops.segment_sum(ft.astype(P), jnp.concatenate([ii, jj]), N)
    contact = valid & (overlap > 0)
    ratio = jnp.max(jnp.where(contact, overlap / jnp.minimum(r1, r2), 0.0), initial=0.0)
    return acc, res.history, ratio, jnp.sum(contact)


def pair_reference(config, x, v, w, r, m, i, j, ht, hr, hs, params):
    """Pure-JAX reference of `jaxdem.pair_kernel.pair_forces` (same arguments and results):
    the pair pass without the bridge history (bridges acting by distance, as LS-DYNA)."""
    history = {"tangential": ht, "rolling": hr, "sliding": hs, "bridge": jnp.zeros_like(hs)}
    acc, h, ratio, count = _pair_laws(config, x, v, w, r, m, i, j, history, params)
    return acc, h["tangential"], h["rolling"], h["sliding"], jnp.stack([ratio, count.astype(x.dtype)])


def pair_pass(state, params, config, m):
    """Particle-particle forces and torques per particle (N, 6), new pair history, largest
    overlap / smaller radius [-] and the number of touching pairs, by the compiled CPU kernel
    where it implements the laws of `config` (`jaxdem.pair_kernel`), else by `pair_reference`.
    `params.dt` is the step [s]; m: particle masses [kg] (N,)."""
    x, v, w, r = state.position, state.velocity, state.angular_velocity, state.radius
    pl = state.pairs
    if config.laws.entry("capillary").on_contact:
        return _pair_laws(config, x, v, w, r, m, pl.i, pl.j, state.pair_history, params)
    h = state.pair_history
    args = (x, v, w, r, m, pl.i, pl.j, h["tangential"], h["rolling"], h["sliding"], params)
    reference = functools.partial(pair_reference, config)
    if _kernel.supported(config):
        acc, ht, hr, hs, stats = _kernel.pair_forces(*args, laws=config.laws, reference=reference)
    else:
        acc, ht, hr, hs, stats = reference(*args)
    hist = {**h, "tangential": ht, "rolling": hr, "sliding": hs}
    return acc, hist, stats[0], stats[1].astype(jnp.int32)


def _wall_laws(config, x, v, w, r, m, active, wall_p, wall_w, history, walls, params):
    """The laws on every (particle, wall) entry, summed per particle (pure JAX).

    Only the entries within reach at the last rebuild are evaluated. Geometry in the particle
    dtype, laws in `law_dtype(config)`. Returns (force and torque per particle (N, 6), new
    history, force of each entry on its particle (E, 3), force of the particles on each wall
    (W, 3), largest overlap / radius, barycentric weights of triangle entries (E, 3)).
    """
    N = x.shape[0]
    P_, Q = x.dtype, law_dtype(config)
    W = sum(walls.counts)
    packed = jnp.concatenate([x, v, w, r[:, None], m[:, None]], axis=1)
    wvalid = wall_p < N
    pp = jnp.where(wvalid, wall_p, 0)
    c = packed[pp]
    rw_p = c[:, 9]
    wg, wok, wts = wall_geometry_entries(c[:, 0:3], c[:, 3:6], c[:, 6:9], rw_p, walls, wall_w)
    wvalid = wvalid & wok & active[pp]
    w_overlap = wg.overlap
    P, C, T = walls.counts
    if T:
        wvalid = _one_triangle_contact(wvalid, w_overlap, pp, wall_w, P + C, walls.tri_surface)
    pq = _cast(params, Q)
    rw = rw_p.astype(Q)
    laws = config.laws
    wmix = mix_particle_wall(rw, c[:, 10].astype(Q), pq, laws)
    if T:
        # An FEM face is not rigid: its dashpots act on the reduced mass of the grain and the face
        # at the contact point, 1 / m_face = sum_k w_k^2 / m_k over the corners (eq. 8's m*). With
        # the grain's mass alone, a large grain's dashpot on a light node of a soft sleeve is
        # c dt / m_node ~ 9, far past the explicit limit of 2 (docs/physics.md §7).
        k = jnp.clip(wall_w - P - C, 0, T - 1)
        inv = jnp.sum(wts * wts * walls.tri_inverse_mass[k], axis=-1)
        inv = jnp.where(wall_w >= P + C, inv, 0.0).astype(Q)
        mg = wmix.meff
        wmix = dataclasses.replace(wmix, meff=jnp.where(inv > 0, mg / (1.0 + mg * inv), mg))
    cap = laws.entry("capillary")
    wcap = wintact = None
    if cap.force is not None and laws.entry("capillary_wall").bridges:
        # Sphere-plane bridges: R = 2 r, V of the grain alone (`contact.capillary.capillary_force_wall`).
        wcap, wintact = _bridge_fns(cap, _cap.wall_capillary_radius(rw), _cap.wall_bridge_volume(rw, pq.VOL), pq)

    wres = evaluate(_cast(wg, Q), wmix, history, pq.dt, laws=laws, valid=wvalid, capillary_fn=wcap,
                    capillary_intact_fn=wintact)
    wforce = wres.force.astype(P_)
    acc = jax.ops.segment_sum(jnp.concatenate([wforce, wres.torque1.astype(P_)], 1), pp, N, indices_are_sorted=True)
    entry_force = jnp.where(wvalid[:, None], wforce, 0.0)
    wall_force = -jax.ops.segment_sum(wforce, wall_w, W)
    wcontact = wvalid & (w_overlap > 0)
    ratio = jnp.max(jnp.where(wcontact, w_overlap / rw_p, 0.0), initial=0.0)
    weights = jnp.where((wall_w >= P + C)[:, None], wts, 0.0) if T else jnp.zeros((wall_p.shape[0], 3), P_)
    return acc, wres.history, entry_force, wall_force, ratio, weights


def wall_reference(config, acc, x, v, w, r, m, active, wall_p, wall_w, ht, hr, hs, walls, params):
    """Pure-JAX reference of `jaxdem.pair_kernel.wall_forces` (same arguments and results)."""
    history = {"tangential": ht, "rolling": hr, "sliding": hs, "bridge": jnp.zeros_like(hs)}
    wacc, h, entry_force, wall_force, ratio, _ = _wall_laws(config, x, v, w, r, m, active, wall_p, wall_w, history,
                                                            walls, params)
    return acc + wacc, h["tangential"], h["rolling"], h["sliding"], entry_force, wall_force, ratio[None]


def wall_pass(state, params, config, m, acc):
    """`acc` (N, 6) plus the particle-wall forces and torques per particle, new wall history, entry forces
    (E, 3), wall forces (W, 3), largest overlap / radius and triangle weights (E, 3): by the
    compiled kernel for planes and cylinders (`jaxdem.pair_kernel`), else by `_wall_laws`."""
    x, v, w, r = state.position, state.velocity, state.angular_velocity, state.radius
    pl = state.pairs
    h = state.wall_history
    if _kernel.supported_walls(config, state.walls):
        args = (acc, x, v, w, r, m, state.active, pl.wall_p, pl.wall_w, h["tangential"], h["rolling"], h["sliding"],
                state.walls, params)
        acc, ht, hr, hs, entry_force, wall_force, stats = _kernel.wall_forces(
            *args, laws=config.laws, reference=functools.partial(wall_reference, config))
        hist = {**h, "tangential": ht, "rolling": hr, "sliding": hs}
        return acc, hist, entry_force, wall_force, stats[0], jnp.zeros_like(entry_force)
    wacc, hist, entry_force, wall_force, ratio, weights = _wall_laws(config, x, v, w, r, m, state.active, pl.wall_p,
                                                                     pl.wall_w, h, state.walls, params)
    return acc + wacc, hist, entry_force, wall_force, ratio, weights


def compute_forces(state, params, config, dt) -> ForceResult:
    """Contact forces and torques for `state` (traceable; `config` static)."""
    x = state.position
    m = sphere_mass(state.radius, params.density)
    params = dataclasses.replace(params, dt=jnp.asarray(dt, params.dt.dtype))
    acc, pair_history, ratio, n_contacts = pair_pass(state, params, config, m)
    W = sum(state.walls.counts)
    E = state.pairs.wall_p.shape[0]
    wall_history = state.wall_history
    wall_force = jnp.zeros((W, 3), x.dtype)
    entry_force = jnp.zeros((E, 3), x.dtype)
    entry_weights = jnp.zeros((E, 3), x.dtype)
    if W:
        acc, wall_history, entry_force, wall_force, wratio, entry_weights = wall_pass(state, params, config, m, acc)
        ratio = jnp.maximum(ratio, wratio)
    return ForceResult(force=acc[:, 0:3], torque=acc[:, 3:6], pair_history=pair_history, wall_history=wall_history,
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
