"""A new state from an old one, per-contact history carried by contact key.

Every change of a run's particle set or of its neighbour lists goes through here: keeping a
subset of the grains (levelling a column), padding a specimen with inactive ghost grains (one
compiled shape for an ensemble), re-using a prepared packing in a new set-up (the drop test's
plug on a bare plate), or reallocating the lists with a larger capacity. A contact keeps its
history (tangential and rolling springs, bridge flags) when both its particles (or its particle
and wall) exist in the new state; new contacts start from zero, as they do at a neighbour rebuild
(`jaxdem.neighbors.remap_history`). Host-side (numpy index maps, jitted gathers).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from . import neighbors as _nb

__all__ = ["carry_history", "subset_index", "pad_index", "reallocate"]


def subset_index(keep) -> np.ndarray:
    """Old particle index of each kept particle (`keep`: boolean mask over the old particles)."""
    return np.flatnonzero(np.asarray(keep, bool))


def pad_index(n_old: int, n_new: int) -> np.ndarray:
    """Old index of each particle of a state padded from `n_old` to `n_new` particles (-1: new)."""
    if n_new < n_old:
        raise ValueError(f"Padding field 'n_pad' = {n_new} is below the particle count {n_old}")
    return np.concatenate([np.arange(n_old), np.full(n_new - n_old, -1)])


def _old_to_new(old_index, n_old: int) -> np.ndarray:
    o2n = np.full(n_old + 1, -1, np.int64)  # the extra slot maps the padding index n_old
    idx = np.asarray(old_index, np.int64)
    valid = idx >= 0
    o2n[idx[valid]] = np.flatnonzero(valid)
    return o2n


def carry_history(old, new, old_index=None, *, walls: bool = True):
    """`new` with the contact history of `old` carried over by key.

    Args:
      old: A `State` (or any object with `n`, `pairs.i`, `pairs.j`, `pair_history` and, for
        walls, `pairs.wall_p`, `pairs.wall_w`, `wall_history`) of `n` particles.
      new: The `State` that receives the history (its own pair lists already built).
      old_index: Old particle index of each particle of `new`, shape (new.n,), -1 for a particle
        without a past; default: the same particles in the same order.
      walls: Carry the particle-wall history too (same walls in the same order in both states);
        False starts every wall contact from zero (the walls were replaced).

    History fields of `new` that `old` lacks keep `new`'s values (zeros of a fresh state).
    """
    n_old = old.n
    m = new.n
    o2n = _old_to_new(np.arange(m) if old_index is None else old_index, n_old)
    i, j = np.asarray(old.pairs.i), np.asarray(old.pairs.j)
    ni = np.where(i < n_old, o2n[np.minimum(i, n_old)], -1)
    nj = np.where(j < n_old, o2n[np.minimum(j, n_old)], -1)
    ok = (ni >= 0) & (nj >= 0)
    ni, nj = np.where(ok, ni, m), np.where(ok, nj, m)
    order = np.argsort(ni * (m + 1) + nj, kind="stable")
    shared = {k: v for k, v in old.pair_history.items() if k in new.pair_history}
    hist = _nb.remap_by_key(_nb.pair_key(jnp.asarray(ni[order], jnp.int32), jnp.asarray(nj[order], jnp.int32), m),
                            _nb.pair_key(new.pairs.i, new.pairs.j, m), new.pairs.i < m,
                            jax.tree_util.tree_map(lambda h: jnp.asarray(h)[order], shared))
    out = new.replace(pair_history={**new.pair_history,
                                    **{k: v.astype(new.pair_history[k].dtype) for k, v in hist.items()}})
    if not walls:
        return out
    w_count = max(1, sum(new.walls.counts))
    p = np.asarray(old.pairs.wall_p)
    npp = np.where(p < n_old, o2n[np.minimum(p, n_old)], -1)
    npp = np.where(npp >= 0, npp, m)
    ww = np.asarray(old.pairs.wall_w)
    order = np.argsort(npp * w_count + ww, kind="stable")
    shared = {k: v for k, v in old.wall_history.items() if k in new.wall_history}
    whist = _nb.remap_by_key(_nb.wall_key(jnp.asarray(npp[order], jnp.int32), jnp.asarray(ww[order], jnp.int32),
                                          w_count),
                             _nb.wall_key(new.pairs.wall_p, new.pairs.wall_w, w_count), new.pairs.wall_p < m,
                             jax.tree_util.tree_map(lambda h: jnp.asarray(h)[order], shared))
    return out.replace(wall_history={**new.wall_history,
                                     **{k: v.astype(new.wall_history[k].dtype) for k, v in whist.items()}})


def reallocate(state, config, pair_capacity_factor: float = 1.0, capacity_factor: float = 1.2):
    """`state` with freshly allocated neighbour lists (pair capacity x `pair_capacity_factor`
    [-] of the present one), history carried by key. Returns (state, config)."""
    spec = dataclasses.replace(config.neighbors,
                               pair_capacity=int(config.neighbors.pair_capacity * pair_capacity_factor))
    pairs, spec = _nb.allocate(state.position, state.radius, state.active, spec, walls=state.walls,
                               capacity_factor=capacity_factor)
    new = carry_history(state, state.replace(pairs=pairs))
    return new, dataclasses.replace(config, neighbors=spec)
