"""Benchmark: steady stepping of a settled column of river-sand grains in the 14 mm tube.

Used by `jaxdem bench`, `benchmarks/bench_column.py` and `benchmarks/bench_vs_liggghts.py`.
The column is the one LIGGGHTS 3.8 settles with jaxdem's laws (`benchmarks/liggghts/`): 32,000
grains of the paper's Table 4 sizes, 3.5 touching neighbours per grain, at rest. Its positions
and radii ship with jaxdem (`jaxdem/data/settled_column.npz`), so a benchmark starts in seconds;
a smaller benchmark takes the lowest grains of it (still resting on each other and the plate).
"""

from __future__ import annotations

import importlib.resources
import os
import resource
import time

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["shipped_column", "read_liggghts_dump", "column_state", "time_state", "rest_measures", "bench_main",
           "TUBE_RADIUS"]

#: Radius of the benchmark's tube [m] (the paper's 14 mm slump tube).
TUBE_RADIUS = 7.0e-3


def shipped_column(n: int | None = None):
    """Positions [m] (n, 3), radii [m] (n,) of the shipped settled column, its n lowest grains
    (all 32,000 by default)."""
    with importlib.resources.files("jaxdem").joinpath("data/settled_column.npz").open("rb") as f:
        z = np.load(f)
        x, r = np.asarray(z["position"], float), np.asarray(z["radius"], float)
    if n is not None:
        if not 1 <= n <= len(r):
            raise ValueError(f"Field 'particles' = {n} must lie in [1, {len(r)}] (the shipped column's size)")
        keep = np.argsort(x[:, 2], kind="stable")[:n]
        keep.sort()
        x, r = x[keep], r[keep]
    return x, r


def read_liggghts_dump(path: str, velocities: bool = False):
    """Positions [m] and radii [m] (and, with `velocities`, velocities [m/s] and angular
    velocities [rad/s]) from a LIGGGHTS text dump with columns id radius x y z [vx vy vz omegax ...],
    ordered by atom id."""
    with open(path) as f:
        lines = f.readlines()
    k = next(i for i, l in enumerate(lines) if l.startswith("ITEM: ATOMS"))
    cols = lines[k].split()[2:]
    data = np.loadtxt(lines[k + 1:])
    data = data[np.argsort(data[:, cols.index("id")])]
    pick = lambda names: data[:, [cols.index(c) for c in names]]
    x, r = pick(["x", "y", "z"]), data[:, cols.index("radius")]
    if not velocities:
        return x, r
    return x, r, pick(["vx", "vy", "vz"]), pick(["omegax", "omegay", "omegaz"])


def column_state(x, r, *, dtype: str = "mixed", velocity=None, angular_velocity=None, capillary: bool = False,
                 skin: float | None = None, tube_radius: float = TUBE_RADIUS, **params):
    """(state, config, params) of grains x [m], r [m] in a tube on a plate.

    Args:
      tube_radius: Inner radius of the tube [m] (default the benchmark's 7 mm).
      dtype: precision mode ('float32', 'mixed', 'float64'; `jaxdem.state.Config`).
      velocity [m/s], angular_velocity [rad/s]: optional (N, 3) starting values.
      capillary: bridges on (eq. 11), the pair list reaching the rupture distance.
      skin: Verlet skin [m] (default: make_state's).
      **params: `Params` overrides (SI).
    """
    from .params import make_params
    from .simulate import resolve_params
    from .state import make_state
    from .walls import make_walls

    R = float(tube_radius)
    if not R > 0:
        raise ValueError(f"Field 'tube_radius' = {tube_radius} [m] must be > 0")
    P = jnp.float32 if dtype == "float32" else jnp.float64
    top = float(np.max(x[:, 2])) + 1e-3
    walls = make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, 1))],
                       cylinders=[dict(base=(0, 0, 0), axis=(0, 0, 1), radius=R, length=top)], dtype=P)
    prm = resolve_params(make_params(dtype=P, **params), r)
    state, config = make_state(x, r, velocity=velocity, angular_velocity=angular_velocity, walls=walls,
                               box_lo=(-1.1 * R, -1.1 * R, -1e-3), box_hi=(1.1 * R, 1.1 * R, top + 1e-3), dtype=dtype,
                               wall_overlap_tolerance=0.2, capillary=capillary, params=prm if capillary else None,
                               skin=skin)
    return state, config, prm


def rest_measures(state, params) -> dict:
    """Touching neighbours per grain and the translational kinetic energy, absolute [J] and over
    N m g d (m, d: mean grain mass [kg] and diameter [m], g = 9.81 m/s^2): the rest test."""
    from . import measure
    from .contact.mixing import sphere_mass
    from .simulate import translational_kinetic_energy

    x, r = np.asarray(state.position), np.asarray(state.radius)
    ke = float(translational_kinetic_energy(state, params))
    m = float(np.mean(np.asarray(sphere_mass(r, float(params.density)))))
    scale = len(r) * m * 9.81 * 2.0 * float(np.mean(r))
    return {"contacts_per_grain": measure.coordination_number(x, r, state.pairs.i, state.pairs.j),
            "kinetic_energy_J": ke, "kinetic_energy_over_Nmgd": ke / scale}


def time_state(state, config, params, steps: int, warm: bool = True) -> tuple:
    """Time `steps` steps, after a compiling warm-up of the same length unless `warm` is False.

    Returns (state after the timed run, dict: particle-steps/s, seconds, rest measures at the
    start and end of the timed run, pair slots, rebuilds, the pair kernel in use, machine load).
    """
    from . import pair_kernel
    from .simulate import rollout

    if warm:
        state = rollout(state, params, config, steps)  # compile + warm
        jax.block_until_ready(state.position)
    start = rest_measures(state, params)
    load = os.getloadavg()[0]
    rebuilds0 = int(state.pairs.rebuilds)
    t0 = time.perf_counter()
    state = rollout(state, params, config, steps)
    jax.block_until_ready(state.position)
    el = time.perf_counter() - t0
    end = rest_measures(state, params)
    kernel = pair_kernel.supported(config)
    return state, {
        "particle_steps_per_s": state.n * steps / el, "seconds": el, "steps": steps, "particles": int(state.n),
        "time_step_s": float(params.dt), "dtype": config.dtype,
        "pair_pass": f"compiled CPU kernel ({pair_kernel.threads()} threads)" if kernel else "pure JAX",
        "start": start, "end": end, "pair_slots": config.neighbors.pair_capacity,
        "pair_list_entries": int(state.pairs.count), "rebuilds_in_timed_run": int(state.pairs.rebuilds) - rebuilds0,
        "status_bits": int(state.status), "load_average_1min_before": load,
    }


def bench_main(n: int = 32000, steps: int = 2000, dtype: str = "mixed", settle_steps: int = 2000,
               liggghts_dump: str | None = None, progress: bool = True) -> dict:
    """Time `steps` steps of the settled column (its `n` lowest grains); returns the JSON-able result.

    The column (shipped, or `liggghts_dump`: a LIGGGHTS text dump of it) first steps
    `settle_steps` with jaxdem's laws (its contacts then carry jaxdem's tangential history),
    then is timed. The result names the state it timed: contacts per grain and kinetic energy
    at the start and end of the timed run.
    """
    import sys

    if steps < 1 or settle_steps < 0:
        raise ValueError(f"Fields 'steps' = {steps} must be >= 1 and 'settle_steps' = {settle_steps} >= 0")
    if liggghts_dump:
        x, r = read_liggghts_dump(liggghts_dump)
        keep = (np.hypot(x[:, 0], x[:, 1]) < TUBE_RADIUS - 0.9 * r) & (x[:, 2] > 0.9 * r)
        x, r = x[keep], r[keep]
    else:
        x, r = shipped_column(n)
    from .simulate import run

    state, config, params = column_state(x, r, dtype=dtype)
    if settle_steps:
        state, config, _ = run(state, params, config, settle_steps, chunk=min(1000, settle_steps), progress=progress,
                               label="bench settle")
    if progress:
        sys.stderr.write(f"[bench] timing {steps} steps of {state.n} grains ({dtype})\n")
    state, res = time_state(state, config, params, steps)
    if res["status_bits"] & 1:
        sys.stderr.write("warning: neighbour overflow during the timed run\n")
    dev = jax.devices()[0]
    try:
        peak = dev.memory_stats()["peak_bytes_in_use"] / 2**20
    except Exception:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    res.update({"device": f"{dev.platform}:{dev.device_kind}", "peak_memory_mb": peak,
                "source": liggghts_dump or "shipped settled column (jaxdem/data/settled_column.npz)"})
    return res
