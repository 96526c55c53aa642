"""Split Hopkinson pressure bar (Flores-Johnson et al. 2016, section 4.3; docs/scenarios.md, "SHPB").

A sand specimen (Quikrete #1961, 19 mm x 9.3 mm at full scale) sits between two steel bars inside
a polyolefin sleeve (FEM hexahedra, `jaxdem.hopkinson`). A trapezoidal stress pulse is applied to
the free end of the incident bar; strain gauges on both bars and the bar-face forces give the
specimen's stress-strain curve (1-, 2-, 3-wave analysis and direct, `jaxdem.shpb_analysis`).

Gravity is off (the lab bar is horizontal and 1 g is negligible against 100 MPa). The paper gives
neither bar lengths nor the sleeve thickness: the defaults (3.0 m and 2.5 m bars, gauges 1.5 m
before and 0.5 m after the specimen, 0.5 mm sleeve) keep the incident and reflected waves apart at
the gauge for the 500 us pulse (2 x 1.5 m / 5189 m/s = 578 us) and end reflections out of the record.

Preparation (DEM only, rigid walls, cached): grains on a loose lattice in the sleeve's inscribed
cylinder are compacted frictionless by a piston down to L_s, relaxed, and unloaded below
`prep_stress`; the FEM bodies then replace the rigid walls. Phases of the test: FEM only while the
wave runs along the incident bar, then grains and nodes together from shortly before it reaches
the specimen.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from .. import fem, hopkinson, measure, packing, shpb_analysis
from ..contact.capillary import vol_from_saturation
from ..coupling import CoupledState, grow_coupled, make_coupling
from ..experiment import Field, Run, Trajectories, cached, check_memory, law_fields, laws_of, nonnegative, positive
from ..loop import Stepper, run_chunks
from ..params import MATERIALS
from ..simulate import grow_capacity, kinetic_energy, resolve_params, run
from ..state import SKIN_FACTOR, make_state
from ..walls import make_walls

FIELDS = {
    "specimen_diameter": positive(19.0e-3, 19.0e-3, "m", "specimen (= bar = sleeve inner) diameter"),
    "specimen_length": positive(9.3e-3, 9.3e-3, "m", "specimen length between the bar faces"),
    "size_scale": positive(3.0, 1.0, "-", "factor on every grain diameter (Quikrete #1961, Table 4)"),
    "n_particles": nonnegative(0, 0, "-", "grains; 0 = from packing_fraction (the paper's 19,770 need 0.678)"),
    "packing_fraction": Field(0.58, 0.58, "-", "solid fraction aimed at when n_particles = 0", lo=0, hi=1,
                              lo_open=True, hi_open=True),
    "saturation": Field(0.0, 0.0, "-", "water saturation S (0 = dry; eqs. 14-15 give VOL)", lo=0, hi=1, hi_open=True),
    "coordination": nonnegative(0.0, 0.0, "-", "nc for eq. (15); 0 = measured on the specimen"),
    "incident_bar_length": positive(3.0, 3.0, "m", "length of the incident bar"),
    "transmitted_bar_length": positive(2.5, 2.5, "m", "length of the transmitted bar"),
    "bar_elements": positive(13447, 13447, "-", "hexahedra per bar (paper: 13,447)"),
    "incident_gauge_distance": positive(1.5, 1.5, "m", "strain gauge distance before the specimen face"),
    "transmitted_gauge_distance": positive(0.5, 0.5, "m", "strain gauge distance after the specimen face"),
    "tube_thickness": positive(0.5e-3, 0.5e-3, "m", "polyolefin sleeve wall thickness (not in the paper)"),
    "tube_overlap": nonnegative(5.0e-3, 5.0e-3, "m", "sleeve length over each bar end"),
    "tube_radial": positive(1, 4, "-", "sleeve elements through the wall"),
    "tube_circ": positive(48, 96, "-", "sleeve elements around (4 x 96 x 120 = paper's 46,080)"),
    "tube_axial": positive(16, 120, "-", "sleeve elements along"),
    "pulse_peak": positive(100e6, 100e6, "Pa", "incident stress pulse peak"),
    "pulse_rise": positive(100e-6, 100e-6, "s", "pulse rise time"),
    "pulse_plateau": nonnegative(300e-6, 300e-6, "s", "pulse plateau time"),
    "pulse_fall": positive(100e-6, 100e-6, "s", "pulse fall time"),
    "prep_speed": positive(5.0, 5.0, "m/s", "piston speed of the frictionless compaction"),
    "prep_relax_time": nonnegative(0.3e-3, 0.3e-3, "s", "relaxation after the compaction"),
    "prep_stiffness_factor": positive(0.1, 0.1, "-", "NORMK factor during the compaction (softer: larger dt)"),
    "prep_stress": nonnegative(20e3, 20e3, "Pa", "the piston backs off until the specimen's axial stress is below this"),
    "prep_jam_stress": positive(0.2e6, 0.2e6, "Pa", "the compaction stops early when the piston stress exceeds this"),
    "end_time": nonnegative(0.0, 0.0, "s", "simulated time; 0 = until the reflected wave has passed the gauge"),
    "frame_interval": positive(50e-6, 50e-6, "s", "simulated time between trajectory frames"),
    "fem_time_step_factor": Field(0.8, 0.8, "-", "safety factor on the FEM stable time step", lo=0, hi=1,
                                  lo_open=True),
    "wall_skin_factor": Field(4.0, 4.0, "-", "Verlet skin of the grain-face entries in grain skins (the soft "
                              "sleeve's faces ring by tens of micrometres; 1 = the grains' skin)", lo=1),
    **law_fields("in the impact (the specimen is prepared frictionless)"),
}
PRECISION = "float32"  # an impact: overlaps are large
_PREP_KEYS = ("specimen_diameter", "specimen_length", "size_scale", "n_particles", "packing_fraction", "tube_circ",
              "prep_speed", "prep_relax_time", "prep_stress", "prep_jam_stress", "prep_stiffness_factor")


def prepare_specimen(sv, params, dtype="float32", seed=0, progress=True, cache=True):
    """The compacted specimen: (positions [m] (N, 3), radii [m] (N,), preparation info), cached in
    $JAXDEM_CACHE by the specimen fields, grain elasticity, seed and dtype (the four cases share it)."""
    key = {**{k: sv[k] for k in _PREP_KEYS}, "seed": seed, "dtype": dtype, "version": 2,
           "params": {k: v for k, v in params.to_dict().items() if k in ("density", "youngs_modulus", "poisson_ratio",
                                                                        "NDAMP", "TDAMP", "NORMK", "SHEARK", "TSSFAC")}}
    a, info = cached("shpb-specimen", key, lambda: _prepare_specimen(sv, params, dtype, seed, progress), cache)
    return a["position"], a["radius"], info


def _prepare_specimen(sv, params, dtype, seed, progress):
    R, L = 0.5 * sv["specimen_diameter"], sv["specimen_length"]
    Rc = R * math.cos(math.pi / sv["tube_circ"])  # the sleeve's inner polygon: grains inside its incircle
    n = sv["n_particles"] or packing.estimate_count(math.pi * Rc * Rc * L, "quikrete_1961",
                                                    packing_fraction=sv["packing_fraction"], scale=sv["size_scale"])
    check_memory(n, dtype)
    x, r = packing.loose_column(n, Rc, "quikrete_1961", seed=seed, scale=sv["size_scale"])
    rmax = float(r.max())
    top = float((x[:, 2] + r).max()) + 0.05 * rmax
    v = sv["prep_speed"]
    walls = make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, 1)),
                               dict(point=(0, 0, top), normal=(0, 0, -1), velocity=(0, 0, -v))],
                       cylinders=[dict(base=(0, 0, -rmax), axis=(0, 0, 1), radius=Rc, length=top + 2 * rmax)])
    m = R + 4 * rmax
    state, config = make_state(x, r, walls=walls, box_lo=(-m, -m, -2 * rmax), box_hi=(m, m, top + 2 * rmax), dtype=dtype)
    # Sized for the compacted specimen up front: each regrowth recompiles.
    state, config = grow_capacity(state, config, factor=3.0)
    # Frictionless, no gravity, softer contacts (a larger time step): the densest packing the piston
    # reaches; the geometry of a frictionless packing unloaded to prep_stress hardly depends on stiffness.
    p = resolve_params(params.replace(fric=0.0, frics=0.0, fricd=0.0, fricr=0.0, gravity=(0.0, 0.0, 0.0),
                                      NORMK=float(params.NORMK) * sv["prep_stiffness_factor"], dt=float("nan")), r)
    dt = float(p.dt)
    area = math.pi * Rc * Rc
    stress = lambda s_: float(s_.wall_force[1, 2]) / area  # axial stress on the piston [Pa]

    def piston(state, vz, at=None):
        w = state.walls
        pp = w.plane_point if at is None else w.plane_point.at[1, 2].set(at)
        return state.replace(walls=dataclasses.replace(w, plane_point=pp, plane_velocity=w.plane_velocity.at[1, 2].set(vz)))

    infos = []
    # 1. Compaction down to L_s, or until the specimen jams (the piston stress far above rho v^2).
    state, config, i = run(state, p, config, int(math.ceil((top - L) / v / dt)), chunk=200, progress=progress,
                           label="shpb: compact", stop_when=lambda s_: stress(s_) > sv["prep_jam_stress"])
    infos.append(i)
    state = piston(state, 0.0, at=max(L, float(state.walls.plane_point[1, 2])))
    state, config, i = run(state, p, config, int(math.ceil(sv["prep_relax_time"] / dt)), chunk=2000,
                           progress=progress, label="shpb: relax")
    infos.append(i)
    # The real stiffness while the piston still holds the specimen: the soft compaction's overlaps
    # are pushed out here instead of kicking the bars at the start of the test.
    p = resolve_params(p.replace(NORMK=float(params.NORMK), dt=float("nan")), r)
    dt = float(p.dt)
    state, config, i = run(state, p, config, int(math.ceil(sv["prep_relax_time"] / dt)), chunk=2000,
                           progress=progress, label="shpb: relax (real stiffness)")
    infos.append(i)
    # 2. Back off slowly below `prep_stress`: the specimen length is where the piston then is.
    if stress(state) > sv["prep_stress"]:
        vb = 0.02 * v
        state, config, i = run(piston(state, vb), p, config, int(math.ceil(0.3 * L / vb / dt)), chunk=200,
                               progress=progress, label="shpb: unload", stop_when=lambda s_: stress(s_) < sv["prep_stress"])
        infos.append(i)
        state = piston(state, 0.0)
    L_actual = float(state.walls.plane_point[1, 2])
    xs, rs = np.asarray(state.position), np.asarray(state.radius)
    solid = float(np.sum(4.0 / 3.0 * np.pi * rs**3))
    info = {"particle_count": int(n), "specimen_length_m": L_actual,
            "packing_fraction": solid / (math.pi * R * R * L_actual),
            "porosity": 1.0 - solid / (math.pi * R * R * L_actual),
            "coordination_number_measured": measure.coordination_number(xs, rs, state.pairs.i, state.pairs.j),
            "prep_steps": sum(i["steps"] for i in infos), "prep_regrows": sum(i["regrows"] for i in infos),
            "prep_wall_time_s": sum(i["wall_time_s"] for i in infos),
            "max_overlap_ratio_after_prep": measure.max_overlap_ratio(state.position, state.radius, state.pairs.i,
                                                                      state.pairs.j),
            "axial_stress_after_prep_Pa": stress(state)}
    return {"position": np.asarray(state.position, float), "radius": np.asarray(state.radius, float)}, info


def setup(scale: str = "small", seed: int = 0, dtype: str = "float32", progress: bool = True, out: str | None = None,
          overwrite: bool = False, **overrides):
    """The prepared specimen in the coupled bars-sleeve system (no output written): a namespace with
    cs (CoupledState), params, p_fem (the FEM-only time step), coupling, config, probes,
    n_surfaces, sv, prep and fem info, c0 [m/s], t_arrive, t_dem, t_end, duration [s], R, L [m],
    vol, nc, wet, dt, dt_dem, dt_fem [s], surfaces, and the `Run` (`run`, writing into `out`)."""
    import types

    runner = Run("shpb", FIELDS, out, scale=scale, seed=seed, dtype=dtype, progress=progress, overwrite=overwrite,
                 overrides={**overrides, "gravity": (0.0, 0.0, 0.0)})
    sv = runner.sv
    for k in ("incident", "transmitted"):
        if not sv[f"{k}_gauge_distance"] < sv[f"{k}_bar_length"]:
            raise ValueError(f"Scenario field '{k}_gauge_distance' = {sv[f'{k}_gauge_distance']} [m] must lie inside "
                             f"the {k} bar (0, {sv[f'{k}_bar_length']})")
    jdt = jnp.float32 if dtype == "float32" else jnp.float64
    base = runner.params
    xs, rs, prep = prepare_specimen(sv, base, dtype, seed, progress)
    R = 0.5 * sv["specimen_diameter"]
    # The bars are placed at the prepared specimen's faces (its length after the piston backed off).
    sv = {**sv, "specimen_length": prep["specimen_length_m"]}
    L = sv["specimen_length"]
    mesh, surfaces, fem_info = hopkinson.build_fem(sv, jdt)
    names = list(surfaces)
    quads = np.concatenate([surfaces[k] for k in names])
    surf_id = np.concatenate([np.full(2 * len(surfaces[k]), s, np.int32) for s, k in enumerate(names)])
    model = fem.make_model(mesh, dtype=jdt)
    material = fem.named_material("steel", "polyolefin", dtype=jdt)
    pressure = fem.face_nodal_forces(model, mesh.face_sets["incident/end0"], 1.0)  # N per Pa
    tpulse = np.array([0.0, sv["pulse_rise"], sv["pulse_rise"] + sv["pulse_plateau"],
                       sv["pulse_rise"] + sv["pulse_plateau"] + sv["pulse_fall"]])
    coupling, tri = make_coupling(model, material, quads, load_pattern=np.asarray(pressure), load_times=tpulse,
                                  load_values=[0.0, sv["pulse_peak"], sv["pulse_peak"], 0.0], dtype=jdt)
    # Wet specimen: bridges from eqs. (13)-(15) on the prepared packing.
    wet = sv["saturation"] > 0
    vol, nc, params = None, sv["coordination"] or prep["coordination_number_measured"], base
    if wet:
        vol = vol_from_saturation(sv["saturation"], prep["porosity"], nc, float(rs.mean()), math.pi * R * R * L, len(rs))
        if not 0 < vol <= 1:
            raise ValueError(f"Saturation {sv['saturation']} gives VOL = {vol:.3g}, outside (0, 1] (eq. 13), with the "
                             f"coordination number nc = {nc:.3g} measured on this specimen; set 'coordination' "
                             f"(the paper's worked example uses 5.5)")
        params = base.replace(VOL=vol)
    walls = make_walls(triangles=mesh.nodes[tri], triangle_surface=surf_id)
    m, ov = 2.0 * R, sv["tube_overlap"]  # room for grains pushing the soft sleeve outwards
    skin = SKIN_FACTOR * float(rs.max())
    dem, config = make_state(xs, rs, walls=walls, box_lo=(-m, -m, -ov), box_hi=(m, m, L + ov), dtype=dtype,
                             laws=laws_of(sv, capillary="lsdyna" if wet else "none"), params=params if wet else None,
                             wall_overlap_tolerance=0.5, skin=skin, wall_skin=sv["wall_skin_factor"] * skin)
    params = resolve_params(params, dem.radius)
    config.check_params(params)
    dt_dem = float(params.dt)
    dt_fem = sv["fem_time_step_factor"] * fem.stable_time_step(model, material)
    dt = min(dt_dem, dt_fem)
    params = params.replace(dt=dt)
    steel = MATERIALS["steel"]
    c0 = float(fem.bar_wave_speed(steel.youngs_modulus, steel.density))
    LI, dI, dT = sv["incident_bar_length"], sv["incident_gauge_distance"], sv["transmitted_gauge_distance"]
    duration = float(tpulse[-1])
    t_arrive = LI / c0  # incident front at the specimen face
    idx_i, w_i = hopkinson.gauge_data(model, mesh, -dI)
    idx_t, w_t = hopkinson.gauge_data(model, mesh, L + dT)
    probes = hopkinson.Probes(gauge_i_elems=jnp.asarray(idx_i), gauge_i_w=jnp.asarray(w_i, jdt),
                              gauge_t_elems=jnp.asarray(idx_t), gauge_t_w=jnp.asarray(w_t, jdt),
                              front_nodes=jnp.asarray(mesh.node_sets["incident/end1"]),
                              back_nodes=jnp.asarray(mesh.node_sets["transmitted/end0"]),
                              tri_surface=jnp.asarray(surf_id))
    return types.SimpleNamespace(cs=CoupledState(dem=dem, fem=fem.make_fem_state(model)), params=params,
                                 p_fem=params.replace(dt=min(dt_fem, 20 * dt)), coupling=coupling, config=config,
                                 probes=probes, n_surfaces=len(names), sv=sv, prep=prep, fem_info=fem_info, c0=c0,
                                 t_arrive=t_arrive, t_dem=max(0.0, t_arrive - 20e-6),
                                 t_end=sv["end_time"] or (LI + dI) / c0 + duration + 50e-6, duration=duration, R=R,
                                 L=L, vol=vol, nc=nc, wet=wet, dt=dt, dt_dem=dt_dem, dt_fem=dt_fem, surfaces=names,
                                 run=runner)


def record(su, cs, params, n_steps: int, dem_active: bool = True):
    """Advance `n_steps` and return (state, per-step records (n, 7): time [s] then `PROBE_NAMES`)."""
    return hopkinson.record(cs, params, su.coupling, su.config, su.probes, n_steps, dem_active, su.n_surfaces)


PROBE_NAMES = hopkinson.PROBE_NAMES


def run_shpb(out: str, scale: str = "small", seed: int = 0, dtype: str = "float32", progress: bool = True,
             overwrite: bool = False, **overrides) -> dict:
    """Run the SHPB test and write the output contract into `out` (`overwrite`: replace an earlier
    run there); returns the summary."""
    su = setup(scale, seed, dtype, progress, out=out, overwrite=overwrite, **overrides)
    runner, sv, params, config, cs = su.run, su.sv, su.params, su.config, su.cs
    runner.prepare_out()
    # Phase 1: FEM only, at the FEM's own time step, until shortly before the wave reaches the specimen.
    n1 = int(su.t_dem / float(su.p_fem.dt))
    records = []
    if n1:
        cs, rec = record(su, cs, su.p_fem, n1, False)
        records.append(np.asarray(rec))
    signals_path = runner.path("signals.csv")
    with open(signals_path, "w") as f:
        f.write("time_s," + ",".join(PROBE_NAMES) + "\n")
        for rec in records:
            np.savetxt(f, rec, delimiter=",", fmt="%.9e")
    # Phase 2: grains and nodes together, in chunks (frames, progress, overflow re-runs).
    chunk = max(1, int(round(sv["frame_interval"] / su.dt)))
    n2 = int(math.ceil((su.t_end - float(cs.time)) / su.dt / chunk)) * chunk
    snapshots, want_snap, pending = {}, [su.t_arrive + d for d in (0.0, 250e-6, 500e-6)], []
    runner.config = config
    with Trajectories(runner, [runner.path("trajectory.h5")], params, {"scenario": "shpb", "scenario_parameters": sv},
                      lambda s: kinetic_energy(s, params)) as w:
        w.append(cs.dem)

        def advance(s, c, k):
            s2, rec = hopkinson.record(s, params, su.coupling, c, su.probes, chunk, True, su.n_surfaces)
            pending[:] = [np.asarray(rec)]
            return s2

        def on_chunk(s):
            records.append(pending.pop())
            with open(signals_path, "a") as f:
                np.savetxt(f, records[-1], delimiter=",", fmt="%.9e")
            w.append(s.dem)
            for k, ts in enumerate(want_snap):
                if k not in snapshots and float(s.time) >= ts:
                    snapshots[k] = (float(s.time), np.asarray(s.dem.position), np.asarray(s.dem.active))

        cs, config, info = run_chunks(cs, config, n2, chunk, Stepper(advance=advance, grow=grow_coupled, n_particles=cs.n),
                                      on_chunk=on_chunk, progress=progress, label=f"shpb {scale}")
    rec = np.concatenate(records)
    steel = MATERIALS["steel"]
    a = shpb_analysis.analyse_record(rec[:, 0], dict(zip(PROBE_NAMES, rec[:, 1:].T)), c0=su.c0,
                                     bar_youngs_modulus=steel.youngs_modulus, bar_density=steel.density,
                                     incident_bar_length=sv["incident_bar_length"],
                                     incident_gauge_distance=sv["incident_gauge_distance"],
                                     transmitted_gauge_distance=sv["transmitted_gauge_distance"],
                                     pulse_duration=su.duration, specimen_length=su.L, specimen_radius=su.R)
    peaks = a["peaks"]
    label = "dry" if not su.wet else f"S = {sv['saturation']:.0%}"
    shpb_analysis.stress_strain_png(runner.path("stress_strain.png"), a["curves"],
                                    title=f"SHPB {label}, fricr = {float(params.fricr):g} ({scale} scale, {cs.n} grains)")
    sig = dict(zip(PROBE_NAMES, rec[:, 1:].T))
    shpb_analysis.gauge_png(runner.path("gauges.png"), rec[:, 0], {"incident bar": sig["gauge_incident"],
                                                                   "transmitted bar": sig["gauge_transmitted"]})
    hopkinson.deformed_png(runner.path("deformed_specimen.png"), snapshots, np.asarray(cs.dem.radius), su.t_arrive,
                           su.R, su.L, sv["tube_overlap"])
    rho = np.hypot(*np.asarray(cs.dem.position)[:, :2].T)
    sp = a["specimen_peaks"]
    sp3, spd = sp["3-wave"], sp["direct (mean of faces)"]
    nan_none = lambda v: None if not math.isfinite(v) else v
    summary = {
        **runner.header(), "particle_count": cs.n, "time_step_s": su.dt, "time_step_dem_default_s": su.dt_dem,
        "time_step_fem_stable_s": su.dt_fem / sv["fem_time_step_factor"], "parameters": params.to_dict(config.laws),
        "scenario_parameters": sv, "specimen": su.prep, "fem": su.fem_info, "saturation": sv["saturation"],
        "VOL": su.vol, "coordination_number_used": su.nc if su.wet else None, "bar_wave_speed_m_per_s": su.c0,
        # The specimen's peak: the bar faces' mean stress against the gap strain (exact in a
        # simulation, no wave separation), from peak_min_strain on. The gauge-based 3-wave estimate
        # carries the first-contact spike and its decay over the first percent of strain.
        "peak_stress_MPa": nan_none(spd["stress"] / 1e6), "strain_at_peak": nan_none(spd["strain"]),
        "peak_stress_direct_MPa": nan_none(spd["stress"] / 1e6), "strain_at_peak_direct": nan_none(spd["strain"]),
        "peak_stress_3wave_MPa": nan_none(sp3["stress"] / 1e6), "strain_at_peak_3wave": nan_none(sp3["strain"]),
        "transient_peak_MPa": nan_none(sp3["transient_stress"] / 1e6),
        "peak_min_strain": shpb_analysis.TRANSIENT_STRAIN,
        "specimen_peaks_MPa": {k: {"stress_MPa": nan_none(v["stress"] / 1e6), "strain": nan_none(v["strain"])}
                               for k, v in sp.items()},
        "peaks_MPa": {k: {"stress_MPa": v[0] / 1e6, "strain": v[1]} for k, v in peaks.items()},
        "equilibrium_ratio_mean_abs_loading": a["equilibrium_mean_abs_loading"],
        "max_strain_rate_3wave_per_s": float(np.nanmax(a["analysis"]["strain_rate_3wave"])),
        "steps": n1 + info["steps"], "fem_only_steps": n1, "coupled_steps": info["steps"],
        "lost_particles": info["lost_particles"], "grains_outside_sleeve_radius": int(np.sum(rho > su.R)),
        "max_grain_radial_position_mm": float(rho.max() * 1e3),
        "wall_time_s": runner.elapsed(), "particle_steps_per_s": info["particle_steps_per_s"],
        "paper": "Fig. 10 (no table): fricr 0.3 slightly stiffer than 0.1; fricr 0.01 softer with a lower peak; "
                 "S = 20 % close to dry",
    }
    return runner.finish(summary)
