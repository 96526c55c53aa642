"""Slump test (Flores-Johnson et al. 2016, sections 2.2 and 4.1; docs/scenarios.md, "Slump").

A tube of dry river sand (14 mm x 8 mm at full scale) stands on a steel plate. Phases: the poured
grains settle (`settle`), the column is levelled at the fill height and settles again (`relax`),
the tube is lifted at a constant speed until it clears the pile and the run goes on until the
pile is at rest (`lift`). Observations: pile height H, angle of repose (flank fit of the radial
profile, docs/physics.md §9), base, profile exponent and a side view.

The same preparation, one column per seed, is the calibration model of
`jaxdem.scenarios.slump_calibration` (calibration/README.md).
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from .. import measure, packing
from ..experiment import Phase, Run, Trajectories, law_fields, laws_of, nonnegative, positive, side_view_png
from ..simulate import kinetic_energy, resolve_params, translational_kinetic_energy
from ..state import make_state
from ..transfer import carry_history, subset_index
from ..walls import make_walls

FIELDS = {
    "tube_diameter": positive(7.0e-3, 14.0e-3, "m", "inner diameter of the tube"),
    "fill_height": positive(4.0e-3, 8.0e-3, "m", "sand is levelled at this height before the lift"),
    "size_scale": positive(2.0, 1.0, "-", "factor on every grain diameter"),
    "n_particles": nonnegative(0, 0, "-", "grains poured; 0 = enough for the fill height (+15 %)"),
    "lift_speed": positive(0.05, 0.05, "m/s", "constant tube lift speed (the paper gives none)"),
    "prep_time": nonnegative(0.04, 0.08, "s", "settling time before levelling"),
    "relax_time": nonnegative(0.01, 0.02, "s", "settling time after levelling"),
    "max_time": nonnegative(0.2, 0.5, "s", "longest simulated time after the lift starts"),
    "rest_ke_per_grain": nonnegative(1e-12, 1e-13, "J", "at rest below this mean translational kinetic energy "
                                     "per grain (a grain spinning in place keeps its rotational energy)"),
    "plate_size": positive(0.06, 0.06, "m", "side of the square plate (domain)"),
    "output_interval": positive(5.0e-3, 5.0e-3, "s", "simulated time between trajectory frames"),
    "profile_bin": positive(0.5e-3, 0.5e-3, "m", "radial bin width of the surface profile"),
    **law_fields("for the whole run"),
}
# Quasi-static: a resting contact's overlap is below float32's resolution of a coordinate; the
# mixed mode gives float64 positions at float32 law cost.
PRECISION = "mixed"
MAY_CHANGE_ON_RESUME = ("max_time", "rest_ke_per_grain")  # stopping rules, not physics
FILL_CHUNK = 5000  # steps per chunk (and checkpoint) while the column settles


def _tube_walls(R, length, z0=0.0, v=0.0):
    return make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, 1))],
                      cylinders=[dict(base=(0, 0, z0), axis=(0, 0, 1), radius=R, length=length, velocity=(0, 0, v))])


def _maker(sv, setup, dtype, **kw):
    """(x, r) -> (state, config) of grains in the tube on the plate, in the run's domain."""
    R = 0.5 * sv["tube_diameter"]
    return lambda x, r, **more: make_state(x, r, walls=_tube_walls(R, setup["tube_length"]),
                                           box_lo=tuple(setup["box_lo"]), box_hi=tuple(setup["box_hi"]), dtype=dtype,
                                           laws=laws_of(sv), **kw, **more)


def _pour(run: Run):
    """The poured column: (state, config, params with dt resolved, set-up)."""
    sv = run.sv
    R, H = 0.5 * sv["tube_diameter"], sv["fill_height"]
    n = sv["n_particles"] or int(1.15 * packing.estimate_count(math.pi * R * R * H, "river_sand", scale=sv["size_scale"]))
    run.check_memory(n)
    x, r = packing.loose_column(n, R, "river_sand", seed=run.seed, scale=sv["size_scale"])
    rmax = float(r.max())
    top = float(x[:, 2].max()) + 4 * rmax
    half = 0.5 * sv["plate_size"]
    setup = {"tube_length": top, "box_lo": [-half, -half, -2 * rmax], "box_hi": [half, half, top + H + 4 * rmax]}
    state, config = _maker(sv, setup, run.dtype)(x, r)
    return state, config, resolve_params(run.params, r), setup


def _filling(run: Run, params, n_poured: int, setup) -> list[Phase]:
    """settle (total energy below rest, after 10 ms) and relax (after levelling at the fill height)."""
    sv, dt = run.sv, float(params.dt)
    rest = sv["rest_ke_per_grain"] * n_poured

    def level(run_, state, config):
        xs, rs = np.asarray(state.position), np.asarray(state.radius)
        keep = (xs[:, 2] + rs <= sv["fill_height"]) & np.asarray(state.active)
        if keep.sum() < 10:
            raise ValueError(f"Only {int(keep.sum())} grains below fill_height = {sv['fill_height']} m: pour more "
                             f"(n_particles)")
        idx = subset_index(keep)
        # The levelled column starts a new clock (step 0), its grains keep their motion and contacts.
        new, config = _maker(sv, setup, run.dtype)(xs[idx], rs[idx], velocity=np.asarray(state.velocity)[idx],
                                                   angular_velocity=np.asarray(state.angular_velocity)[idx])
        return carry_history(state, new, idx, walls=False), config

    settled = lambda s: float(kinetic_energy(s, params)) < rest and float(s.time) > 0.01
    return [Phase("settle", int(sv["prep_time"] / dt), FILL_CHUNK, stop_when=settled),
            Phase("relax", int(sv["relax_time"] / dt), FILL_CHUNK, start=level)]


def t_clear(sv, rmax: float) -> float:
    """Time for the tube's rim to clear the fill plus a grain diameter [s]."""
    return (sv["fill_height"] + 2 * rmax) / sv["lift_speed"]


def _start_lift(state, lift_speed):
    w = state.walls
    return state.replace(walls=dataclasses.replace(w, cyl_velocity=jnp.zeros_like(w.cyl_velocity).at[..., 2].set(lift_speed)))


# Fields of the scenario that do not change the filled column (the lift's and the output's).
_LIFT_ONLY = ("lift_speed", "max_time", "output_interval", "profile_bin")
COLUMN_CACHE_VERSION = 1  # raise when the filling changes, so that no stale column is read


def build(scale="small", seed=0, dtype="float32", progress=True, cache=False, **overrides):
    """Fill, settle, level and re-settle the tube (no output). Returns (state, config, params, sv).

    cache: read the levelled column from $JAXDEM_CACHE (`experiment.cached`) if it holds one made
    with the same inputs (scenario fields except the lift's, Params, seed, dtype), else build it and
    store it there. A cached column is restored like a checkpoint: the same grains, velocities,
    spins and contact history, the neighbour lists rebuilt from the positions."""
    from .. import checkpoint
    from ..experiment import cached

    run = Run("slump", FIELDS, None, scale=scale, seed=seed, dtype=dtype, progress=progress, overrides=overrides)
    made = {}

    def compute():
        state, config, params, setup = _pour(run)
        poured = state.n
        state, config, _ = run.phases(state, config, params, _filling(run, params, poured, setup), meta={})
        made.update(state=state, config=config, params=params)
        return checkpoint.state_arrays(state), {"setup": setup, "time_step_s": float(params.dt), "poured": poured}

    key = {"sv": {k: v for k, v in run.sv.items() if k not in _LIFT_ONLY}, "params": run.params.to_dict(),
           "seed": run.seed, "dtype": dtype, "version": COLUMN_CACHE_VERSION}
    arrays, info = cached("slump-column", key, compute, cache)
    if made:
        return made["state"], made["config"], made["params"], run.sv
    x, r = arrays["position"], arrays["radius"]
    template, config = _maker(run.sv, info["setup"], dtype)(x, r, wall_overlap_tolerance=math.inf)
    state, config = checkpoint.restore_state(template, arrays, config)
    params = resolve_params(run.params.replace(dt=jnp.asarray(info["time_step_s"], run.params.dt.dtype)), r)
    return state, config, params, run.sv


def run_slump(out: str, scale: str = "small", seed: int = 0, dtype: str = "float32", progress: bool = True,
              resume: bool = False, overwrite: bool = False, **overrides) -> dict:
    """Run the slump test and write the output contract into `out`; returns the summary.

    `out/checkpoint.npz` holds the complete state after every chunk of every phase (atomically).
    `resume=True` continues from it: the same call, with a larger `max_time` or another
    `rest_ke_per_grain` if wanted (any other change is refused, naming the field); the trajectory
    (written from the lift on) is continued in place. `overwrite`: replace an earlier run in `out`."""
    run = Run("slump", FIELDS, out, scale=scale, seed=seed, dtype=dtype, progress=progress, resume=resume,
              overwrite=overwrite, may_change=MAY_CHANGE_ON_RESUME, overrides=overrides)
    sv = run.sv
    if run.resume:
        setup = run.saved["setup"]
        params = resolve_params(run.params.replace(dt=jnp.asarray(run.saved["time_step_s"], run.params.dt.dtype)),
                                run.saved_arrays[0]["radius"])
        run.check_resume(run.identity(params))
        state, config, n_poured = None, None, int(run.saved["poured"])
    else:
        state, config, params, setup = _pour(run)
        n_poured = state.n
    run.prepare_out()
    dt = float(params.dt)
    ke_fn = lambda s: kinetic_energy(s, params)
    rest_fn = lambda s: float(translational_kinetic_energy(s, params))
    traj = Trajectories(run, [run.path("trajectory.h5")], params, {"scenario": "slump", "scenario_parameters": sv},
                        ke_fn, phase="lift")

    def lift(run_, s, cfg):
        s = _start_lift(s, sv["lift_speed"])
        traj.append(s)
        return s, cfg

    def done(s):
        return (float(s.time) - run.phase_start_time > t_clear(sv, float(jnp.max(s.radius)))
                and rest_fn(s) < sv["rest_ke_per_grain"] * s.n)

    phases = _filling(run, params, n_poured, setup) + [
        Phase("lift", int(math.ceil(sv["max_time"] / dt)), max(1, int(round(sv["output_interval"] / dt))),
              start=lift, stop_when=done, on_chunk=traj.append)]
    meta = {**run.identity(params), "setup": setup, "time_step_s": dt, "poured": n_poured}
    with traj:
        state, config, info = run.phases(state, config, params, phases, meta=meta,
                                         make=lambda _phase, x, r: _maker(sv, setup, dtype)(
                                             x, r, wall_overlap_tolerance=math.inf))
    x, r, act = np.asarray(state.position), np.asarray(state.radius), np.asarray(state.active)
    obs = observe(state, sv)
    t0 = run.phase_start_time
    summary = {
        **run.header(), "particle_count": state.n, "time_step_s": dt, "steps": int(state.step) - run.phase_start_step,
        "simulated_time_s": float(state.time) - t0,
        "resumed_from_time_s": None if run.resumed_at is None or run.saved.get("phase") != "lift" else run.resumed_at - t0,
        "parameters": params.to_dict(config.laws), "scenario_parameters": sv, **obs,
        "kinetic_energy_J": float(ke_fn(state)), "translational_kinetic_energy_J": rest_fn(state),
        "at_rest": bool(rest_fn(state) < sv["rest_ke_per_grain"] * state.n),
        # A softened grain (youngs_modulus) is a fair stand-in only while the overlaps stay small.
        "max_overlap_over_smaller_radius": measure.max_overlap_ratio(x, r, state.pairs.i, state.pairs.j, act),
        "tube_cleared": bool(float(state.time) - t0 > t_clear(sv, float(r.max()))),
        "lost_particles": info["lift"]["lost_particles"],
        "target": {"pile_height_mm": 7.0, "angle_of_repose_deg": 21.3, "angle_sd_deg": 0.9},
        "ls_dyna": {"pile_height_mm": 7.2, "angle_of_repose_deg": 23.1},
        "wall_time_s": run.elapsed(), "particle_steps_per_s": info["lift"]["particle_steps_per_s"],
    }
    hist = pile_history(run.path("trajectory.h5"))
    # At rest by the energy rule, a pile can still be spreading slowly (grains gliding on the plate).
    summary["footprint_growth_mm_per_s"] = hist["footprint_growth_mm_per_s"]
    summary["history"] = hist
    side_view_png(run.path("side_view.png"), x, r, act,
                  title=f"slump: H = {obs['pile_height_mm']:.2f} mm, angle = {obs['angle_of_repose_deg']:.1f} deg")
    _profile_png(run.path("profile.png"), obs)
    return run.finish(summary)


def observe(state, sv) -> dict:
    """The pile's measures (host): H [mm] (top of the central disc), angle of repose [deg] (flank
    fit between 0.2 and 0.8 of the top) and its window, the same fit above a one-grain apron, the
    equal-volume cone angle, base, base angle, profile exponent and the radial profile [mm]."""
    x, r, act = np.asarray(state.position), np.asarray(state.radius), np.asarray(state.active)
    c, h = measure.radial_profile(x, r, act, bin_width=sv["profile_bin"])
    angle, window = measure.angle_of_repose(c, h)
    angle_mono, window_mono = measure.angle_of_repose(c, h, min_height=measure.monolayer_height(r))
    H = measure.pile_height(x, r, act, centre_radius=max(1.0e-3, 2 * float(r.max())))
    v_fill = math.pi * (0.5 * sv["tube_diameter"]) ** 2 * sv["fill_height"]
    return {"pile_height_mm": H * 1e3, "angle_of_repose_deg": angle, "flank_window_mm": [window[0] * 1e3, window[1] * 1e3],
            "angle_above_monolayer_deg": angle_mono,
            "flank_window_above_monolayer_mm": [window_mono[0] * 1e3, window_mono[1] * 1e3],
            "fill_volume_cone_angle_deg": measure.equal_volume_cone_angle(H, v_fill),
            **measure.pile_shape(x, r, act, H, v_fill),
            "radial_profile_mm": {"r": (c * 1e3).tolist(), "height": [None if not np.isfinite(v) else v * 1e3 for v in h]}}


def pile_history(trajectory_path: str, tail_s: float = 0.02) -> dict:
    """The pile's measures at every frame of a slump trajectory (host).

    A pile whose height has stopped changing may still be spreading: grains that glide on the
    plate move the base, and with it the base angle atan(H / R99), long after H is fixed. This is
    the record that tells the two apart.

    Args:
      trajectory_path: `trajectory.h5` of a slump run (its frames start when the lift starts).
      tail_s: window [s] at the end over which the base's spreading rate is taken.

    Returns:
      {"time_s": time since the lift started [s], "pile_height_mm": H [mm] (as `observe`),
       "footprint_radius_mm": R99 [mm], "base_angle_deg": atan(H / R99) [deg],
       "kinetic_energy_J": total kinetic energy [J], "footprint_growth_mm_per_s": the slope of R99
       over the last `tail_s` [mm/s] (NaN with fewer than two frames there)}; lists of floats.
    """
    from ..io import read_trajectory

    if not (math.isfinite(tail_s) and tail_s > 0):
        raise ValueError(f"pile_history: tail_s = {tail_s} [s] must be > 0")
    tr = read_trajectory(trajectory_path)
    t = np.asarray(tr["time"], float)
    t = t - t[0]
    H, R = [], []
    for x, r, act in zip(tr["position"], tr["radius"], tr["active"]):
        act = np.asarray(act, bool)
        H.append(measure.pile_height(x, r, act, centre_radius=max(1.0e-3, 2 * float(np.max(r)))))
        R.append(measure.footprint_radius(x, r, act))
    H, R = np.asarray(H), np.asarray(R)
    tail = t >= t[-1] - tail_s * (1 + 1e-9)
    growth = float(np.polyfit(t[tail], R[tail] * 1e3, 1)[0]) if tail.sum() >= 2 else math.nan
    return {"time_s": t.tolist(), "pile_height_mm": (H * 1e3).tolist(), "footprint_radius_mm": (R * 1e3).tolist(),
            "base_angle_deg": np.degrees(np.arctan2(H, R)).tolist(),
            "kinetic_energy_J": np.asarray(tr["kinetic_energy"], float).tolist(), "footprint_growth_mm_per_s": growth}


def measure_hard(state, sv, params=None) -> dict:
    """H [mm], flank angle [deg] and window [mm], base and profile exponent (host; calibration).
    With the run's `params` also the mean translational kinetic energy per active grain [J]
    (`simulate.translational_kinetic_energy`) and `at_rest`: whether it is below the scenario's
    `rest_ke_per_grain`."""
    o = observe(state, sv)
    out = {k: o[k] for k in ("pile_height_mm", "angle_of_repose_deg", "flank_window_mm", "footprint_radius_mm",
                             "base_angle_deg", "profile_exponent")}
    if params is not None:
        n = max(1, int(np.asarray(state.active).sum()))
        ke = float(translational_kinetic_energy(state, params)) / n
        out.update(translational_ke_per_grain_J=ke, at_rest=bool(ke < sv["rest_ke_per_grain"]))
    return out


def _profile_png(path, obs):
    from ..experiment import figure

    fig, ax = figure(figsize=(6, 3), dpi=120)
    p, w = obs["radial_profile_mm"], obs["flank_window_mm"]
    ax.plot(p["r"], [np.nan if v is None else v for v in p["height"]], "o-", ms=3)
    ax.axvspan(w[0], w[1], alpha=0.2, label=f"flank fit: {obs['angle_of_repose_deg']:.1f} deg")
    ax.set_xlabel("radius [mm]"); ax.set_ylabel("surface height [mm]"); ax.legend()
    fig.tight_layout(); fig.savefig(path)
