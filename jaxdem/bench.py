"""Benchmark: steady stepping of a settled column of river-sand grains in the 14 mm tube.

Used by `jaxdem bench` and `benchmarks/bench_column.py`. The settled column is prepared once
(with 10x softer contacts, NORMK/10, which allows a 3.2x larger time step for the preparation
only, then re-equilibrated at the real stiffness) and cached in ~/.cache/jaxdem.
"""

from __future__ import annotations

import os
import resource
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from . import measure
from .scenarios import column
from .simulate import kinetic_energy, resolve_params, rollout, run
from .state import make_state

__all__ = ["settled_column", "bench_main"]


def _cache_dir() -> str:
    d = os.environ.get("JAXDEM_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "jaxdem"))
    os.makedirs(d, exist_ok=True)
    return d


def settled_column(n: int, seed: int = 0, progress: bool = True):
    """Positions [m] and radii [m] of n river-sand grains settled in the 14 mm tube (cached)."""
    path = os.path.join(_cache_dir(), f"column_{n}_{seed}.npz")
    if os.path.exists(path):
        z = np.load(path)
        return z["position"], z["radius"]
    state, config, params, sv = column.build("full", seed=seed, n_particles=n, NORMK=0.001)
    soft_dt = float(params.dt)
    ke = lambda s: float(kinetic_energy(s, params))
    state, config, _ = run(state, params, config, int(0.2 / soft_dt), chunk=2000, progress=progress,
                           label="bench prep (soft)", stop_when=lambda s: ke(s) < 1e-13 * n and float(s.time) > 0.02)
    x, r = np.asarray(state.position), np.asarray(state.radius)
    keep = np.asarray(state.active)
    np.savez(path, position=x[keep], radius=r[keep])
    return x[keep], r[keep]


def read_liggghts_dump(path: str):
    """Positions [m] and radii [m] from a LIGGGHTS text dump with columns id radius x y z ..."""
    with open(path) as f:
        lines = f.readlines()
    k = next(i for i, l in enumerate(lines) if l.startswith("ITEM: ATOMS"))
    cols = lines[k].split()[2:]
    data = np.loadtxt(lines[k + 1:])
    data = data[np.argsort(data[:, cols.index("id")])]
    x = data[:, [cols.index("x"), cols.index("y"), cols.index("z")]]
    return x, data[:, cols.index("radius")]


def bench_main(n: int = 32000, steps: int = 2000, dtype: str = "float32", seed: int = 0, progress: bool = True,
               liggghts_dump: str | None = None) -> dict:
    """Time `steps` steps of the settled column; returns the JSON-able result.

    With `liggghts_dump`, the column is the one LIGGGHTS settled (shared/peers/liggghts), so both
    codes step the same grains; otherwise jaxdem prepares (and caches) its own.
    """
    if liggghts_dump:
        x, r = read_liggghts_dump(liggghts_dump)
        keep = (np.hypot(x[:, 0], x[:, 1]) < 7.0e-3 - 0.9 * r) & (x[:, 2] > 0.9 * r)
        x, r = x[keep], r[keep]
    else:
        x, r = settled_column(n, seed, progress)
    from .walls import make_walls

    dt_ = jnp.float32 if dtype == "float32" else jnp.float64
    R = 7.0e-3
    top = float(x[:, 2].max()) + 1e-3
    walls = make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, 1))],
                       cylinders=[dict(base=(0, 0, 0), axis=(0, 0, 1), radius=R, length=top)], dtype=dt_)
    state, config = make_state(x, r, walls=walls, box_lo=(-1.1 * R, -1.1 * R, -1e-3), box_hi=(1.1 * R, 1.1 * R, top + 1e-3),
                               dtype=dtype, wall_overlap_tolerance=0.2)
    from .params import make_params

    params = resolve_params(make_params(dtype=dt_), r)
    # Re-equilibrate at the real stiffness (contacts carry history from here on).
    state, config, _ = run(state, params, config, 3000, chunk=1000, progress=False)
    state = rollout(state, params, config, steps)  # compile + warm
    jax.block_until_ready(state.position)
    t0 = time.perf_counter()
    state = rollout(state, params, config, steps)
    jax.block_until_ready(state.position)
    el = time.perf_counter() - t0
    if int(state.status) & 1:
        print("warning: neighbour overflow during the timed run", file=sys.stderr)
    dev = jax.devices()[0]
    try:
        peak = dev.memory_stats()["peak_bytes_in_use"] / 2**20
    except Exception:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    xs, rs = np.asarray(state.position), np.asarray(state.radius)
    return {
        "particle_steps_per_s": state.n * steps / el,
        "particles": int(state.n), "steps": steps, "seconds": el, "device": f"{dev.platform}:{dev.device_kind}",
        "peak_memory_mb": peak, "dtype": dtype, "time_step_s": float(params.dt),
        "pair_list_entries": int(state.pairs.count), "pair_capacity": config.neighbors.pair_capacity,
        "contacts_per_grain": measure.coordination_number(xs, rs, state.pairs.i, state.pairs.j),
        "pairs_per_grain": float(state.pairs.count) / state.n,
        "rebuilds_in_timed_run": int(state.pairs.rebuilds),
        "kinetic_energy_J": float(kinetic_energy(state, params)),
        "source": liggghts_dump or "jaxdem settled column",
    }
