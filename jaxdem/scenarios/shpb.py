"""Split Hopkinson pressure bar (Flores-Johnson et al. 2016, section 4.3; spec SCENARIOS, PHYSICS 6-8).

A sand specimen (Quikrete #1961, 19 mm x 9.3 mm at full scale) sits between two steel bars
(FEM hexahedra) inside a polyolefin sleeve (FEM hexahedra). A trapezoidal stress pulse is applied
to the free end of the incident bar; virtual strain gauges on both bars and the bar-face
interface forces give the specimen's stress-strain curve (1-, 2-, 3-wave analysis and direct).

Geometry (bar axis = z, gravity off: the lab bar is horizontal and 1 g is negligible against
100 MPa): incident bar z in [-L_I, 0], specimen z in [0, L_s], transmitted bar z in
[L_s, L_s + L_T], sleeve r in [R, R + t] over z in [-overlap, L_s + overlap]. The paper gives
neither bar lengths nor the sleeve thickness; our defaults (3.0 m and 2.5 m bars, gauges 1.5 m
before and 0.5 m after the specimen, 0.5 mm sleeve) keep the incident and reflected waves apart
at the gauge for the 500 us pulse (2 x 1.5 m / 5189 m/s = 578 us) and keep end reflections out of
the record.

Specimen preparation (DEM only, rigid walls): grains on a loose lattice in the sleeve's inner
cylinder are compacted frictionless by a piston down to L_s, then relaxed; the FEM bodies then
replace the rigid walls at the same places. While the stress wave runs along the incident bar,
only the FEM is stepped (the grains feel nothing yet); grains and nodes are stepped together
from shortly before the wave reaches the specimen.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os

import jax
import jax.numpy as jnp
import numpy as np

from .. import __version__, measure, packing, shpb_analysis
from ..contact.capillary import vol_from_saturation
from ..io import TrajectoryWriter, write_summary
from ..simulate import grow_capacity, host_loop, kinetic_energy, resolve_params, run
from ..state import make_state
from ..walls import make_walls
from ._common import Clock, ScenarioParam, cache_path, make_physics, prepare_out, resolve, split_overrides

PARAMETERS = {
    "specimen_diameter": ScenarioParam(19.0e-3, 19.0e-3, "m", "specimen (= bar = sleeve inner) diameter"),
    "specimen_length": ScenarioParam(9.3e-3, 9.3e-3, "m", "specimen length between the bar faces"),
    "size_scale": ScenarioParam(3.0, 1.0, "-", "factor on every grain diameter (Quikrete #1961, Table 4)"),
    "n_particles": ScenarioParam(0, 0, "-", "grains; 0 = from packing_fraction (the paper's 19,770 need 0.678)"),
    "packing_fraction": ScenarioParam(0.58, 0.58, "-", "solid fraction aimed at when n_particles = 0"),
    "saturation": ScenarioParam(0.0, 0.0, "-", "water saturation S (0 = dry; eqs. 14-15 give VOL)"),
    "coordination": ScenarioParam(0.0, 0.0, "-", "nc for eq. (15); 0 = measured on the specimen"),
    "incident_bar_length": ScenarioParam(3.0, 3.0, "m", "length of the incident bar"),
    "transmitted_bar_length": ScenarioParam(2.5, 2.5, "m", "length of the transmitted bar"),
    "bar_elements": ScenarioParam(13447, 13447, "-", "hexahedra per bar (paper: 13,447)"),
    "incident_gauge_distance": ScenarioParam(1.5, 1.5, "m", "strain gauge distance before the specimen face"),
    "transmitted_gauge_distance": ScenarioParam(0.5, 0.5, "m", "strain gauge distance after the specimen face"),
    "tube_thickness": ScenarioParam(0.5e-3, 0.5e-3, "m", "polyolefin sleeve wall thickness (not in the paper)"),
    "tube_overlap": ScenarioParam(5.0e-3, 5.0e-3, "m", "sleeve length over each bar end"),
    "tube_radial": ScenarioParam(1, 4, "-", "sleeve elements through the wall"),
    "tube_circ": ScenarioParam(48, 96, "-", "sleeve elements around (4 x 96 x 120 = paper's 46,080)"),
    "tube_axial": ScenarioParam(16, 120, "-", "sleeve elements along"),
    "pulse_peak": ScenarioParam(100e6, 100e6, "Pa", "incident stress pulse peak"),
    "pulse_rise": ScenarioParam(100e-6, 100e-6, "s", "pulse rise time"),
    "pulse_plateau": ScenarioParam(300e-6, 300e-6, "s", "pulse plateau time"),
    "pulse_fall": ScenarioParam(100e-6, 100e-6, "s", "pulse fall time"),
    "prep_speed": ScenarioParam(5.0, 5.0, "m/s", "piston speed of the frictionless compaction"),
    "prep_relax_time": ScenarioParam(0.3e-3, 0.3e-3, "s", "relaxation after the compaction"),
    "prep_stiffness_factor": ScenarioParam(0.1, 0.1, "-", "NORMK factor during the compaction (softer: larger dt)"),
    "prep_stress": ScenarioParam(20e3, 20e3, "Pa", "the piston backs off until the specimen's axial stress is below this"),
    "prep_jam_stress": ScenarioParam(0.2e6, 0.2e6, "Pa", "the compaction stops early when the piston stress exceeds this"),
    "end_time": ScenarioParam(0.0, 0.0, "s", "simulated time; 0 = until the reflected wave has passed the gauge"),
    "frame_interval": ScenarioParam(50e-6, 50e-6, "s", "simulated time between trajectory frames"),
    "fem_time_step_factor": ScenarioParam(0.8, 0.8, "-", "safety factor on the FEM stable time step"),
}

STEEL, POLYOLEFIN = 0, 1


def _inradius(R, n_sides):
    return R * math.cos(math.pi / n_sides)


_PREP_KEYS = ("specimen_diameter", "specimen_length", "size_scale", "n_particles", "packing_fraction", "tube_circ",
              "prep_speed", "prep_relax_time", "prep_stress", "prep_jam_stress", "prep_stiffness_factor")


def _prep_cache_path(sv, params, dtype, seed):
    key = {k: sv[k] for k in _PREP_KEYS}
    key.update(seed=seed, dtype=dtype, version=2,
               params={k: v for k, v in params.to_dict().items() if k in ("density", "youngs_modulus", "poisson_ratio",
                                                                        "NDAMP", "TDAMP", "NORMK", "SHEARK", "TSSFAC")})
    return cache_path("shpb-specimen", key)


def prepare_specimen(sv, params, dtype="float32", seed=0, progress=True, cache=True):
    """Compact the specimen between rigid walls; returns (positions [m] (N, 3), radii [m] (N,), prep info).

    The result depends only on the specimen fields, the grain elasticity, the seed and dtype; it is
    cached in $JAXDEM_CACHE (default ~/.cache/jaxdem) so the four SHPB cases share one specimen.
    """
    import json

    path = _prep_cache_path(sv, params, dtype, seed)
    if cache and os.path.exists(path):
        d = np.load(path)
        info = json.loads(str(d["info"]))
        info["from_cache"] = path
        return d["position"], d["radius"], info
    x, r, info = _prepare_specimen(sv, params, dtype, seed, progress)
    if cache:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        tmp = path + ".tmp.npz"
        np.savez(tmp, position=x, radius=r, info=json.dumps(info))
        os.replace(tmp, path)
    return x, r, info


def _prepare_specimen(sv, params, dtype, seed, progress):
    R = 0.5 * sv["specimen_diameter"]
    L = sv["specimen_length"]
    # The sleeve's inner surface is a polygon; grains are packed inside its inscribed circle.
    Rc = _inradius(R, sv["tube_circ"])
    n = sv["n_particles"] or packing.estimate_count(math.pi * Rc * Rc * L, "quikrete_1961",
                                                    packing_fraction=sv["packing_fraction"], scale=sv["size_scale"])
    x, r = packing.loose_column(n, Rc, "quikrete_1961", seed=seed, scale=sv["size_scale"])
    rmax = float(r.max())
    top = float((x[:, 2] + r).max()) + 0.05 * rmax
    v = sv["prep_speed"]
    walls = make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, 1)),
                               dict(point=(0, 0, top), normal=(0, 0, -1), velocity=(0, 0, -v))],
                       cylinders=[dict(base=(0, 0, -rmax), axis=(0, 0, 1), radius=Rc, length=top + 2 * rmax)])
    m = R + 4 * rmax
    state, config = make_state(x, r, walls=walls, box_lo=(-m, -m, -2 * rmax), box_hi=(m, m, top + 2 * rmax),
                               dtype=dtype)
    # The lists are sized for the loose column, which the piston compacts; sized up front, it
    # regrows less (each regrowth recompiles: the test specimen went from 2 regrowths to 1).
    state, config = grow_capacity(state, config, factor=3.0)
    # Frictionless and without gravity: the densest packing the piston can reach. Softer contacts
    # (prep_stiffness_factor on NORMK) allow a larger time step; the geometry of a frictionless
    # packing unloaded to prep_stress hardly depends on the stiffness.
    p = resolve_params(params.replace(fric=0.0, frics=0.0, fricd=0.0, fricr=0.0, gravity=(0.0, 0.0, 0.0),
                                      NORMK=float(params.NORMK) * sv["prep_stiffness_factor"], dt=float("nan")), r)
    dt = float(p.dt)
    area = math.pi * Rc * Rc
    stress = lambda s_: float(s_.wall_force[1, 2]) / area  # axial stress on the piston [Pa]
    jammed = lambda s_: stress(s_) > sv["prep_jam_stress"]

    def piston(state, vz, at=None):
        w = state.walls
        pp = w.plane_point if at is None else w.plane_point.at[1, 2].set(at)
        return state.replace(walls=dataclasses.replace(w, plane_point=pp, plane_velocity=w.plane_velocity.at[1, 2].set(vz)))

    # 1. Fast compaction down to L_s, or until the specimen jams (the piston stress is then far
    #    above the dynamic pressure rho v^2 of the grains it sweeps up).
    n_press = int(math.ceil((top - L) / v / dt))
    state, config, i1 = run(state, p, config, n_press, chunk=200, progress=progress, label="shpb: compact",
                            stop_when=jammed)
    z_stop = max(L, float(state.walls.plane_point[1, 2]))
    state = piston(state, 0.0, at=z_stop)
    state, config, i2 = run(state, p, config, int(math.ceil(sv["prep_relax_time"] / dt)), chunk=2000,
                            progress=progress, label="shpb: relax")
    # The real stiffness from here on: overlaps left by the soft compaction (35 % of a radius
    # measured at full scale) are pushed out while the piston still holds the specimen, instead
    # of kicking the bars at the start of the test.
    p = resolve_params(p.replace(NORMK=float(params.NORMK), dt=float("nan")), r)
    dt = float(p.dt)
    state, config, i2b = run(state, p, config, int(math.ceil(sv["prep_relax_time"] / dt)), chunk=2000,
                             progress=progress, label="shpb: relax (real stiffness)")
    # 2. Back off slowly until the axial stress is below `prep_stress`, so the bars are not kicked
    #    when they replace the walls; the specimen length is where the piston then is.
    i3 = {"steps": 0, "wall_time_s": 0.0}
    if stress(state) > sv["prep_stress"]:
        vb = 0.02 * v
        state = piston(state, vb)
        state, config, i3 = run(state, p, config, int(math.ceil(0.3 * L / vb / dt)), chunk=200, progress=progress,
                                label="shpb: unload", stop_when=lambda s_: stress(s_) < sv["prep_stress"])
        state = piston(state, 0.0)
    L_actual = float(state.walls.plane_point[1, 2])
    xs, rs = np.asarray(state.position), np.asarray(state.radius)
    solid = float(np.sum(4.0 / 3.0 * np.pi * rs**3))
    info = {"particle_count": int(n), "specimen_length_m": L_actual,
            "packing_fraction": solid / (math.pi * R * R * L_actual),
            "porosity": 1.0 - solid / (math.pi * R * R * L_actual),
            "coordination_number_measured": measure.coordination_number(xs, rs, state.pairs.i, state.pairs.j),
            "prep_steps": i1["steps"] + i2["steps"] + i2b["steps"] + i3["steps"],
            "prep_regrows": i1["regrows"] + i2["regrows"] + i2b["regrows"] + i3.get("regrows", 0),
            "prep_wall_time_s": i1["wall_time_s"] + i2["wall_time_s"] + i2b["wall_time_s"] + i3["wall_time_s"],
            "max_overlap_ratio_after_prep": _max_overlap(state),
            "axial_stress_after_prep_Pa": stress(state)}
    # Grains start the test at rest (what is left of the relaxation is below prep_stress).
    return np.asarray(state.position, float), np.asarray(state.radius, float), info


def _max_overlap(state):
    return measure.max_overlap_ratio(state.position, state.radius, state.pairs.i, state.pairs.j)


def build_fem(sv, dtype):
    """Meshes of the two bars and the sleeve, merged; returns (mesh, contact quads by surface, info)."""
    from .. import fem

    R = 0.5 * sv["specimen_diameter"]
    L = sv["specimen_length"]
    LI, LT = sv["incident_bar_length"], sv["transmitted_bar_length"]
    ov = sv["tube_overlap"]
    inc = fem.cylinder_mesh_with_elements(R, LI, sv["bar_elements"], origin=(0, 0, -LI), material=STEEL)
    tra = fem.cylinder_mesh_with_elements(R, LT, sv["bar_elements"], origin=(0, 0, L), material=STEEL)
    tube = fem.tube_mesh(R, R + sv["tube_thickness"], L + 2 * ov, sv["tube_radial"], sv["tube_circ"], sv["tube_axial"],
                         origin=(0, 0, -ov), material=POLYOLEFIN)
    mesh = fem.merge_meshes({"incident": inc, "transmitted": tra, "tube": tube})
    X = mesh.nodes

    def near_specimen(quads, lo, hi):
        zc = X[quads].mean(axis=1)[:, 2]
        return quads[(zc >= lo) & (zc <= hi)]

    surfaces = {
        "incident_face": mesh.face_sets["incident/end1"],
        "transmitted_face": mesh.face_sets["transmitted/end0"],
        "sleeve_inner": mesh.face_sets["tube/inner"],
        "incident_side": near_specimen(mesh.face_sets["incident/side"], -ov - 1e-9, 0.0),
        "transmitted_side": near_specimen(mesh.face_sets["transmitted/side"], L, L + ov + 1e-9),
    }
    info = {"elements_incident_bar": inc.n_elements, "elements_transmitted_bar": tra.n_elements,
            "elements_tube": tube.n_elements, "nodes": mesh.n_nodes}
    return mesh, surfaces, info


def _gauge_data(model, mesh, z_gauge, name):
    """Element indices and volume weights of the axial layer of bar `name` nearest z_gauge."""
    from .. import fem

    cen = np.asarray(fem.element_centroids(model))
    vol = np.asarray(model.volume)
    del name  # the two bars do not overlap in z, so the layer nearest z_gauge is in the right bar
    steel = np.asarray(mesh.element_material) == STEEL
    zc = cen[:, 2]
    cand = np.flatnonzero(steel)
    zlayer = zc[cand][np.argmin(np.abs(zc[cand] - z_gauge))]
    idx = np.flatnonzero(steel & (np.abs(zc - zlayer) < 1e-7))
    w = vol[idx] / vol[idx].sum()
    return idx, w


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Probes:
    """What is recorded every step: two gauges, the bar faces (traced index arrays)."""

    gauge_i_elems: jax.Array
    gauge_i_w: jax.Array
    gauge_t_elems: jax.Array
    gauge_t_w: jax.Array
    front_nodes: jax.Array
    back_nodes: jax.Array
    tri_surface: jax.Array


def _probe(cs, coupling, probes: Probes, n_surfaces: int):
    u = cs.fem.displacement

    def gauge(elems, w):
        ue = u[coupling.model.elements[elems]]
        h = jnp.einsum("eai,eaj->eij", ue, coupling.model.bgrad[elems])
        return -jnp.sum(w * h[:, 2, 2])  # compression positive

    P, C, _ = cs.dem.walls.counts
    sf = jax.ops.segment_sum(cs.dem.wall_force[P + C:], probes.tri_surface, n_surfaces)
    return jnp.stack([gauge(probes.gauge_i_elems, probes.gauge_i_w), gauge(probes.gauge_t_elems, probes.gauge_t_w),
                      -sf[0, 2], sf[1, 2], jnp.mean(u[probes.front_nodes, 2]), jnp.mean(u[probes.back_nodes, 2])])


PROBE_NAMES = ["gauge_incident", "gauge_transmitted", "force_front_N", "force_back_N", "u_front_m", "u_back_m"]


@functools.partial(jax.jit, static_argnames=("config", "n_steps", "dem_active", "n_surfaces"))
def _record(cs, params, coupling, config, probes, n_steps: int, dem_active: bool, n_surfaces: int):
    from ..coupling import coupled_step
    from ..fem import nodal_mass

    mass = nodal_mass(coupling.model, coupling.material)

    def body(s, _):
        s = coupled_step(s, params, coupling, config, dem_active, mass)
        return s, jnp.concatenate([s.time[None], _probe(s, coupling, probes, n_surfaces)])
    return jax.lax.scan(body, cs, None, length=n_steps)


def setup(scale: str = "small", seed: int = 0, dtype: str = "float32", progress: bool = True, **overrides):
    """Prepare the specimen and build the coupled bars-sleeve-specimen system (no output written).

    Returns a `types.SimpleNamespace` with cs (CoupledState), params, coupling, config, probes,
    n_surfaces, sv (scenario values), prep and fem info, and the timing of the test (c0 [m/s],
    t_arrive, t_end [s], p_fem: params with the FEM-only time step).
    """
    import types

    from .. import fem
    from ..coupling import CoupledState, make_coupling

    phys, scen = split_overrides(overrides, PARAMETERS)
    sv = resolve(PARAMETERS, scale, scen)
    for k in ("specimen_diameter", "specimen_length", "incident_bar_length", "transmitted_bar_length",
              "tube_thickness", "pulse_peak", "pulse_rise", "pulse_fall", "prep_speed"):
        if not sv[k] > 0:
            raise ValueError(f"Scenario parameter '{k}' = {sv[k]} [{PARAMETERS[k].unit}] must be > 0")
    if not 0 <= sv["saturation"] < 1:
        raise ValueError(f"Scenario parameter 'saturation' = {sv['saturation']} [-] must lie in [0, 1)")
    if not 0 < sv["incident_gauge_distance"] < sv["incident_bar_length"]:
        raise ValueError(f"Scenario parameter 'incident_gauge_distance' = {sv['incident_gauge_distance']} [m] must lie "
                         f"inside the incident bar (0, {sv['incident_bar_length']})")
    if not 0 < sv["transmitted_gauge_distance"] < sv["transmitted_bar_length"]:
        raise ValueError(f"Scenario parameter 'transmitted_gauge_distance' = {sv['transmitted_gauge_distance']} [m] "
                         f"must lie inside the transmitted bar (0, {sv['transmitted_bar_length']})")
    jdt = jnp.float32 if dtype == "float32" else jnp.float64
    base = make_physics({**phys, "gravity": (0.0, 0.0, 0.0)}, jdt)

    xs, rs, prep = prepare_specimen(sv, base, dtype, seed, progress)
    R = 0.5 * sv["specimen_diameter"]
    # The bars are placed at the prepared specimen's faces (its length after the piston backed off).
    sv = {**sv, "specimen_length": prep["specimen_length_m"]}
    L = sv["specimen_length"]

    mesh, surfaces, fem_info = build_fem(sv, jdt)
    names = list(surfaces)
    quads = np.concatenate([surfaces[k] for k in names])
    surf_id = np.concatenate([np.full(2 * len(surfaces[k]), s, np.int32) for s, k in enumerate(names)])
    model = fem.make_model(mesh, dtype=jdt)
    material = fem.named_material("steel", "polyolefin", dtype=jdt)
    pressure = fem.face_nodal_forces(model, mesh.face_sets["incident/end0"], 1.0)  # N per Pa
    tpulse = np.array([0.0, sv["pulse_rise"], sv["pulse_rise"] + sv["pulse_plateau"],
                       sv["pulse_rise"] + sv["pulse_plateau"] + sv["pulse_fall"]])
    coupling, tri = make_coupling(model, material, quads, load_pattern=np.asarray(pressure),
                                  load_times=tpulse, load_values=[0.0, sv["pulse_peak"], sv["pulse_peak"], 0.0], dtype=jdt)

    # Wet specimen: bridges from eqs. (13)-(15) on the prepared packing.
    wet = sv["saturation"] > 0
    vol = None
    nc = sv["coordination"] or prep["coordination_number_measured"]
    params = base
    if wet:
        vol = vol_from_saturation(sv["saturation"], prep["porosity"], nc, float(rs.mean()), math.pi * R * R * L, len(rs))
        if not 0 < vol <= 1:
            raise ValueError(f"Saturation {sv['saturation']} gives VOL = {vol:.3g}, outside (0, 1] (eq. 13), with the "
                             f"coordination number nc = {nc:.3g} measured on this specimen; set 'coordination' "
                             f"(the paper's worked example uses 5.5)")
        params = base.replace(VOL=vol)
    walls = make_walls(triangles=mesh.nodes[tri], triangle_surface=surf_id)
    m = 2.0 * R  # room for grains pushing the soft sleeve outwards
    ov = sv["tube_overlap"]
    dem, config = make_state(xs, rs, walls=walls, box_lo=(-m, -m, -ov), box_hi=(m, m, L + ov), dtype=dtype,
                             capillary=wet, params=params if wet else None, wall_overlap_tolerance=0.5)
    params = resolve_params(params, dem.radius)
    dt_dem = float(params.dt)
    dt_fem = sv["fem_time_step_factor"] * fem.stable_time_step(model, material)
    dt = min(dt_dem, dt_fem)
    params = params.replace(dt=dt)
    cs = CoupledState(dem=dem, fem=fem.make_fem_state(model))

    c0 = float(fem.bar_wave_speed(210e9, 7800.0))
    LI = sv["incident_bar_length"]
    dI, dT = sv["incident_gauge_distance"], sv["transmitted_gauge_distance"]
    duration = float(tpulse[-1])
    t_arrive = LI / c0  # incident front at the specimen face
    t_end = sv["end_time"] or (LI + dI) / c0 + duration + 50e-6
    idx_i, w_i = _gauge_data(model, mesh, -dI, "incident")
    idx_t, w_t = _gauge_data(model, mesh, L + dT, "transmitted")
    probes = Probes(gauge_i_elems=jnp.asarray(idx_i), gauge_i_w=jnp.asarray(w_i, jdt),
                    gauge_t_elems=jnp.asarray(idx_t), gauge_t_w=jnp.asarray(w_t, jdt),
                    front_nodes=jnp.asarray(mesh.node_sets["incident/end1"]),
                    back_nodes=jnp.asarray(mesh.node_sets["transmitted/end0"]),
                    tri_surface=jnp.asarray(surf_id))
    S = len(names)

    t_dem = max(0.0, t_arrive - 20e-6)
    p_fem = params.replace(dt=min(dt_fem, 20 * dt))
    return types.SimpleNamespace(cs=cs, params=params, p_fem=p_fem, coupling=coupling, config=config, probes=probes,
                                 n_surfaces=S, sv=sv, prep=prep, fem_info=fem_info, c0=c0, t_arrive=t_arrive,
                                 t_dem=t_dem, t_end=t_end, duration=duration, R=R, L=L, vol=vol, nc=nc, wet=wet,
                                 dt=dt, dt_dem=dt_dem, dt_fem=dt_fem, surfaces=names)


def record(su, cs, params, n_steps: int, dem_active: bool = True):
    """Advance `n_steps` and return (state, per-step records (n, 7): time [s] then `PROBE_NAMES`)."""
    return _record(cs, params, su.coupling, su.config, su.probes, n_steps, dem_active, su.n_surfaces)


def run_shpb(out: str, scale: str = "small", seed: int = 0, dtype: str = "float32", progress: bool = True,
             **overrides) -> dict:
    """Run the SHPB test and write the output contract into `out`. Returns the summary dict."""
    clock = Clock()
    su = setup(scale, seed, dtype, progress, **overrides)
    prepare_out(out)
    cs, params, coupling, config, probes, S = su.cs, su.params, su.coupling, su.config, su.probes, su.n_surfaces
    sv, prep, fem_info, c0, t_arrive, t_end, duration = su.sv, su.prep, su.fem_info, su.c0, su.t_arrive, su.t_end, su.duration
    R, L, vol, nc, wet, dt, dt_dem, dt_fem = su.R, su.L, su.vol, su.nc, su.wet, su.dt, su.dt_dem, su.dt_fem
    LI = sv["incident_bar_length"]
    dI, dT = sv["incident_gauge_distance"], sv["transmitted_gauge_distance"]
    ov = sv["tube_overlap"]
    # Phase 1: FEM only, at the FEM's own time step, until shortly before the wave reaches the specimen.
    p_fem = su.p_fem
    n1 = int(su.t_dem / float(p_fem.dt))
    records = []
    if n1:
        cs, rec = _record(cs, p_fem, coupling, config, probes, n1, False, S)
        records.append(np.asarray(rec))
    # Phase 2: grains and nodes together, in chunks (frames, progress, overflow re-runs).
    chunk = max(1, int(round(sv["frame_interval"] / dt)))
    n2 = int(math.ceil((t_end - float(cs.time)) / dt / chunk)) * chunk
    snapshots = {}
    want_snap = [t_arrive + d for d in (0.0, 250e-6, 500e-6)]
    ke_fn = lambda s: kinetic_energy(s, params)

    signals_path = os.path.join(out, "signals.csv")
    with open(signals_path, "w") as f:
        f.write("time_s," + ",".join(PROBE_NAMES) + "\n")
        for rec in records:
            np.savetxt(f, rec, delimiter=",", fmt="%.9e")

    with TrajectoryWriter(os.path.join(out, "trajectory.h5"), config, params, ke_fn,
                          extra_attrs={"scenario": "shpb", "scenario_parameters": sv}) as w:
        w.append(cs.dem)
        rec_box = []

        def advance_fn(s, c, k):
            s2, rec = _record(s, params, coupling, c, probes, chunk, True, S)
            rec_box.append(np.asarray(rec))
            return s2

        def on_chunk(s):
            rec = rec_box[-1]
            rec_box.clear()
            records.append(rec)
            with open(signals_path, "a") as f:
                np.savetxt(f, rec, delimiter=",", fmt="%.9e")
            w.append(s.dem)
            t = float(s.time)
            for k, ts in enumerate(want_snap):
                if k not in snapshots and t >= ts:
                    snapshots[k] = (t, np.asarray(s.dem.position), np.asarray(s.dem.active))

        from ..coupling import grow_coupled
        cs, config, info = host_loop(cs, config, n2, chunk, advance_fn=advance_fn, grow_fn=grow_coupled,
                                     n_particles=cs.n, on_chunk=on_chunk, progress=progress, label=f"shpb {scale}")
    rec = np.concatenate(records)
    t = rec[:, 0]
    sig = dict(zip(PROBE_NAMES, rec[:, 1:].T))
    A_b = math.pi * R * R
    A_s = math.pi * R * R
    sep = shpb_analysis.separate_waves(t, sig["gauge_incident"], sig["gauge_transmitted"], c0=c0,
                                       incident_gauge_distance=dI, transmitted_gauge_distance=dT,
                                       pulse_duration=duration, incident_arrival=(LI - dI) / c0)
    res = shpb_analysis.analyse(sep["t"], sep["eps_I"], sep["eps_R"], sep["eps_T"], bar_youngs_modulus=210e9,
                                bar_density=7800.0, bar_area=A_b, specimen_length=L, specimen_area=A_s)
    curves = shpb_analysis.stress_strain_curves(res)
    # Direct: interface forces and bar-face displacements.
    strain_direct = (sig["u_front_m"] - sig["u_back_m"]) / L
    stress_front = sig["force_front_N"] / A_s
    stress_back = sig["force_back_N"] / A_s
    curves["direct (mean of faces)"] = (strain_direct, 0.5 * (stress_front + stress_back))
    peaks = {k: shpb_analysis.peak(s_, e_) for k, (e_, s_) in curves.items()}
    pk3 = peaks["3-wave"]
    pkd = peaks["direct (mean of faces)"]
    loading = (stress_front + stress_back) > 0.2 * max(1.0, float(np.nanmax(stress_front + stress_back)))
    eq = shpb_analysis.equilibrium_ratio(sig["force_front_N"], sig["force_back_N"])
    eq_mean = float(np.nanmean(np.abs(eq[loading]))) if loading.any() else float("nan")
    label = "dry" if not wet else f"S = {sv['saturation']:.0%}"
    title = f"SHPB {label}, fricr = {float(params.fricr):g} ({scale} scale, {cs.n} grains)"
    shpb_analysis.stress_strain_png(os.path.join(out, "stress_strain.png"), curves, title=title)
    shpb_analysis.gauge_png(os.path.join(out, "gauges.png"), t, {"incident bar": sig["gauge_incident"],
                                                                  "transmitted bar": sig["gauge_transmitted"]})
    _deformed_png(os.path.join(out, "deformed_specimen.png"), snapshots, np.asarray(cs.dem.radius), t_arrive, R, L, ov)
    x_end = np.asarray(cs.dem.position)
    summary = {
        "scenario": "shpb", "scale": scale, "seed": seed, "jaxdem_version": __version__, "dtype": dtype,
        "particle_count": cs.n, "time_step_s": dt, "time_step_dem_default_s": dt_dem, "time_step_fem_stable_s": dt_fem / sv["fem_time_step_factor"],
        "parameters": params.to_dict(), "scenario_parameters": sv, "specimen": prep, "fem": fem_info,
        "saturation": sv["saturation"], "VOL": vol, "coordination_number_used": nc if wet else None,
        "bar_wave_speed_m_per_s": c0,
        "peak_stress_MPa": pk3[0] / 1e6, "strain_at_peak": pk3[1],
        "peak_stress_direct_MPa": pkd[0] / 1e6, "strain_at_peak_direct": pkd[1],
        "peaks_MPa": {k: {"stress_MPa": v[0] / 1e6, "strain": v[1]} for k, v in peaks.items()},
        "equilibrium_ratio_mean_abs_loading": eq_mean,
        "max_strain_rate_3wave_per_s": float(np.nanmax(res["strain_rate_3wave"])),
        "steps": n1 + info["steps"], "fem_only_steps": n1, "coupled_steps": info["steps"],
        "lost_particles": info["lost_particles"], "grains_outside_sleeve_radius": int(np.sum(np.hypot(x_end[:, 0], x_end[:, 1]) > R)),
        "max_grain_radial_position_mm": float(np.hypot(x_end[:, 0], x_end[:, 1]).max() * 1e3),
        "wall_time_s": clock.elapsed(), "particle_steps_per_s": info["particle_steps_per_s"],
        "paper": "Fig. 10 (no table): fricr 0.3 slightly stiffer than 0.1; fricr 0.01 softer with a lower peak; "
                 "S = 20 % close to dry",
    }
    write_summary(os.path.join(out, "summary.json"), summary)
    return summary


def _deformed_png(path, snapshots, r, t0, R, L, ov):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import EllipseCollection

    keys = sorted(snapshots)
    fig, axes = plt.subplots(1, max(1, len(keys)), figsize=(4 * max(1, len(keys)), 4), dpi=110, squeeze=False)
    for ax, k in zip(axes[0], keys):
        t, x, act = snapshots[k]
        sl = act & (np.abs(x[:, 1]) < 2 * r.max())  # a slice through the axis
        ec = EllipseCollection(2e3 * r[sl], 2e3 * r[sl], 0.0, units="xy", offsets=1e3 * x[sl][:, [2, 0]],
                               offset_transform=ax.transData, linewidths=0, color="peru")
        ax.add_collection(ec)
        ax.axhline(R * 1e3, color="k", lw=0.5); ax.axhline(-R * 1e3, color="k", lw=0.5)
        ax.set_xlim(-ov * 1e3, (L + ov) * 1e3); ax.set_ylim(-R * 1.4e3, R * 1.4e3); ax.set_aspect("equal")
        ax.set_title(f"t = {(t - t0) * 1e6:.0f} us after arrival"); ax.set_xlabel("z [mm]"); ax.set_ylabel("x [mm]")
    fig.tight_layout(); fig.savefig(path); plt.close(fig)
