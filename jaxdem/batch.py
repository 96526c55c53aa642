"""Batches of runs: stack/unstack states, shard over devices, regrow shared capacities, host loop.

A batch is a `State` (and `Params`) whose every leaf has a leading member axis; all members share
one static `Config`. Stepping is `simulate.advance_batched` (one compilation for the batch, one
shared neighbour schedule). Used by the drop-test sweeps and by ensemble calibration.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .loop import Stepper, run_chunks
from .simulate import advance_batched, rebuild_state

__all__ = ["stack", "member", "shard", "shard_count", "grow_batched", "harmonise", "run_batched"]


def stack(trees):
    """Stack a list of equally shaped pytrees (states or params) along a new leading axis."""
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *trees)


def member(batch, k: int):
    """Member k of a batch."""
    return jax.tree_util.tree_map(lambda a: a[k], batch)


def shard_count(n: int) -> int:
    """How many devices `shard` spreads a batch of n members over (1: it stays on one device)."""
    d = len(jax.devices())
    return d if d > 1 and n % d == 0 else 1


def shard(batch, n: int):
    """Place a batch of n members across the available devices (when n divides evenly)."""
    devs = jax.devices()
    if shard_count(n) == 1:
        return batch
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    mesh = Mesh(np.array(devs), ("batch",))
    return jax.tree_util.tree_map(lambda a: jax.device_put(a, NamedSharding(mesh, PartitionSpec("batch"))), batch)


_rebuild = jax.jit(rebuild_state, static_argnums=1)


def grow_batched(states, config, factor: float = 1.6):
    """Larger shared capacities for a batch, every member's lists rebuilt and histories carried.

    Members must share static shapes, so one jax-md candidate list (allocated for the member
    with the most candidates) serves as the template that every member is rebuilt into.
    """
    out, config = harmonise([member(states, k) for k in range(states.position.shape[0])], config, factor, factor)
    return stack(out), config


def harmonise(members, config, factor: float = 1.6, growth: float = 1.6):
    """A list of states rebuilt into one shared neighbour spec and one jax-md template (host).

    The spec is `config`'s grown by `growth`, then every capacity is the largest any member
    needs (x `factor`); lists are rebuilt and histories carried. Used to regrow a batch and to
    bring independently prepared specimens (calibration seeds) to one compiled shape.
    """
    from .neighbors import allocate, grown

    spec = grown(config.neighbors, growth)
    built = [allocate(m.position, m.radius, m.active, spec, walls=m.walls, capacity_factor=factor) for m in members]
    spec = dataclasses.replace(spec, **{k: max(getattr(b[1], k) for b in built) for k in (
        "pair_capacity", "wall_capacity", "candidate_capacity", "cell_extra_capacity", "tri_row_capacity")})
    if spec.tri_grids:  # members share their walls, so their grids differ only in capacity
        spec = dataclasses.replace(spec, tri_grids=tuple(
            dataclasses.replace(g, capacity=max(b[1].tri_grids[c].capacity for b in built))
            for c, g in enumerate(spec.tri_grids)))
    template = max((b[0].candidates for b in built), key=lambda c: c.idx.shape[1])
    config = dataclasses.replace(config, neighbors=spec)
    out = [_rebuild(m.replace(pairs=dataclasses.replace(m.pairs, candidates=template, overflow=jnp.asarray(False))),
                    config) for m in members]
    if any(bool(o.pairs.overflow) for o in out):
        return harmonise(out, config, max(factor, 1.5), growth)
    return out, config


def run_batched(states, params, config, n_steps: int, *, chunk: int = 1000, on_chunk=None, progress: bool = True,
                label: str = "batch", stop_when=None):
    """Chunked batched run with overflow regrowth, output and progress (`jaxdem.loop.run_chunks`).

    Returns (states, config, info).
    """
    n = int(np.prod(states.position.shape[:2]))
    config.check_params(member(params, 0))
    stepper = Stepper(advance=lambda s, c, k: advance_batched(s, params, c, k), grow=grow_batched, n_particles=n)
    return run_chunks(states, config, n_steps, chunk, stepper, on_chunk=on_chunk, progress=progress, label=label,
                      stop_when=stop_when)
