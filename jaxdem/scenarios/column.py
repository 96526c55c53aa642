"""Settling column: grains poured into a tube on a steel plate settle under gravity
(docs/scenarios.md, "Column").

The README's first command. Small scale: coarse grains (every river-sand diameter of Table 4
times `size_scale`) in a narrower tube, minutes on 2 CPU cores; full scale: about 32,000
river-sand grains in the 14 mm tube, levelled at 8 mm (the slump specimen and the benchmark).
One phase, `settle`, until the grains are at rest or `max_time`.
"""

from __future__ import annotations

import math

import numpy as np

from .. import measure, packing
from ..experiment import Field, Phase, Run, Trajectories, law_fields, laws_of, nonnegative, positive, side_view_png
from ..simulate import kinetic_energy, resolve_params, translational_kinetic_energy
from ..state import make_state
from ..walls import make_walls

FIELDS = {
    "tube_diameter": positive(7.0e-3, 14.0e-3, "m", "inner diameter of the tube"),
    "fill_height": positive(6.0e-3, 8.0e-3, "m", "target height of the settled column (sets the grain count)"),
    "size_scale": positive(2.0, 1.0, "-", "factor on every grain diameter of the distribution"),
    "distribution": Field("river_sand", "river_sand", "-", "size distribution name (Table 4)",
                          choices=tuple(packing.SIZE_DISTRIBUTIONS)),
    "n_particles": nonnegative(0, 0, "-", "grain count; 0 = from fill_height at packing fraction 0.6"),
    "max_time": nonnegative(0.08, 0.12, "s", "longest simulated time"),
    "rest_ke_per_grain": nonnegative(1e-12, 1e-13, "J", "run stops when the mean translational kinetic energy per "
                                     "grain falls below this (a grain spinning in place keeps its rotational energy)"),
    "output_interval": positive(2.0e-3, 2.0e-3, "s", "simulated time between trajectory frames"),
    "drop_velocity": Field(0.3, 0.3, "m/s", "initial downward speed of the poured grains"),
    **law_fields("in the column"),
}
# Quasi-static: a resting contact's overlap is below float32's resolution of a coordinate; the
# mixed mode gives float64 positions at float32 law cost.
PRECISION = "mixed"
MAY_CHANGE_ON_RESUME = ("max_time", "rest_ke_per_grain")


def _maker(sv, top, rmax, dtype):
    R = 0.5 * sv["tube_diameter"]
    walls = make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, 1))],
                       cylinders=[dict(base=(0, 0, 0), axis=(0, 0, 1), radius=R, length=top)])
    m = 1.1 * R
    return lambda x, r, **kw: make_state(x, r, walls=walls, box_lo=(-m, -m, -2 * rmax), box_hi=(m, m, top + 2 * rmax),
                                         dtype=dtype, laws=laws_of(sv), **kw)


def build(scale: str = "small", seed: int = 0, dtype: str = "float32", **overrides):
    """The poured column: (state, config, params with dt resolved, scenario values)."""
    run = Run("column", FIELDS, None, scale=scale, seed=seed, dtype=dtype, overrides=overrides)
    state, config, params, _ = _build(run)
    return state, config, params, run.sv


def _build(run: Run):
    sv = run.sv
    R = 0.5 * sv["tube_diameter"]
    n = sv["n_particles"] or packing.estimate_count(math.pi * R * R * sv["fill_height"], sv["distribution"],
                                                   scale=sv["size_scale"])
    run.check_memory(n)
    x, r = packing.loose_column(n, R, sv["distribution"], seed=run.seed, scale=sv["size_scale"])
    top = float(x[:, 2].max()) + 4 * float(r.max())
    v = np.zeros_like(x)
    v[:, 2] = -sv["drop_velocity"]
    setup = {"top": top, "rmax": float(r.max())}
    state, config = _maker(sv, top, float(r.max()), run.dtype)(x, r, velocity=v)
    return state, config, resolve_params(run.params, r), setup


def run_column(out: str, scale: str = "small", seed: int = 0, dtype: str = "float32", progress: bool = True,
               resume: bool = False, overwrite: bool = False, **overrides) -> dict:
    """Run the settling column and write the output contract into `out`; returns the summary.
    `resume`: continue the run in `out` from its checkpoint; `overwrite`: replace a run there."""
    run = Run("column", FIELDS, out, scale=scale, seed=seed, dtype=dtype, progress=progress, resume=resume,
              overwrite=overwrite, may_change=MAY_CHANGE_ON_RESUME, overrides=overrides)
    sv = run.sv
    if run.resume:
        setup = run.saved["setup"]
        params = resolve_params(run.params.replace(dt=run.saved["time_step_s"]), run.saved_arrays[0]["radius"])
        run.check_resume(run.identity(params))
        state = config = None
    else:
        state, config, params, setup = _build(run)
    run.prepare_out()
    dt = float(params.dt)
    ke_fn = lambda s: kinetic_energy(s, params)
    # Translational: a grain spinning about its contact normal is not resisted by any law here.
    rest_fn = lambda s: float(translational_kinetic_energy(s, params))
    traj = Trajectories(run, [run.path("trajectory.h5")], params, {"scenario": "column", "scenario_parameters": sv},
                        ke_fn, phase="settle")

    def start(run_, s, cfg):
        traj.append(s)
        return s, cfg

    phase = Phase("settle", int(math.ceil(sv["max_time"] / dt)), max(1, int(round(sv["output_interval"] / dt))),
                  start=start, on_chunk=traj.append, stop_when=lambda s: rest_fn(s) < sv["rest_ke_per_grain"] * s.n)
    with traj:
        state, config, info = run.phases(state, config, params, [phase],
                                         meta={**run.identity(params), "setup": setup, "time_step_s": dt},
                                         make=lambda _phase, x, r: _maker(sv, setup["top"], setup["rmax"], dtype)(
                                             x, r, wall_overlap_tolerance=math.inf))
    info = info["settle"]
    x, r, act = np.asarray(state.position), np.asarray(state.radius), np.asarray(state.active)
    R = 0.5 * sv["tube_diameter"]
    height = measure.column_height(x, r, act)
    rmax = float(r.max())
    summary = {
        **run.header(), "particle_count": state.n, "time_step_s": dt, "steps": info["steps"],
        "simulated_time_s": float(state.time), "parameters": params.to_dict(config.laws), "scenario_parameters": sv,
        "column_height_mm": height * 1e3,
        "packing_fraction": measure.packing_fraction_cylinder(x, r, R - rmax, 2 * rmax, max(3 * rmax, height - 2 * rmax),
                                                              act),
        "coordination_number": measure.coordination_number(x, r, state.pairs.i, state.pairs.j, act),
        "kinetic_energy_J": float(ke_fn(state)), "translational_kinetic_energy_J": rest_fn(state),
        "at_rest": bool(rest_fn(state) < sv["rest_ke_per_grain"] * state.n),
        "lost_particles": info["lost_particles"], "status": info["status"],
        "wall_time_s": run.elapsed(), "particle_steps_per_s": info["particle_steps_per_s"],
        "neighbour_regrows": info["regrows"],
    }
    side_view_png(run.path("side_view.png"), x, r, act, title=f"settled column, {state.n} grains, H = {height * 1e3:.2f} mm")
    return run.finish(summary)
