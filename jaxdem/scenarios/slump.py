"""Slump test (Flores-Johnson et al. 2016, sections 2.2 and 4.1).

A tube of dry river sand (14 mm x 8 mm at full scale) stands on a steel plate; the sand is
settled, levelled at the fill height, settled again, then the tube is lifted at a constant speed
until it clears the pile, and the run continues until the pile is at rest. Outputs: pile height H
and angle of repose (flank fit of the radial profile, spec PHYSICS 9), the profile and a side view.
"""

from __future__ import annotations

import dataclasses
import math
import os

import jax
import jax.numpy as jnp
import numpy as np

from .. import __version__, measure, packing
from ..io import TrajectoryWriter, write_summary
from ..neighbors import _pair_key, remap_by_key
from ..simulate import kinetic_energy, resolve_params, run
from ..state import State, make_state
from ..walls import make_walls
from ._common import Clock, ScenarioParam, make_physics, prepare_out, resolve, side_view_png, split_overrides

PARAMETERS = {
    "tube_diameter": ScenarioParam(7.0e-3, 14.0e-3, "m", "inner diameter of the tube"),
    "fill_height": ScenarioParam(4.0e-3, 8.0e-3, "m", "sand is levelled at this height before the lift"),
    "size_scale": ScenarioParam(2.0, 1.0, "-", "factor on every grain diameter"),
    "n_particles": ScenarioParam(0, 0, "-", "grains poured; 0 = enough for the fill height (+15 %)"),
    "lift_speed": ScenarioParam(0.05, 0.05, "m/s", "constant tube lift speed (the paper gives none)"),
    "prep_time": ScenarioParam(0.04, 0.08, "s", "settling time before levelling"),
    "relax_time": ScenarioParam(0.01, 0.02, "s", "settling time after levelling"),
    "max_time": ScenarioParam(0.2, 0.5, "s", "longest simulated time after the lift starts"),
    "rest_ke_per_grain": ScenarioParam(1e-12, 1e-13, "J", "at rest below this mean kinetic energy per grain"),
    "plate_size": ScenarioParam(0.06, 0.06, "m", "side of the square plate (domain)"),
    "output_interval": ScenarioParam(5.0e-3, 5.0e-3, "s", "simulated time between trajectory frames"),
    "profile_bin": ScenarioParam(0.5e-3, 0.5e-3, "m", "radial bin width of the surface profile"),
}


def _tube_walls(R, length, z0=0.0, v=0.0):
    return make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, 1))],
                      cylinders=[dict(base=(0, 0, z0), axis=(0, 0, 1), radius=R, length=length, velocity=(0, 0, v))])


def keep_subset(state: State, keep, walls, config_kw, params) -> tuple[State, object]:
    """A new state with only the grains in `keep`, carrying positions, velocities and pair history."""
    keep = np.asarray(keep, bool)
    old2new = np.cumsum(keep) - 1
    x = np.asarray(state.position)[keep]
    new, config = make_state(x, np.asarray(state.radius)[keep], velocity=np.asarray(state.velocity)[keep],
                             angular_velocity=np.asarray(state.angular_velocity)[keep], walls=walls, **config_kw)
    N, M = state.n, new.n
    i, j = np.asarray(state.pairs.i), np.asarray(state.pairs.j)
    ok = (i < N) & (j < N)
    ok[ok] = keep[i[ok]] & keep[j[ok]]
    ni = np.where(ok, old2new[np.minimum(i, N - 1)], M)
    nj = np.where(ok, old2new[np.minimum(j, N - 1)], M)
    order = np.argsort(ni.astype(np.int64) * (M + 1) + nj, kind="stable")
    old_key = _pair_key(jnp.asarray(ni[order], jnp.int32), jnp.asarray(nj[order], jnp.int32), M)
    new_key = _pair_key(new.pairs.i, new.pairs.j, M)
    hist = remap_by_key(old_key, new_key, new.pairs.i < M,
                        jax.tree_util.tree_map(lambda h: jnp.asarray(h)[order], state.pair_history))
    return new.replace(pair_history=hist), config


def build(scale="small", seed=0, dtype="float32", progress=True, **overrides):
    """Fill, settle, level and re-settle the tube. Returns (state, config, params, scenario values)."""
    phys, scen = split_overrides(overrides, PARAMETERS)
    sv = resolve(PARAMETERS, scale, scen)
    params = make_physics(phys, jnp.float32 if dtype == "float32" else jnp.float64)
    R, H = 0.5 * sv["tube_diameter"], sv["fill_height"]
    if not (R > 0 and H > 0 and sv["lift_speed"] > 0):
        raise ValueError(f"Scenario parameters 'tube_diameter', 'fill_height' [m] and 'lift_speed' [m/s] must be > 0, "
                         f"got {sv['tube_diameter']}, {H}, {sv['lift_speed']}")
    n = sv["n_particles"] or int(1.15 * packing.estimate_count(math.pi * R * R * H, "river_sand", scale=sv["size_scale"]))
    x, r = packing.loose_column(n, R, "river_sand", seed=seed, scale=sv["size_scale"])
    rmax = float(r.max())
    top = float(x[:, 2].max()) + 4 * rmax
    half = 0.5 * sv["plate_size"]
    kw = dict(box_lo=(-half, -half, -2 * rmax), box_hi=(half, half, top + H + 4 * rmax), dtype=dtype)
    state, config = make_state(x, r, walls=_tube_walls(R, top), **kw)
    params = resolve_params(params, r)
    dt = float(params.dt)
    ke = lambda s: float(kinetic_energy(s, params))
    rest = sv["rest_ke_per_grain"] * n
    state, config, _ = run(state, params, config, int(sv["prep_time"] / dt), chunk=5000, progress=progress,
                           label="slump: settle", stop_when=lambda s: ke(s) < rest and float(s.time) > 0.01)
    xs, rs = np.asarray(state.position), np.asarray(state.radius)
    keep = (xs[:, 2] + rs <= H) & np.asarray(state.active)
    if keep.sum() < 10:
        raise ValueError(f"Only {int(keep.sum())} grains below fill_height = {H} m: pour more (n_particles)")
    state, config = keep_subset(state, keep, _tube_walls(R, top), kw, params)
    state, config, _ = run(state, params, config, int(sv["relax_time"] / dt), chunk=5000, progress=progress,
                           label="slump: relax")
    return state, config, params, sv


def run_slump(out: str, scale: str = "small", seed: int = 0, dtype: str = "float32", progress: bool = True,
              **overrides) -> dict:
    """Run the slump test and write the output contract into `out`. Returns the summary dict."""
    clock = Clock()
    state, config, params, sv = build(scale, seed, dtype, progress, **overrides)
    prepare_out(out)
    H = sv["fill_height"]
    walls = state.walls
    # Start the lift: the tube gets its constant upward velocity.
    state = state.replace(walls=dataclasses.replace(
        walls, cyl_velocity=jnp.zeros_like(walls.cyl_velocity).at[:, 2].set(sv["lift_speed"])))
    dt = float(params.dt)
    n = state.n
    ke_fn = lambda s: kinetic_energy(s, params)
    rest = sv["rest_ke_per_grain"] * n
    t_clear = (H + 2 * float(jnp.max(state.radius))) / sv["lift_speed"]
    t_start = float(state.time)
    chunk = max(1, int(round(sv["output_interval"] / dt)))
    with TrajectoryWriter(os.path.join(out, "trajectory.h5"), config, params, ke_fn,
                          extra_attrs={"scenario": "slump", "scenario_parameters": sv}) as w:
        w.append(state)
        state, config, info = run(state, params, config, int(math.ceil(sv["max_time"] / dt)), chunk=chunk,
                                  on_chunk=w.append, progress=progress, label=f"slump {scale}",
                                  stop_when=lambda s: float(s.time) - t_start > t_clear and float(ke_fn(s)) < rest)
    x, r, act = np.asarray(state.position), np.asarray(state.radius), np.asarray(state.active)
    c, h = measure.radial_profile(x, r, act, bin_width=sv["profile_bin"])
    angle, window = measure.angle_of_repose(c, h)
    H_pile = measure.pile_height(x, r, act, centre_radius=max(1.0e-3, 2 * float(r.max())))
    summary = {
        "scenario": "slump", "scale": scale, "seed": seed, "jaxdem_version": __version__, "dtype": dtype,
        "particle_count": n, "time_step_s": dt, "steps": info["steps"], "simulated_time_s": float(state.time) - t_start,
        "parameters": params.to_dict(), "scenario_parameters": sv,
        "pile_height_mm": H_pile * 1e3, "angle_of_repose_deg": angle,
        "flank_window_mm": [window[0] * 1e3, window[1] * 1e3],
        "radial_profile_mm": {"r": (c * 1e3).tolist(), "height": [None if not np.isfinite(v) else v * 1e3 for v in h]},
        "kinetic_energy_J": float(ke_fn(state)), "at_rest": bool(float(ke_fn(state)) < rest),
        "tube_cleared": bool(float(state.time) - t_start > t_clear), "lost_particles": info["lost_particles"],
        "target": {"pile_height_mm": 7.0, "angle_of_repose_deg": 21.3, "angle_sd_deg": 0.9},
        "ls_dyna": {"pile_height_mm": 7.2, "angle_of_repose_deg": 23.1},
        "wall_time_s": clock.elapsed(), "particle_steps_per_s": info["particle_steps_per_s"],
    }
    side_view_png(os.path.join(out, "side_view.png"), x, r, act,
                  title=f"slump: H = {H_pile * 1e3:.2f} mm, angle = {angle:.1f} deg")
    _profile_png(os.path.join(out, "profile.png"), c, h, window, angle)
    write_summary(os.path.join(out, "summary.json"), summary)
    return summary


def _profile_png(path, c, h, window, angle):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3), dpi=120)
    ax.plot(np.asarray(c) * 1e3, np.asarray(h) * 1e3, "o-", ms=3)
    ax.axvspan(window[0] * 1e3, window[1] * 1e3, alpha=0.2, label=f"flank fit: {angle:.1f} deg")
    ax.set_xlabel("radius [mm]"); ax.set_ylabel("surface height [mm]"); ax.legend()
    fig.tight_layout(); fig.savefig(path); plt.close(fig)
