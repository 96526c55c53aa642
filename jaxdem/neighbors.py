"""Neighbour search: a thin adapter over jax_md.space / jax_md.partition, plus a per-pair list.

jax-md builds candidate pairs (half list, one global cutoff 2 r_max + range + skin) with its cell
list; this module keeps them only where |x_i - x_j| < r_i + r_j + range + skin, sorted by the key
(i, j), in a fixed-capacity `PairList`. Sorting makes the per-contact history remap on a rebuild a
binary search. jax-md is imported only here, so its API changes stay local.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["PairList", "NeighborSpec", "TriangleGrid", "allocate", "maybe_rebuild", "rebuild", "rebuild_pairs",
           "rebuild_walls", "needs_wall_rebuild", "remap_history", "remap_wall_history",
           "remap_by_key", "pair_key", "wall_key", "brute_force_pairs"]


@dataclasses.dataclass(frozen=True)
class NeighborSpec:
    """Static description of the neighbour search (hashable).

    Attributes:
      box_lo, box_hi: Domain corners [m]; grains outside are reported lost.
      r_max: Largest particle radius [m].
      interaction_range: Largest surface gap at which a law still acts [m] (capillary rupture).
      skin: Verlet skin [m]; the list is rebuilt when a grain moved more than skin/2.
      wall_skin: Verlet skin of the (particle, wall) entries [m] (0: `skin`); the list is also
        rebuilt when a wall moved more than wall_skin/2. A wider wall skin (>= skin) keeps a
        ringing FEM surface (a soft sleeve's faces oscillating by tens of micrometres) from
        forcing a rebuild every few steps, for more wall entries per grain.
      pair_capacity: Capacity of the per-pair list (static).
      candidate_capacity: Capacity of jax-md's candidate list, or 0 for jax-md's own choice.
      wall_capacity: Capacity of the (particle, wall) candidate list (static).
      cell_extra_capacity: Extra per-cell slots of jax-md's cell list (grown on overflow).
      tri_grids: Uniform grids of the triangle search (`TriangleGrid`, one per class of
        triangle size), used above `DENSE_TRIANGLES` triangles; () = the dense search.
      tri_row_capacity: Most triangle candidates one grain keeps (bounding-sphere test) before
        the exact distance test.
      range_scales_with_volume: The range is a capillary rupture distance computed for two r_max
        grains; a pair (r_i, r_j) then reaches only range * ((r_i^3 + r_j^3) / (2 r_max^3))^(1/3)
        (d_crit ~ V^(1/3), V ~ r_i^3 + r_j^3, eqs. 13 and Lian et al. 1993), which keeps wet
        pair lists of polydisperse sand much shorter.
    """

    box_lo: tuple
    box_hi: tuple
    r_max: float
    interaction_range: float
    skin: float
    pair_capacity: int
    candidate_capacity: int = 0
    wall_capacity: int = 0
    cell_extra_capacity: int = 0
    range_scales_with_volume: bool = False
    tri_grids: tuple = ()
    tri_row_capacity: int = 0
    wall_skin: float = 0.0

    @property
    def cutoff(self) -> float:
        return 2.0 * self.r_max + self.interaction_range

    @property
    def wall_reach(self) -> float:
        """Largest surface gap [m] of a (particle, wall) entry: interaction range + wall skin."""
        return self.interaction_range + (self.wall_skin or self.skin)


@dataclasses.dataclass(frozen=True)
class TriangleGrid:
    """One uniform grid of the triangle search (hashable): the triangles whose circumradius is at
    most `max_radius` [m] and above the previous grid's, binned by centroid in cells `cell_size`
    [m] wide, `dims` cells per axis, at most `capacity` triangles per cell. Classes of triangle
    size keep a few large faces (a bar's end or side) from widening the cells of many small ones
    (a sleeve's inside) and filling them."""

    max_radius: float
    cell_size: float
    dims: tuple
    capacity: int


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PairList:
    """Half list of candidate contacts (i < j), sorted by (i, j), padded with i = j = N.

    Attributes:
      i, j: Particle indices, (capacity,) int32.
      count: Number of valid pairs (may exceed capacity: then `overflow` is set).
      reference_position: Positions at the last build [m], (N, 3).
      overflow: True if the pair list or jax-md's candidate/cell buffers overflowed.
      rebuilds: Number of rebuilds of the pairs since allocation.
      wall_rebuilds: Number of rebuilds of the wall entries since allocation (equal to `rebuilds`
        unless a wider wall skin gives them their own schedule).
      candidates: jax-md NeighborList (OrderedSparse) used to rebuild.
      wall_p, wall_w: (particle, global wall index) candidates, sorted, padded with (N, 0),
        (wall_capacity,) int32: walls are contacted only by grains within reach at the build.
      wall_count: Number of valid wall entries.
      wall_reference: `Walls` at the last build (a moving wall triggers a rebuild too).
      wall_reference_position: Positions at the last build of the wall entries [m], (N, 3)
        (with a wall skin wider than the grains' skin the wall entries are rebuilt on their own).
    """

    i: jax.Array
    j: jax.Array
    count: jax.Array
    reference_position: jax.Array
    overflow: jax.Array
    rebuilds: jax.Array
    wall_rebuilds: jax.Array
    candidates: Any
    wall_p: jax.Array
    wall_w: jax.Array
    wall_count: jax.Array
    wall_reference: Any
    wall_reference_position: jax.Array


def _fns_key(spec: NeighborSpec) -> NeighborSpec:
    # jax-md's functions depend only on the box and cutoffs, not on our capacities.
    return dataclasses.replace(spec, pair_capacity=0, candidate_capacity=0, wall_capacity=0, cell_extra_capacity=0,
                               range_scales_with_volume=False, tri_grids=(), tri_row_capacity=0, wall_skin=0.0)


@functools.lru_cache(maxsize=32)
def _neighbor_fns(spec: NeighborSpec):
    from jax_md import partition, space

    box = np.asarray(spec.box_hi, float) - np.asarray(spec.box_lo, float)
    displacement, _ = space.free()
    return partition.neighbor_list(
        displacement, jnp.asarray(box), spec.cutoff, dr_threshold=spec.skin,
        capacity_multiplier=1.25, format=partition.OrderedSparse,
    )


def _jaxmd_cutoff_and_box(spec: NeighborSpec, x64: bool):
    # As jax-md holds them: the box in float32, the cutoff (r_cutoff + dr_threshold) summed in
    # the default float precision.
    dt = np.float64 if x64 else np.float32
    box = (np.asarray(spec.box_hi, float) - np.asarray(spec.box_lo, float)).astype(np.float32)
    return np.asarray(dt(spec.cutoff) + dt(spec.skin)), box


@functools.lru_cache(maxsize=64)
def _cell_fns(spec: NeighborSpec, x64: bool):
    """(jax-md's cell-list functions for this box and cutoff, the cells per side and cell size [m]
    of the grid its allocate counts occupancy on, jax-md's cutoff [m]); the first three are None
    when the box is too small for a cell list (jax-md then tests all pairs)."""
    from jax_md import partition

    cutoff, box = _jaxmd_cutoff_and_box(spec, x64)
    if not np.all(cutoff < box / 3.0):
        return None, None, None, float(cutoff)
    # jax-md's allocate counts the occupancy on the grid of its own enlarged cell size, which
    # float32 rounding can make one cell coarser than the grid it then fills.
    _, size, _, _ = partition._cell_dimensions(3, box.reshape(1, -1), cutoff)
    _, size2, cps2, _ = partition._cell_dimensions(3, box.reshape(1, -1), size)
    return (partition.cell_list(box, cutoff, 1.25), np.asarray(cps2).reshape(-1), np.asarray(size2).reshape(-1),
            float(cutoff))


def _allocate_candidates(shifted, spec: NeighborSpec, extra: int):
    """The jax-md candidate list of `fns.allocate(shifted, extra_capacity=extra)`, built by one
    jitted update of a list sized on the host.

    jax-md's own allocation runs ~100 jnp operations eagerly, each compiled on its own for every
    new shape (seconds per allocation on CPU, most of a small test). Here the cell capacity is
    counted in numpy as jax-md counts it (largest cell occupancy x 1.25 + extra, on the same
    grid), one jitted update fills a list wide enough for every candidate, and its capacity is
    then cut to jax-md's occupancy x 1.25 + N extra. The result equals jax-md's allocate
    (test_candidate_allocation_equals_jax_md_allocate); a cell overflow shows as its overflow
    bit, as after jax-md's allocate, and the caller grows `extra`.
    """
    from jax_md import partition

    key = _fns_key(spec)
    fns = _neighbor_fns(key)
    cell_fns, cps, size, cutoff = _cell_fns(key, bool(jax.config.jax_enable_x64))
    N = shifted.shape[0]
    update = fns.update
    if cell_fns is None:
        C, width, update = None, max(1, N * (N - 1) // 2), _all_pairs_fn(cutoff)
    else:
        x = np.asarray(shifted)
        dt = np.dtype(jnp.promote_types(x.dtype, size.dtype))  # as jnp divides them
        ids = (x.astype(dt) / size.astype(dt)).astype(np.int32) % cps
        C = int(int(np.bincount(np.ravel_multi_index(ids.T, cps)).max()) * 1.25) + extra
        width = N * 27 * C
    template = partition.NeighborList(
        jnp.full((2, width), N, jnp.int32), jnp.full_like(shifted, jnp.inf),
        partition.PartitionError(jnp.zeros((), jnp.uint8)), C, width, partition.OrderedSparse,
        cutoff, cell_fns, update)
    nl = _update_candidates(template, shifted)
    idx = np.asarray(nl.idx)
    occupancy = int(np.sum(idx[0] < N))
    M = max(0, min(int(occupancy * 1.25 + N * extra), width, N * (N - 1) // 2))
    return nl.set(idx=jnp.asarray(idx[:, :M]), max_occupancy=M)


@functools.lru_cache(maxsize=64)
def _all_pairs_fn(cutoff: float):
    """The candidate update for a box too small for a cell list: every pair (i < j) closer than
    `cutoff` [m], as jax-md's all-pairs branch finds them, with int32 indices throughout (jax-md's
    own branch scatters int64 indices into an int32 buffer under 64-bit JAX, which JAX deprecates).
    Cached per cutoff so that the function, a static field of the list, keeps one identity."""
    from jax_md import partition

    def update(position, neighbors, **kwargs):
        N = position.shape[0]
        M = neighbors.idx.shape[1]
        i, j = (jnp.asarray(a, jnp.int32) for a in np.triu_indices(N, 1))
        d = position[i] - position[j]
        within = jnp.sum(d * d, axis=-1) < jnp.asarray(cutoff, position.dtype) ** 2
        rank = jnp.cumsum(within.astype(jnp.int32)) - 1
        slot = jnp.where(within, rank, M)  # beyond the buffer: dropped
        idx = jnp.full((2, M), N, jnp.int32)
        idx = idx.at[0, slot].set(i, mode="drop").at[1, slot].set(j, mode="drop")
        count = rank[-1] + 1 if i.shape[0] else jnp.zeros((), jnp.int32)
        error = neighbors.error.update(partition.PEC.NEIGHBOR_LIST_OVERFLOW, count > M)
        return neighbors.set(idx=idx, reference_position=position, error=error)

    return update


@jax.jit
def _update_candidates(template, shifted):
    # The template's reference positions are inf: the update always rebuilds.
    return template.update(shifted)


# The host-side helpers below are jitted as a whole: run eagerly, each of their jnp operations
# is compiled on its own (tens of ms each on CPU, ~100 per allocation), and an allocation or a
# capacity regrowth then cost seconds of compilation. Inside a traced step they inline as before.
@functools.partial(jax.jit, static_argnames=("spec",))
def _shifted(position, active, spec: NeighborSpec):
    lo = jnp.asarray(spec.box_lo, position.dtype)
    hi = jnp.asarray(spec.box_hi, position.dtype)
    # jax-md's cell list needs every position inside [0, box); lost grains are parked in it.
    eps = 1e-6 * (hi - lo)
    return jnp.clip(position - lo, eps, hi - lo - eps)


def _compact(candidates, position, radius, active, spec: NeighborSpec, capacity: int):
    return _compact_idx(candidates.idx, position, radius, active, spec, capacity)


@functools.partial(jax.jit, static_argnames=("spec", "capacity"))
def _compact_idx(idx, position, radius, active, spec: NeighborSpec, capacity: int):
    N = position.shape[0]
    ci, cj = idx[0], idx[1]
    valid = ci < N
    ii = jnp.where(valid, ci, 0)
    jj = jnp.where(valid, cj, 0)
    d = position[ii] - position[jj]
    rng = spec.interaction_range
    if spec.range_scales_with_volume:
        rng = rng * jnp.cbrt((radius[ii] ** 3 + radius[jj] ** 3) / (2.0 * spec.r_max**3))
    reach = radius[ii] + radius[jj] + rng + spec.skin
    valid = valid & (jnp.sum(d * d, axis=-1) < reach * reach) & active[ii] & active[jj]
    lo = jnp.minimum(ii, jj)
    hi = jnp.maximum(ii, jj)
    key = pair_key(lo, hi, N)
    big = jnp.iinfo(key.dtype).max
    key = jnp.where(valid, key, big)
    count = jnp.sum(valid)
    order = jnp.argsort(key)[:capacity] if key.shape[0] >= capacity else jnp.argsort(key)
    sel_valid = valid[order]
    out_i = jnp.where(sel_valid, lo[order], N).astype(jnp.int32)
    out_j = jnp.where(sel_valid, hi[order], N).astype(jnp.int32)
    pad = capacity - out_i.shape[0]
    if pad > 0:
        out_i = jnp.concatenate([out_i, jnp.full((pad,), N, jnp.int32)])
        out_j = jnp.concatenate([out_j, jnp.full((pad,), N, jnp.int32)])
    return out_i, out_j, count


#: Above this many triangles the wall search bins them on a grid instead of testing every
#: (particle, triangle) combination (an FEM sleeve has tens of thousands of faces).
DENSE_TRIANGLES = 256


@functools.partial(jax.jit, static_argnames=("spec",))
def _wall_rows(position, radius, active, walls, spec: NeighborSpec):
    """Per-particle rows of global wall indices within reach (W = none), (N, M), and a grid overflow flag."""
    from .walls import wall_geometry

    P, C, T = walls.counts
    W = P + C + T
    reach = spec.wall_reach
    zeros = jnp.zeros_like(position)
    rows = []
    overflow = jnp.asarray(False)
    dense_T = T if T <= DENSE_TRIANGLES else 0
    if P + C + dense_T:
        sub = walls if dense_T == T else dataclasses.replace(walls, tri_vertices=walls.tri_vertices[:0],
                                                             tri_velocity=walls.tri_velocity[:0],
                                                             tri_inverse_mass=walls.tri_inverse_mass[:0],
                                                             tri_surface=walls.tri_surface[:0])
        geom, valid, _ = wall_geometry(position, zeros, zeros, radius, sub)
        near = valid & (geom.overlap > -reach) & active[:, None]
        rows.append(jnp.where(near, jnp.arange(near.shape[1], dtype=jnp.int32)[None], W))
    if T > dense_T:
        tri_rows, overflow = _triangle_rows_grid(position, radius, active, walls, spec)
        rows.append(jnp.where(tri_rows < T, tri_rows + P + C, W))
    return jnp.sort(jnp.concatenate(rows, axis=1).astype(jnp.int32), axis=1), overflow


#: Triangles join one size class while their circumradius is at most this factor times the
#: class's smallest.
TRIANGLE_CLASS_FACTOR = 2.0


def _grid_for(cen, rad, spec: NeighborSpec, margin: float):
    """(cell size [m], cells per axis, per-cell capacity) of a grid for triangles with centroids
    `cen` and circumradii `rad` [m]: a cell at least (particle reach + largest circumradius) wide,
    so a grain finds every triangle it can touch among the 27 cells around it."""
    h = margin * (spec.r_max + spec.wall_reach + float(rad.max()))
    lo, hi = np.asarray(spec.box_lo), np.asarray(spec.box_hi)
    dims = tuple(int(max(1, np.ceil((b - a) / h))) for a, b in zip(lo, hi))
    c = np.clip(np.floor((cen - lo) / h).astype(int), 0, np.asarray(dims) - 1)
    flat = (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]
    per_cell = int(np.bincount(flat).max()) if len(flat) else 1
    return float(h), dims, int(np.ceil(per_cell * 1.5)) + 4


def triangle_grid(walls, spec: NeighborSpec, margin: float = 1.25) -> tuple:
    """Host-side grids of the triangle search (`TriangleGrid`s, for `NeighborSpec.tri_grids`): the
    triangles sorted by circumradius fall into classes no wider than `TRIANGLE_CLASS_FACTOR`, one
    grid each; class bounds lie halfway (geometrically) between neighbouring classes. Capacities
    of `spec.tri_grids` of the same classes are kept if larger."""
    tri = np.asarray(walls.tri_vertices, float)
    cen = tri.mean(axis=1)
    rad = np.linalg.norm(tri - cen[:, None], axis=-1).max(axis=1)
    order = np.argsort(rad)
    classes, start = [], 0
    for k in range(1, len(order) + 1):
        if k == len(order) or rad[order[k]] > TRIANGLE_CLASS_FACTOR * rad[order[start]]:
            classes.append(order[start:k])
            start = k
    grids = []
    for c, idx in enumerate(classes):
        top = math.inf if c == len(classes) - 1 else math.sqrt(rad[idx].max() * rad[classes[c + 1]].min())
        h, dims, K = _grid_for(cen[idx], rad[idx], spec, margin)
        old = spec.tri_grids[c].capacity if len(spec.tri_grids) == len(classes) else 0
        grids.append(TriangleGrid(max_radius=top, cell_size=h, dims=dims, capacity=max(K, old)))
    return tuple(grids)


def _grid_slots(position, lo, cen, member, h, dims, K):
    """(N, 27 K) triangle indices (T = none) in the 27 cells around each grain, of the triangles
    `member` (T,) binned by centroid on the grid (h, dims), and the per-cell overflow flag."""
    T = cen.shape[0]
    dims_a = jnp.asarray(dims, jnp.int32)
    cell = lambda x: jnp.floor((x - lo) / h).astype(jnp.int32)
    n_cells = dims[0] * dims[1] * dims[2]
    ct = jnp.clip(cell(cen), 0, dims_a - 1)
    flat = jnp.where(member, (ct[:, 0] * dims[1] + ct[:, 1]) * dims[2] + ct[:, 2], n_cells)  # others sort last
    order = jnp.argsort(flat)
    sflat = flat[order]
    first = jnp.searchsorted(sflat, jnp.arange(n_cells, dtype=flat.dtype), side="left")
    last = jnp.searchsorted(sflat, jnp.arange(n_cells, dtype=flat.dtype), side="right")
    count = last - first
    overflow = jnp.max(count) > K
    slot = first[:, None] + jnp.arange(K)[None]
    table = jnp.where(jnp.arange(K)[None] < count[:, None], order[jnp.clip(slot, 0, T - 1)], T)
    off = jnp.asarray([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)], jnp.int32)
    pc = cell(position)[:, None, :] + off[None]
    inside = jnp.all((pc >= 0) & (pc < dims_a), axis=-1)
    pflat = (pc[..., 0] * dims[1] + pc[..., 1]) * dims[2] + pc[..., 2]
    cand = jnp.where(inside[..., None], table[jnp.clip(pflat, 0, n_cells - 1)], T)
    return cand.reshape(position.shape[0], -1), overflow


def _triangle_candidates(position, radius, active, walls, spec: NeighborSpec):
    """(N, 27 sum K) triangle candidates from the grids of `spec.tri_grids` that pass a
    bounding-sphere test, their mask, and the per-cell overflow flag."""
    tri = walls.tri_vertices
    lo = jnp.asarray(spec.box_lo, position.dtype)
    cen = jnp.mean(tri, axis=1)
    rad = jnp.max(jnp.linalg.norm(tri - cen[:, None], axis=-1), axis=-1)
    T = tri.shape[0]
    slots, overflow, below = [], jnp.asarray(False), -jnp.inf
    for g in spec.tri_grids:
        member = (rad > below) & (rad <= g.max_radius)
        c, o = _grid_slots(position, lo, cen, member, g.cell_size, g.dims, g.capacity)
        slots.append(c)
        overflow = overflow | o
        below = g.max_radius
    cand = jnp.concatenate(slots, axis=1)
    ok = cand < T
    k = jnp.where(ok, cand, 0)
    gap = jnp.linalg.norm(position[:, None] - cen[k], axis=-1) - rad[k] - radius[:, None]
    ok = ok & (gap < spec.wall_reach) & active[:, None]
    return cand, ok, overflow


def _triangle_rows_grid(position, radius, active, walls, spec: NeighborSpec):
    """(N, M) triangle candidates of each grain from a uniform grid of triangle centroids.

    A cheap bounding-sphere test runs on all 27 K slots; the exact distance only on the first M
    survivors of each row (exact tests on every slot need (N, 27 K, 3) temporaries: GBs for an FEM
    sleeve around 17,000 grains).
    """
    from .walls import triangle_closest

    T = walls.tri_vertices.shape[0]
    cand, ok, overflow = _triangle_candidates(position, radius, active, walls, spec)
    M = spec.tri_row_capacity
    overflow = overflow | jnp.any(jnp.sum(ok, axis=1) > M)
    cand = jnp.sort(jnp.where(ok, cand, T), axis=1)[:, :M]
    ok = cand < T
    k = jnp.where(ok, cand, 0)
    # Exact distance, as the dense search uses: the bounding-sphere test alone keeps ~10x more.
    _, _, dist, _ = triangle_closest(position[:, None, :], walls.tri_vertices[k])
    ok = ok & (dist - radius[:, None] < spec.wall_reach)
    return jnp.where(ok, cand, T), overflow


def _tri_row_count(position, radius, active, walls, spec: NeighborSpec) -> int:
    """Host: the most bounding-sphere triangle candidates of one grain (sizes `tri_row_capacity`)."""
    return int(_tri_row_max(position, radius, active, walls, spec))


@functools.partial(jax.jit, static_argnames=("spec",))
def _tri_row_max(position, radius, active, walls, spec: NeighborSpec):
    _, ok, _ = _triangle_candidates(position, radius, active, walls, spec)
    return jnp.max(jnp.sum(ok, axis=1))


@functools.partial(jax.jit, static_argnames=("spec",))
def _wall_row_count(position, radius, active, walls, spec: NeighborSpec):
    return jnp.sum(_wall_rows(position, radius, active, walls, spec)[0] < sum(walls.counts))


@functools.partial(jax.jit, static_argnames=("spec", "capacity"))
def _compact_walls(position, radius, active, walls, spec: NeighborSpec, capacity: int):
    """Sorted (particle, wall) candidates within reach, padded with (N, 0); also the count and a grid overflow."""
    N = position.shape[0]
    W = sum(walls.counts)
    if W == 0:
        z = jnp.zeros((capacity,), jnp.int32)
        return z + N, z, jnp.zeros((), jnp.int32), jnp.asarray(False)
    rows, grid_overflow = _wall_rows(position, radius, active, walls, spec)
    mask = (rows < W).reshape(-1)
    p = jnp.broadcast_to(jnp.arange(N, dtype=jnp.int32)[:, None], rows.shape).reshape(-1)
    w = rows.reshape(-1)
    # Rows are sorted and particles in order, so the cumulative count keeps (particle, wall) order.
    pos = jnp.where(mask, jnp.cumsum(mask) - 1, capacity)
    out_p = jnp.full((capacity,), N, jnp.int32).at[pos].set(p, mode="drop")
    out_w = jnp.zeros((capacity,), jnp.int32).at[pos].set(w, mode="drop")
    return out_p, out_w, jnp.sum(mask).astype(jnp.int32), grid_overflow


def wall_key(p, w, W):
    """Unique sortable key of the particle-wall entry (p, w): p * max(W, 1) + w."""
    dt = jnp.int64 if jax.config.jax_enable_x64 else jnp.int32
    return p.astype(dt) * max(W, 1) + w.astype(dt)


def pair_key(i, j, N):
    """Unique sortable key of the pair (i, j): i * (N + 1) + j (padding N sorts last)."""
    if jax.config.jax_enable_x64:
        return i.astype(jnp.int64) * (N + 1) + j.astype(jnp.int64)
    if (N + 1) * (N + 1) >= 2**31:
        raise ValueError(
            f"Particle count {N} too large for 32-bit pair keys (max 46339); enable float64 mode "
            "(jax_enable_x64) for larger systems")
    return i.astype(jnp.int32) * (N + 1) + j.astype(jnp.int32)


def allocate(position, radius, active, spec: NeighborSpec, walls=None, capacity_factor: float = 1.2,
             min_pairs_per_particle: float = 4.0) -> tuple[PairList, NeighborSpec]:
    """Build a pair list on the host (outside jit), sizing its capacity from the current state.

    The capacity is at least `min_pairs_per_particle` N (a dense random packing with the default
    skin has about 4 list entries per grain), so a loose specimen that compacts does not force
    a series of regrowths (each one recompiles). Returns the list and the spec with the chosen
    capacities filled in.
    """
    position = jnp.asarray(position)
    shifted = _shifted(position, active, spec)
    extra = int(spec.cell_extra_capacity)
    cand = _allocate_candidates(shifted, spec, extra)
    # jax-md sizes its cell buffers from the current occupancy (x 1.25, rounded down), which can
    # leave no room at all (2 grains in one cell); grow until the build is complete.
    tries = 0
    while bool(cand.did_buffer_overflow):
        tries += 1
        if tries > 8:
            raise RuntimeError("jax-md cell list keeps overflowing; check the domain (box_lo/box_hi)")
        extra = max(2, 2 * extra)
        cand = _allocate_candidates(shifted, spec, extra)
    if spec.candidate_capacity and spec.candidate_capacity > cand.idx.shape[1]:
        grow = int(math.ceil((spec.candidate_capacity - cand.idx.shape[1]) / max(1, position.shape[0])))
        extra = max(extra, grow)
        cand = _allocate_candidates(shifted, spec, extra)
    count = int(_compact(cand, position, radius, active, spec, max(1, cand.idx.shape[1]))[2])
    n = position.shape[0]
    cap = max(int(spec.pair_capacity), int(count * capacity_factor) + 64,
              min(int(min_pairs_per_particle * n), n * (n - 1) // 2 + 1))
    if walls is None:
        from .walls import make_walls
        from .walls import cast_walls
        walls = cast_walls(make_walls(), position.dtype)
    W = sum(walls.counts)
    if walls.counts[2] > DENSE_TRIANGLES:
        spec = dataclasses.replace(spec, tri_grids=triangle_grid(walls, spec))
        M = int(_tri_row_count(position, radius, active, walls, spec) * 1.5) + 16
        spec = dataclasses.replace(spec, tri_row_capacity=max(M, spec.tri_row_capacity))
    wcount = int(_wall_row_count(position, radius, active, walls, spec)) if W else 0
    # Grains arriving at a wall (a settling column) fill it; leave room for a full layer.
    wcap = max(int(spec.wall_capacity), int(wcount * capacity_factor) + 64,
               min(n * (W - walls.counts[2]) + 4 * n, int(0.25 * n * W) + 64)) if W else 1
    spec = dataclasses.replace(spec, pair_capacity=cap, candidate_capacity=int(cand.idx.shape[1]), wall_capacity=wcap,
                               cell_extra_capacity=extra)
    i, j, count = _compact(cand, position, radius, active, spec, cap)
    wp, ww, wc, gover = _compact_walls(position, radius, active, walls, spec, wcap)
    overflow = jnp.asarray(bool(cand.did_buffer_overflow) or int(count) > cap or int(wc) > wcap or bool(gover))
    pl = PairList(i=i, j=j, count=count.astype(jnp.int32), reference_position=position, overflow=overflow,
                  rebuilds=jnp.zeros((), jnp.int32), wall_rebuilds=jnp.zeros((), jnp.int32), candidates=cand,
                  wall_p=wp, wall_w=ww, wall_count=wc, wall_reference=walls, wall_reference_position=position)
    return pl, spec


def rebuild(pairs: PairList, position, radius, active, walls, spec: NeighborSpec) -> PairList:
    """Rebuild the pair and wall entries now (traceable)."""
    return rebuild_walls(rebuild_pairs(pairs, position, radius, active, spec), position, radius, active, walls, spec)


def rebuild_pairs(pairs: PairList, position, radius, active, spec: NeighborSpec) -> PairList:
    """Rebuild the grain pairs now, the wall entries kept (traceable)."""
    shifted = _shifted(position, active, spec)
    forced = pairs.candidates.set(reference_position=jnp.full_like(shifted, jnp.inf))
    cand = forced.update(shifted)
    i, j, count = _compact(cand, position, radius, active, spec, spec.pair_capacity)
    overflow = pairs.overflow | jnp.asarray(cand.did_buffer_overflow, bool) | (count > spec.pair_capacity)
    return dataclasses.replace(pairs, i=i, j=j, count=count.astype(jnp.int32), reference_position=position,
                               overflow=overflow, rebuilds=pairs.rebuilds + 1, candidates=cand)


def rebuild_walls(pairs: PairList, position, radius, active, walls, spec: NeighborSpec) -> PairList:
    """Rebuild the (particle, wall) entries now, the pairs kept (traceable)."""
    wp, ww, wc, gover = _compact_walls(position, radius, active, walls, spec, spec.wall_capacity)
    overflow = pairs.overflow | (wc > spec.wall_capacity) | gover
    return dataclasses.replace(pairs, wall_p=wp, wall_w=ww, wall_count=wc, wall_reference=walls,
                               wall_reference_position=position, overflow=overflow,
                               wall_rebuilds=pairs.wall_rebuilds + 1)


@jax.jit
def remap_by_key(old_key, new_key, new_valid, history):
    """Carry history rows from sorted `old_key` to `new_key` (matching keys keep values, others 0)."""
    pos = jnp.clip(jnp.searchsorted(old_key, new_key), 0, old_key.shape[0] - 1)
    found = (old_key[pos] == new_key) & new_valid

    def take(h):
        g = h[pos]
        return jnp.where(found.reshape(found.shape + (1,) * (g.ndim - 1)), g, 0)

    return jax.tree_util.tree_map(take, history)


def remap_history(old: PairList, new: PairList, history: dict, n_particles: int) -> dict:
    """Carry per-pair history from `old` to `new`: same (i, j) keeps its values, new pairs get 0.

    `old` and `new` need only their `i` and `j` index arrays."""
    return _remap_pairs(old.i, old.j, new.i, new.j, history, n_particles)


@functools.partial(jax.jit, static_argnames=("N",))
def _remap_pairs(oi, oj, ni, nj, history, N: int):
    return remap_by_key(pair_key(oi, oj, N), pair_key(ni, nj, N), ni < N, history)


def remap_wall_history(old: PairList, new: PairList, history: dict, n_particles: int, n_walls: int) -> dict:
    """Carry per-(particle, wall) history from `old` to `new` by key (`wall_p`, `wall_w` used)."""
    return _remap_walls(old.wall_p, old.wall_w, new.wall_p, new.wall_w, history, n_particles, n_walls)


@functools.partial(jax.jit, static_argnames=("N", "W"))
def _remap_walls(op, ow, np_, nw, history, N: int, W: int):
    return remap_by_key(wall_key(op, ow, W), wall_key(np_, nw, W), np_ < N, history)


def _max_displacement2(position, reference):
    d = position - reference
    return jnp.max(jnp.sum(d * d, axis=-1))


def needs_rebuild(pairs: PairList, position, spec: NeighborSpec, walls=None):
    """True when some grain moved more than skin/2, or some wall more than wall_skin/2, since the
    last build. A (particle, wall) entry left out was wall_skin or more away: the grain (skin/2 <=
    wall_skin/2) and the wall (wall_skin/2) together close at most that gap."""
    need = _max_displacement2(position, pairs.reference_position) > (0.5 * spec.skin) ** 2
    if walls is not None:
        from .walls import wall_displacement2
        need = need | (wall_displacement2(walls, pairs.wall_reference) > (0.5 * (spec.wall_skin or spec.skin)) ** 2)
    return need


def needs_wall_rebuild(pairs: PairList, position, spec: NeighborSpec, walls):
    """True when the wall entries may miss a contact: the largest grain displacement since their
    build plus the largest wall displacement exceeds the wall skin (an entry left out was at
    least that far from contact)."""
    from .walls import wall_displacement2

    g = jnp.sqrt(_max_displacement2(position, pairs.wall_reference_position))
    w = jnp.sqrt(wall_displacement2(walls, pairs.wall_reference))
    return g + w > spec.wall_skin


def grown(spec: NeighborSpec, factor: float = 1.6) -> NeighborSpec:
    """`spec` with every capacity enlarged by `factor` (after an overflow)."""
    return dataclasses.replace(spec, pair_capacity=int(spec.pair_capacity * factor) + 64,
                               candidate_capacity=int(spec.candidate_capacity * factor) + 64,
                               wall_capacity=int(spec.wall_capacity * factor) + 64,
                               cell_extra_capacity=max(2, 2 * spec.cell_extra_capacity),
                               tri_grids=tuple(dataclasses.replace(g, capacity=int(g.capacity * factor) + 4)
                                               for g in spec.tri_grids),
                               tri_row_capacity=int(spec.tri_row_capacity * factor) + 8 if spec.tri_grids else 0)


def maybe_rebuild(pairs: PairList, history: dict, wall_history: dict, position, radius, active, walls,
                  spec: NeighborSpec, force=None):
    """Rebuild when needed (or when `force` is True) and remap both histories; traceable.

    With a wall skin wider than the grains' skin the pairs and the wall entries are rebuilt on
    their own schedules (`needs_rebuild` without walls, `needs_wall_rebuild`): a grain rattling
    in the specimen then does not redo the triangle search, the dearer half of a rebuild next to
    an FEM surface. Returns (pairs, pair history, wall history).
    """
    N = position.shape[0]
    W = sum(walls.counts)
    if spec.wall_skin > spec.skin and W:
        need_p = needs_rebuild(pairs, position, spec)
        need_w = needs_wall_rebuild(pairs, position, spec, walls)
        if force is not None:
            need_p, need_w = need_p | force, need_w | force

        def do_pairs(args):
            p, h = args
            new = rebuild_pairs(p, position, radius, active, spec)
            return new, remap_history(p, new, h, N)

        def do_walls(args):
            p, wh = args
            new = rebuild_walls(p, position, radius, active, walls, spec)
            return new, remap_wall_history(p, new, wh, N, W)

        pairs, history = jax.lax.cond(need_p, do_pairs, lambda a: a, (pairs, history))
        pairs, wall_history = jax.lax.cond(need_w, do_walls, lambda a: a, (pairs, wall_history))
        return pairs, history, wall_history
    need = needs_rebuild(pairs, position, spec, walls)
    if force is not None:
        need = need | force

    def do(args):
        p, h, wh = args
        new = rebuild(p, position, radius, active, walls, spec)
        return new, remap_history(p, new, h, N), remap_wall_history(p, new, wh, N, W)

    return jax.lax.cond(need, do, lambda a: a, (pairs, history, wall_history))


def brute_force_pairs(position, radius, reach_extra: float) -> set:
    """All pairs (i < j) with |x_i - x_j| < r_i + r_j + reach_extra, by an O(N^2) numpy search."""
    x = np.asarray(position, float)
    r = np.asarray(radius, float)
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    m = d < (r[:, None] + r[None] + reach_extra)
    ii, jj = np.nonzero(np.triu(m, k=1))
    return set(zip(ii.tolist(), jj.tolist()))
