"""Settling column: grains poured into a tube on a steel plate settle under gravity.

The README's first command. Small scale: coarse grains (every river-sand diameter of Table 4
times `size_scale`) in a narrower tube, finishing in minutes on 2 CPU cores; full scale: about
32,000 river-sand grains in the 14 mm tube, levelled at 8 mm (the slump specimen and the benchmark).
"""

from __future__ import annotations

import math
import os

import jax.numpy as jnp
import numpy as np

from .. import __version__
from .. import measure, packing
from ..io import TrajectoryWriter, write_summary
from ..simulate import kinetic_energy, resolve_params, run, translational_kinetic_energy
from ..state import make_state
from ..walls import make_walls
from ._common import Clock, ScenarioParam, make_physics, prepare_out, resolve, side_view_png, split_overrides

PARAMETERS = {
    "tube_diameter": ScenarioParam(7.0e-3, 14.0e-3, "m", "inner diameter of the tube"),
    "fill_height": ScenarioParam(6.0e-3, 8.0e-3, "m", "target height of the settled column (sets the grain count)"),
    "size_scale": ScenarioParam(2.0, 1.0, "-", "factor on every grain diameter of the distribution"),
    "distribution": ScenarioParam("river_sand", "river_sand", "-", "size distribution name (Table 4)"),
    "n_particles": ScenarioParam(0, 0, "-", "grain count; 0 = from fill_height at packing fraction 0.6"),
    "max_time": ScenarioParam(0.08, 0.12, "s", "longest simulated time"),
    "rest_ke_per_grain": ScenarioParam(1e-12, 1e-13, "J", "run stops when the mean translational kinetic energy per "
                                       "grain falls below this (a grain spinning in place keeps its rotational energy)"),
    "output_interval": ScenarioParam(2.0e-3, 2.0e-3, "s", "simulated time between trajectory frames"),
    "drop_velocity": ScenarioParam(0.3, 0.3, "m/s", "initial downward speed of the poured grains"),
}


def build(scale: str = "small", seed: int = 0, dtype: str = "float32", **overrides):
    """Build the initial state of the column. Returns (state, config, params, scenario values)."""
    phys, scen = split_overrides(overrides, PARAMETERS)
    sv = resolve(PARAMETERS, scale, scen)
    params = make_physics(phys, jnp.float32 if dtype == "float32" else jnp.float64)
    R = 0.5 * sv["tube_diameter"]
    if not R > 0:
        raise ValueError(f"Scenario parameter 'tube_diameter' = {sv['tube_diameter']} [m] must be > 0")
    n = sv["n_particles"] or packing.estimate_count(math.pi * R * R * sv["fill_height"], sv["distribution"],
                                                   scale=sv["size_scale"])
    x, r = packing.loose_column(n, R, sv["distribution"], seed=seed, scale=sv["size_scale"])
    top = float(x[:, 2].max()) + 4 * float(r.max())
    walls = make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, 1))],
                       cylinders=[dict(base=(0, 0, 0), axis=(0, 0, 1), radius=R, length=top)],
                       dtype=params.density.dtype)
    v = np.zeros_like(x)
    v[:, 2] = -sv["drop_velocity"]
    m = 1.1 * R
    state, config = make_state(x, r, velocity=v, walls=walls, box_lo=(-m, -m, -2 * float(r.max())),
                               box_hi=(m, m, top + 2 * float(r.max())), dtype=dtype)
    params = resolve_params(params, r)
    return state, config, params, sv


def run_column(out: str, scale: str = "small", seed: int = 0, dtype: str = "float32", progress: bool = True,
               **overrides) -> dict:
    """Run the settling column and write the output contract into `out`. Returns the summary dict."""
    clock = Clock()
    state, config, params, sv = build(scale, seed, dtype, **overrides)
    prepare_out(out)
    dt = float(params.dt)
    chunk = max(1, int(round(sv["output_interval"] / dt)))
    n_steps = int(math.ceil(sv["max_time"] / dt))
    n = state.n
    ke_fn = lambda s: kinetic_energy(s, params)
    # Translational: a grain spinning about its contact normal is not resisted by any law here and
    # would hold the total energy above the rest level until max_time.
    rest_fn = lambda s: float(translational_kinetic_energy(s, params))
    rest = sv["rest_ke_per_grain"] * n
    with TrajectoryWriter(os.path.join(out, "trajectory.h5"), config, params, ke_fn,
                          extra_attrs={"scenario": "column", "scenario_parameters": sv}) as w:
        w.append(state)
        state, config, info = run(state, params, config, n_steps, chunk=chunk, on_chunk=w.append, progress=progress,
                                  label=f"column {scale}", stop_when=lambda s: rest_fn(s) < rest)
    x, r, act = np.asarray(state.position), np.asarray(state.radius), np.asarray(state.active)
    R = 0.5 * sv["tube_diameter"]
    height = measure.column_height(x, r, act)
    summary = {
        "scenario": "column", "scale": scale, "seed": seed, "jaxdem_version": __version__, "dtype": dtype,
        "particle_count": n, "time_step_s": dt, "steps": info["steps"], "simulated_time_s": float(state.time),
        "parameters": params.to_dict(), "scenario_parameters": sv,
        "column_height_mm": height * 1e3,
        "packing_fraction": measure.packing_fraction_cylinder(x, r, R - float(r.max()), 2 * float(r.max()),
                                                              max(3 * float(r.max()), height - 2 * float(r.max())), act),
        "coordination_number": measure.coordination_number(x, r, state.pairs.i, state.pairs.j, act),
        "kinetic_energy_J": float(ke_fn(state)), "translational_kinetic_energy_J": rest_fn(state),
        "at_rest": bool(rest_fn(state) < rest),
        "lost_particles": info["lost_particles"], "status": info["status"],
        "wall_time_s": clock.elapsed(), "particle_steps_per_s": info["particle_steps_per_s"],
        "neighbour_regrows": info["regrows"],
    }
    side_view_png(os.path.join(out, "side_view.png"), x, r, act,
                  title=f"settled column, {n} grains, H = {height * 1e3:.2f} mm")
    write_summary(os.path.join(out, "summary.json"), summary)
    return summary
