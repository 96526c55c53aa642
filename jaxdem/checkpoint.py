"""Checkpoints: the complete state of a run (or of every member of a batch) on disk, to resume.

A checkpoint stores what a state cannot be rebuilt without: positions, velocities, spins, radii,
activity, wall states, time, step and status bits, and the per-contact history keyed by its pair
(i, j) and (particle, wall) entries. The neighbour lists themselves are not stored: on restore they
are rebuilt from the positions and the history is carried over by key, the same mechanism that
keeps the tangential springs across every neighbour-list rebuild (`neighbors.remap_history`).
Files are written to a temporary name and renamed, so a crash while writing leaves the previous
checkpoint intact. Host-side only (numpy), never inside jit.
"""

from __future__ import annotations

import dataclasses
import json
import os
import types

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["state_arrays", "restore_state", "save", "load"]

_FIELDS = ("position", "velocity", "angular_velocity", "radius", "active", "wall_force", "time", "step", "status",
           "external_force")


def state_arrays(state) -> dict[str, np.ndarray]:
    """The arrays that define `state` (one member, no batch axis), as a flat dict of numpy arrays."""
    d = {f: np.asarray(getattr(state, f)) for f in _FIELDS}
    d.update(pair_i=np.asarray(state.pairs.i), pair_j=np.asarray(state.pairs.j),
             wall_p=np.asarray(state.pairs.wall_p), wall_w=np.asarray(state.pairs.wall_w))
    d.update({f"pair_history.{k}": np.asarray(v) for k, v in state.pair_history.items()})
    d.update({f"wall_history.{k}": np.asarray(v) for k, v in state.wall_history.items()})
    d.update({f"walls.{i}": np.asarray(v) for i, v in enumerate(jax.tree_util.tree_leaves(state.walls))})
    return d


def restore_state(template, arrays: dict, config):
    """A state equal to the one `arrays` came from, built on `template` (a state of the same run
    set-up: same particle count, walls and history fields). The neighbour lists are rebuilt from the
    positions with `config`'s spec (capacities grown if needed) and the contact history is carried
    over by pair key. Returns (state, config)."""
    from .neighbors import allocate, remap_history, remap_wall_history

    n = template.n
    if arrays["position"].shape != template.position.shape:
        raise ValueError(f"Checkpoint field 'position' has shape {arrays['position'].shape}, the run set-up "
                         f"{tuple(template.position.shape)}: not a checkpoint of this run")
    cast = {f: jnp.asarray(arrays[f], dtype=getattr(template, f).dtype) for f in _FIELDS}
    wleaves, wdef = jax.tree_util.tree_flatten(template.walls)
    walls = jax.tree_util.tree_unflatten(wdef, [jnp.asarray(arrays[f"walls.{i}"], dtype=leaf.dtype)
                                                for i, leaf in enumerate(wleaves)])
    s = template.replace(walls=walls, **cast)
    pairs, spec = allocate(s.position, s.radius, s.active, config.neighbors, walls=s.walls)
    old = types.SimpleNamespace(i=jnp.asarray(arrays["pair_i"]), j=jnp.asarray(arrays["pair_j"]),
                                wall_p=jnp.asarray(arrays["wall_p"]), wall_w=jnp.asarray(arrays["wall_w"]))
    hist = {k: jnp.asarray(arrays[f"pair_history.{k}"], dtype=v.dtype) for k, v in template.pair_history.items()}
    whist = {k: jnp.asarray(arrays[f"wall_history.{k}"], dtype=v.dtype) for k, v in template.wall_history.items()}
    n_walls = max(1, sum(s.walls.counts))
    s = s.replace(pairs=pairs, pair_history=remap_history(old, pairs, hist, n),
                  wall_history=remap_wall_history(old, pairs, whist, n, n_walls))
    return s, dataclasses.replace(config, neighbors=spec)


def save(path: str, members: list, meta: dict) -> None:
    """Write the states `members` (one per batch member) and a JSON-serialisable `meta` atomically."""
    out = {"meta": np.asarray(json.dumps(meta, sort_keys=True, default=str)), "members": np.asarray(len(members))}
    for k, m in enumerate(members):
        out.update({f"m{k}/{name}": v for name, v in state_arrays(m).items()})
    tmp = path + ".tmp.npz"
    np.savez(tmp, **out)
    os.replace(tmp, path)


def load(path: str) -> tuple[list[dict], dict]:
    """Read a checkpoint written by `save`: (per-member array dicts, meta)."""
    d = np.load(path)
    meta = json.loads(str(d["meta"]))
    members = []
    for k in range(int(d["members"])):
        pre = f"m{k}/"
        members.append({name[len(pre):]: d[name] for name in d.files if name.startswith(pre)})
    return members, meta
