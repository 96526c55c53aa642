"""Drop test (Flores-Johnson et al. 2016, sections 2.3 and 4.2): a wet sand plug hits a steel plate.

A plug of river sand (Table 4 sizes) shaped by the 14 mm x 8 mm ring, bonded by capillary bridges
(eqs. 11-15), is prepared at rest, given the impact velocity sqrt(2 g h) with its bottom just above
the plate (the free fall has no contacts to resolve), and run until the pile is at rest. `sweep`
runs many (saturation, contact angle, height) cases as one batched computation.
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json
import math
import os
import types

import jax
import jax.numpy as jnp
import numpy as np

from .. import __version__, measure, packing
from .. import checkpoint as _checkpoint
from ..contact.capillary import vol_from_saturation
from ..contact.mixing import sphere_mass
from ..io import TrajectoryWriter, write_summary
from ..neighbors import remap_history
from ..batch import member as _member, run_batched, shard as _shard, shard_count as _shard_count, stack as _stack
from ..simulate import check_range, kinetic_energy, resolve_params, run, translational_kinetic_energy
from ..state import Status, make_state
from ..walls import make_walls
from ._common import Clock, ScenarioParam, cache_path, make_physics, prepare_out, resolve, split_overrides
from ._common import check_resume_meta as _check_resume_meta

PARAMETERS = {
    "specimen_diameter": ScenarioParam(7.0e-3, 14.0e-3, "m", "diameter of the ring that shapes the plug"),
    "specimen_height": ScenarioParam(4.0e-3, 8.0e-3, "m", "length of the ring (plug height)"),
    "dry_density": ScenarioParam(1410.0, 1410.0, "kg/m^3", "dry density of the plug (sets the grain count: 1.74 g at full scale)"),
    "size_scale": ScenarioParam(2.0, 1.0, "-", "factor on every grain diameter (capillary cohesion against "
                                "inertia falls as 1/size_scale^2: use 1 for wet trends)"),
    "n_particles": ScenarioParam(0, 0, "-", "grain count; 0 = from dry_density and the ring volume"),
    "saturation": ScenarioParam(0.10, 0.10, "-", "water saturation S in (0, 1), eqs. (14)-(15)"),
    "coordination": ScenarioParam(0.0, 0.0, "-", "nc of eq. (15); 0 = measured on the prepared plug"),
    "drop_height_cm": ScenarioParam(25.0, 25.0, "cm", "drop height h (impact speed sqrt(2 g h))"),
    "plate_size": ScenarioParam(0.12, 0.12, "m", "side of the square steel plate (domain); grains beyond are counted lost"),
    "prep_time": ScenarioParam(0.06, 0.08, "s", "settling time of the bonded plug in the ring"),
    "max_time": ScenarioParam(0.04, 0.3, "s", "longest simulated time after impact"),
    "rest_ke_per_grain": ScenarioParam(1e-12, 1e-13, "J", "run stops when the mean translational kinetic energy per "
                                       "grain falls below this (a grain spinning in place keeps its rotational energy)"),
    "output_interval": ScenarioParam(2.0e-3, 5.0e-3, "s", "simulated time between trajectory frames"),
    "capillary_walls": ScenarioParam(0, 0, "-", "1 = liquid bridges between grains and the plate too (sphere-plane, "
                                     "spec PHYSICS 3 option); 0 = grain-grain only, as LS-DYNA"),
    "capillary_on_contact": ScenarioParam(0, 0, "-", "1 = a bridge forms only on contact and lasts to rupture; "
                                          "0 = exists whenever the gap is below d_crit, as LS-DYNA"),
    "bond_time": ScenarioParam(0.005, 0.005, "s", "longest time the dry-settled plug rests in its ring on the plate "
                               "with its bridges on (each case's S and theta) before the ring is removed and the "
                               "impact starts (earlier once at rest: rest_ke_per_grain); 0 = the bridges are "
                               "switched on at the impact"),
    "rolling_constant_torque": ScenarioParam(0, 0, "-", "1 = the constant rolling torque with a no-reversal "
                                             "limiter (Ai et al. 2011 type A, `Config.rolling_law` 'constant') "
                                             "in the bonding and the impact; 0 = the elastic-plastic rolling "
                                             "spring (type C, default). The dry plug is prepared with the spring"),
}


# The reduced plug of the results/ studies and the slow trend test: the paper's grains (wet trends
# need them: cohesion against inertia falls as 1/size_scale^2) in a 5 mm x 3 mm ring, 1,367 grains,
# nc of eq. (15) given as the paper's 5.5.
REDUCED_PLUG = dict(size_scale=1.0, specimen_diameter=5e-3, specimen_height=3e-3, coordination=5.5)

_MAX_CHUNK = 2000  # steps per jitted call of the sweep
_RESUME_MAY_CHANGE = ("max_time", "rest_ke_per_grain")  # stopping rules, not physics

_PLUG_KEYS = ("specimen_diameter", "specimen_height", "dry_density", "size_scale", "n_particles", "prep_time")
_WET_FIELDS = ("VOL", "contact_angle", "surface_tension")


@dataclasses.dataclass
class Plug:
    """A prepared (dry, settled) plug: positions [m] (n, 3), radii [m] (n,), the pair keys of its
    neighbour list and their per-pair history (tangential and rolling springs), all numpy."""

    position: np.ndarray
    radius: np.ndarray
    pair_i: np.ndarray
    pair_j: np.ndarray
    history: dict
    info: dict

    @property
    def pairs(self):
        # remap_history and coordination_number need only the keys.
        return types.SimpleNamespace(i=self.pair_i, j=self.pair_j)


def _plug_cache_path(sv, params, dtype, seed):
    key = {k: sv[k] for k in _PLUG_KEYS}
    key.update(seed=seed, dtype=dtype, version=1,
               params={k: v for k, v in params.to_dict().items() if k not in _WET_FIELDS})
    return cache_path("drop-plug", key)


def prepare_plug(sv, params, dtype="float32", seed=0, progress=True, cache=True) -> Plug:
    """Settle the plug in the ring on a plate, dry (scenario fields `sv`, physics `params`).

    The paper prepares its specimens at a controlled dry density (1410 kg/m^3, e = 0.88) before
    wetting them; poured with bridges already active, grains stick on first touch and the plug
    stays far looser (e near 3 measured at small scale), so the plug is settled dry and the
    bridges are switched on afterwards (VOL from this dry plug's porosity, eqs. 14-15): in the
    ring for `bond_time` (`_bond`, the spec's "capillary-bonded plug at rest"), or at the impact.

    The plug depends on the specimen fields, the dry physics, the seed and dtype, not on S, theta
    or h: it is cached in $JAXDEM_CACHE (default ~/.cache/jaxdem), so the cases of a sweep, later
    sweeps and a rerun after a crash share one preparation (at full scale, 9.2e5 steps).
    """
    path = _plug_cache_path(sv, params, dtype, seed)
    if cache and os.path.exists(path):
        d = np.load(path)
        hist = {k[5:]: d[k] for k in d.files if k.startswith("hist_")}
        info = json.loads(str(d["info"]))
        info["from_cache"] = path
        return Plug(d["position"], d["radius"], d["pair_i"], d["pair_j"], hist, info)
    R = 0.5 * sv["specimen_diameter"]
    H = sv["specimen_height"]
    mean_mass = packing.mean_volume("river_sand", sv["size_scale"]) * float(params.density)
    n = sv["n_particles"] or int(round(sv["dry_density"] * math.pi * R * R * H / mean_mass))
    x, r = packing.loose_column(n, R, "river_sand", seed=seed, scale=sv["size_scale"])
    state, config = _in_ring(x, r, sv, dtype)
    p = resolve_params(params, r)
    clock = Clock()
    steps = int(math.ceil(sv["prep_time"] / float(p.dt))) if sv["prep_time"] > 0 else 0
    if steps:
        state, config, _ = run(state, p, config, steps, chunk=5000, progress=progress, label="drop: plug prep")
    info = {"prep_steps": steps, "prep_wall_time_s": clock.elapsed(), "prep_time_step_s": float(p.dt),
            "kinetic_energy_after_prep_J": float(kinetic_energy(state, p))}
    plug = Plug(np.asarray(state.position), np.asarray(state.radius), np.asarray(state.pairs.i),
                np.asarray(state.pairs.j), {k: np.asarray(v) for k, v in state.pair_history.items()}, info)
    if cache:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        tmp = path + ".tmp.npz"
        np.savez(tmp, position=plug.position, radius=plug.radius, pair_i=plug.pair_i, pair_j=plug.pair_j,
                 info=json.dumps(info), **{f"hist_{k}": v for k, v in plug.history.items()})
        os.replace(tmp, path)
    return plug


def _specimen_stats(state, sv):
    x, r = np.asarray(state.position, float), np.asarray(state.radius, float)
    R = 0.5 * sv["specimen_diameter"]
    height = measure.column_height(x, r)
    vol_solid = float(np.sum(4.0 / 3.0 * np.pi * r**3))
    vol_total = math.pi * R * R * height
    porosity = 1.0 - vol_solid / vol_total
    nc_measured = measure.coordination_number(x, r, state.pairs.i, state.pairs.j)
    nc = sv["coordination"] or nc_measured
    return {"plug_height_mm": height * 1e3, "porosity": porosity, "void_ratio": porosity / (1.0 - porosity),
            "coordination_number": nc, "coordination_number_measured": nc_measured,
            "mean_radius_m": float(r.mean()), "specimen_volume_m3": vol_total, "particle_count": len(r),
            "dry_mass_g": vol_solid * 2650.0 * 1e3}


def _vol(sv, stats):
    if stats["coordination_number"] <= 0:
        raise ValueError("The prepared plug has no contacts (coordination 0): set 'coordination' or a longer 'prep_time'")
    return vol_from_saturation(sv["saturation"], stats["porosity"], stats["coordination_number"], stats["mean_radius_m"],
                               stats["specimen_volume_m3"], stats["particle_count"])


def _rolling_law(sv) -> str:
    return "constant" if sv["rolling_constant_torque"] else "spring"


def _impact_state(plug: Plug, params_max, sv, dtype):
    """The plug lifted just above a bare plate, every grain at the impact velocity."""
    x = np.asarray(plug.position, float)
    r = np.asarray(plug.radius, float)
    x = x.copy()
    x[:, 2] += -float((x[:, 2] - r).min()) + 0.25 * float(r.max())
    half = 0.5 * sv["plate_size"]
    walls = make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, 1))])
    top = float(x[:, 2].max()) + 0.02
    state, config = make_state(x, r, walls=walls, box_lo=(-half, -half, -2 * float(r.max())), box_hi=(half, half, top),
                               dtype=dtype, capillary=True, params=params_max,
                               capillary_walls=bool(sv["capillary_walls"]), capillary_on_contact=bool(sv["capillary_on_contact"]),
                               rolling_law=_rolling_law(sv))
    # Bridges and springs of the plug carry over (same grains, same pairs).
    hist = remap_history(plug.pairs, state.pairs, {k: jnp.asarray(v) for k, v in plug.history.items()}, state.n)
    # Fields the dry plug had no use for (the on-contact bridge flag) start from zero.
    return state.replace(pair_history={**state.pair_history, **hist}), config


def _bond(plug: Plug, sv, p_max, plist, dtype, progress, pair_capacity_factor) -> list[Plug]:
    """Each case's plug after `bond_time` at rest in its ring on the plate with its bridges on.

    The dry plug is loose (its grains mostly sit within d_crit of their neighbours, not on them);
    at rest with bridges the grains are pulled into contact, and the contacts carry the capillary
    preload on which friction acts. The cases run as one batch (their own VOL and theta, `plist`).
    """
    state, config = _in_ring(np.asarray(plug.position, float), np.asarray(plug.radius, float), sv, dtype,
                             capillary=True, params=p_max, capillary_on_contact=bool(sv["capillary_on_contact"]),
                             rolling_law=_rolling_law(sv))
    hist = remap_history(plug.pairs, state.pairs, {k: jnp.asarray(v) for k, v in plug.history.items()}, state.n)
    state, config = _with_capacity(state.replace(pair_history={**state.pair_history, **hist}), config,
                                   pair_capacity_factor)
    steps = int(math.ceil(sv["bond_time"] / float(plist[0].dt)))
    clock = Clock()
    states = _shard(_stack([state] * len(plist)), len(plist))
    params_b = _shard(_stack(plist), len(plist))
    tke_b = jax.jit(jax.vmap(translational_kinetic_energy))
    rest = sv["rest_ke_per_grain"] * state.n
    states, config, info = run_batched(states, params_b, config, steps, chunk=_MAX_CHUNK,
                                       progress=progress, label="drop: bonding in the ring",
                                       stop_when=lambda b: bool(np.all(np.asarray(tke_b(b, params_b)) < rest)))
    out = []
    for k, p in enumerate(plist):
        mk = _member(states, k)
        xs, rs = np.asarray(mk.position, float), np.asarray(mk.radius, float)
        pi, pj = np.asarray(mk.pairs.i), np.asarray(mk.pairs.j)
        touching = measure.coordination_number(xs, rs, pi, pj)
        info_k = {**plug.info, "bond_steps": info["steps"], "bond_wall_time_s": clock.elapsed(),
                  "kinetic_energy_after_bond_J": float(kinetic_energy(mk, p)),
                  "coordination_number_after_bond": touching,
                  "plug_height_after_bond_mm": measure.column_height(xs, rs) * 1e3}
        out.append(Plug(xs, rs, pi, pj, {k2: np.asarray(v) for k2, v in mk.pair_history.items()}, info_k))
    return out


def _impact_member(plug: Plug, p_max, sv, dtype, pair_capacity_factor):
    """The impact state of `plug` (at rest) with its neighbour list allocated at the sweep's capacity."""
    from ..contact.model import zero_history

    state0, config = _with_capacity(*_impact_state(plug, p_max, sv, dtype), pair_capacity_factor)
    return state0.replace(wall_history=zero_history((config.neighbors.wall_capacity,),
                                                  state0.pair_history["tangential"].dtype)), config


def _in_ring(x, r, sv, dtype, **state_kw):
    """State and config of grains at `x` [m] (n, 3), radii `r` [m] (n,), in the ring on the plate."""
    R = 0.5 * sv["specimen_diameter"]
    top = float(x[:, 2].max()) + 4 * float(r.max())
    walls = make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, 1))],
                       cylinders=[dict(base=(0, 0, 0), axis=(0, 0, 1), radius=R, length=top)])
    m = 1.1 * R
    return make_state(x, r, walls=walls, box_lo=(-m, -m, -2 * float(r.max())), box_hi=(m, m, top), dtype=dtype,
                      **state_kw)


def _with_capacity(state, config, pair_capacity_factor):
    """`state` with its pair list reallocated at `pair_capacity_factor` x the default capacity
    (history carried by pair key), and the matching config."""
    from ..neighbors import allocate

    spec = dataclasses.replace(config.neighbors, pair_capacity=int(config.neighbors.pair_capacity * pair_capacity_factor))
    pairs, spec = allocate(state.position, state.radius, state.active, spec, walls=state.walls)
    hist = remap_history(state.pairs, pairs, state.pair_history, state.n)
    return state.replace(pairs=pairs, pair_history=hist), dataclasses.replace(config, neighbors=spec)


def _impact_speed(h_cm):
    if not h_cm > 0:
        raise ValueError(f"Scenario parameter 'drop_height_cm' = {h_cm} [cm] must be > 0")
    return math.sqrt(2 * 9.81 * h_cm / 100.0)


def measure_pile(x, r, active, plate_size):
    """Pile height at the centre [mm], ejecta distribution and counts beyond radii."""
    x, r, act = np.asarray(x, float), np.asarray(r, float), np.asarray(active, bool)
    rho = np.hypot(x[:, 0], x[:, 1])
    mass = r**3
    edges_mm = np.array([0, 5, 10, 20, 30, 40, 60, 1e9])
    frac = []
    for lo, hi in zip(edges_mm[:-1], edges_mm[1:]):
        sel = act & (rho * 1e3 >= lo) & (rho * 1e3 < hi)
        frac.append(float(mass[sel].sum() / mass.sum()))
    return {
        "pile_height_mm": measure.pile_height(x, r, act, centre_radius=1.0e-3) * 1e3,
        # Excludes material in flight above a gap (the same as pile_height_mm once at rest).
        "pile_height_contiguous_mm": measure.contiguous_height(x, r, act, centre_radius=1.0e-3) * 1e3,
        "ejecta_mass_fraction_by_radius_mm": {f"{int(lo)}-{'inf' if hi > 1e8 else int(hi)}": f for lo, hi, f in
                                              zip(edges_mm[:-1], edges_mm[1:], frac)},
        "grains_beyond_10mm": int(np.sum(act & (rho > 0.01))),
        "grains_beyond_20mm": int(np.sum(act & (rho > 0.02))),
        "grains_beyond_40mm": int(np.sum(act & (rho > 0.04))),
        "lost_particles": int(np.sum(~act)),
    }


def top_view_png(path, x, r, active, extent=0.12, title=""):
    """Top view of the splash, `extent` x `extent` [m] (paper Figs. 7-9 show 120 x 120 mm)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import EllipseCollection

    x, r = np.asarray(x) * 1e3, np.asarray(r) * 1e3
    act = np.asarray(active, bool)
    fig, ax = plt.subplots(figsize=(5, 5), dpi=120)
    order = np.argsort(x[act, 2])
    ec = EllipseCollection(2 * r[act][order], 2 * r[act][order], 0.0, units="xy", offsets=x[act][order][:, :2],
                           offset_transform=ax.transData, facecolors="saddlebrown", linewidths=0)
    ax.add_collection(ec)
    h = extent * 1e3 / 2
    ax.set_xlim(-h, h); ax.set_ylim(-h, h); ax.set_aspect("equal")
    ax.set_facecolor("#c8ccd0")
    ax.set_xlabel("x [mm]"); ax.set_ylabel("y [mm]"); ax.set_title(title)
    fig.tight_layout(); fig.savefig(path); plt.close(fig)


# Flores-Johnson et al. 2016, Table 2 (experiment, mean and sd; LS-DYNA) and Table 5 (LS-DYNA
# sweeps): pile height at the centre [mm] for the full 14 mm x 8 mm plug, keyed by
# (saturation [-], contact angle [deg], drop height [cm]). The experiment used theta of the real sand
# (the paper models it as 40 deg).
PAPER_EXPERIMENT_MM = {(0.1, 40.0, 25.0): (6.8, 0.4), (0.2, 40.0, 25.0): (7.4, 0.4), (0.3, 40.0, 25.0): (8.3, 0.5),
                       (0.1, 40.0, 75.0): (4.6, 0.6), (0.2, 40.0, 75.0): (5.0, 0.1), (0.3, 40.0, 75.0): (6.2, 0.2)}
PAPER_LSDYNA_MM = {
    **{(s, 40.0, 25.0): h for s, h in ((0.025, 5.2), (0.05, 5.4), (0.1, 5.4), (0.2, 5.5), (0.3, 5.7))},
    **{(0.1, a, 25.0): h for a, h in ((80.0, 4.0), (60.0, 5.1), (50.0, 5.2), (10.0, 5.7))},
    **{(s, 40.0, 75.0): h for s, h in ((0.025, 4.3), (0.05, 4.5), (0.1, 4.5), (0.2, 4.6), (0.3, 5.2))},
    **{(0.1, a, 75.0): h for a, h in ((80.0, 3.1), (60.0, 4.2), (50.0, 4.4), (10.0, 4.7))},
}


def table5_cases(heights_cm=(25.0, 75.0)) -> list[tuple[float, float, float]]:
    """Paper Table 5's cases as (saturation [-], contact angle [deg], drop height [cm]): S = 2.5-30 %
    at 40 deg and theta = 10-80 deg at S = 10 % (the shared point once), at each height."""
    out = []
    for h in heights_cm:
        out += [(s, 40.0, float(h)) for s in (0.025, 0.05, 0.1, 0.2, 0.3)]
        out += [(0.1, a, float(h)) for a in (10.0, 50.0, 60.0, 80.0)]
    return out


def sweep(out: str, saturations=(0.1,), contact_angles_deg=(40.0,), heights_cm=(25.0,), scale: str = "small",
          seed: int = 0, dtype: str = "float32", progress: bool = True, pair_capacity_factor: float = 2.0,
          cases=None, cache: bool = True, prep_physics: dict | None = None, resume: bool = False,
          **overrides) -> list[dict]:
    """Run every (saturation, contact angle, drop height) case as one batched computation.

    The cases are the product of the three lists, or, when `cases` is given, exactly those
    (saturation [-], contact angle [deg], drop height [cm]) triples: paper Table 5 is two
    one-parameter sweeps (S at 40 deg, theta at S = 0.1), not a product. `cache`: reuse a plug
    prepared earlier with the same specimen fields, dry physics and seed (`prepare_plug`).
    `prep_physics`: physics overrides (Params names) for the dry plug preparation only, e.g. to
    study the impact under another NDAMP from one cached plug; default: the impact's physics.

    Every frame also writes `out/checkpoint.npz` (the complete state of every case, contact history
    included). `resume=True` continues the sweep in `out` from it: the same call with a larger
    `max_time` extends a finished run; after a crash it loses at most one output interval. A
    resumed sweep must have the same cases, physics and scenario fields (except `max_time` and
    `rest_ke_per_grain`, the stopping rules).

    One dry plug is prepared; every case starts from it with its own VOL (eqs. 14-15 on the plug's
    porosity and coordination), contact angle and impact speed, and first rests `bond_time` in
    the ring with its bridges on (all cases as one batch; the table's `plug.bonding` reports each
    case's coordination and kinetic energy after it). Writes `out/table.csv`, `out/table.json` and
    one folder per case (summary.json, trajectory.h5, top_view.png). Returns the table rows.
    The batch is split over all devices when their number divides the case count (table.json's
    `devices` says over how many it ran).
    """
    clock = Clock()
    if cases is not None:
        cases = [tuple(float(v) for v in c) for c in cases]
        if not cases or any(len(c) != 3 for c in cases):
            raise ValueError(f"Sweep field 'cases' = {cases!r} must be a non-empty list of "
                             "(saturation [-], contact_angle_deg [deg], drop_height_cm [cm]) triples")
        saturations = list(dict.fromkeys(c[0] for c in cases))
        contact_angles_deg = list(dict.fromkeys(c[1] for c in cases))
        heights_cm = list(dict.fromkeys(c[2] for c in cases))
    for s in saturations:
        if not 0 < float(s) < 1:
            raise ValueError(f"Sweep field 'saturation' = {s} [-] must lie in (0, 1)")
    for a in contact_angles_deg:
        if not 0 <= float(a) < 90:
            raise ValueError(f"Sweep field 'contact_angle_deg' = {a} [deg] must lie in [0, 90)")
    phys, scen = split_overrides(overrides, PARAMETERS)
    sv = resolve(PARAMETERS, scale, {**scen, "saturation": float(saturations[0])})
    for name in ("capillary_walls", "capillary_on_contact", "rolling_constant_torque"):
        if sv[name] not in (0, 1):
            raise ValueError(f"Scenario parameter '{name}' = {sv[name]} [-] must be 0 or 1")
    if not sv["bond_time"] >= 0:
        raise ValueError(f"Scenario parameter 'bond_time' = {sv['bond_time']} [s] must be >= 0")
    if resume and not os.path.exists(os.path.join(out, "checkpoint.npz")):
        raise ValueError(f"Sweep field 'resume' = True but there is no checkpoint {os.path.join(out, 'checkpoint.npz')}")
    dt_ = jnp.float32 if dtype == "float32" else jnp.float64
    base = make_physics(phys, dt_)
    prep_base = make_physics({**phys, **(prep_physics or {})}, dt_) if prep_physics else base
    prepare_out(out)
    plug = prepare_plug(sv, prep_base, dtype, seed, progress, cache=cache)
    stats = {**_specimen_stats(plug, sv), "plug_preparation": {**plug.info, "physics_overrides": dict(prep_physics or {})}}
    if cases is None:
        cases = list(itertools.product([float(s) for s in saturations], [float(a) for a in contact_angles_deg],
                                       [float(h) for h in heights_cm]))
    vols = [_vol({**sv, "saturation": s}, stats) for s, _, _ in cases]
    for (s, a, h), v in zip(cases, vols):
        if not 0 < v <= 1:
            raise ValueError(f"Saturation {s} gives VOL = {v:.3g}, outside (0, 1] (eq. 13)")
        _impact_speed(h)
    p_max = base.replace(VOL=max(vols), contact_angle=math.radians(max(a for _, a, _ in cases)))
    plist = [resolve_params(base.replace(VOL=v, contact_angle=math.radians(a)), plug.radius)
             for (s, a, h), v in zip(cases, vols)]
    dt = min(float(p.dt) for p in plist)
    plist = [p.replace(dt=dt) for p in plist]
    bonded = sv["bond_time"] > 0 and not resume  # a resumed sweep restores its bonded states
    plugs = _bond(plug, sv, p_max, plist, dtype, progress, pair_capacity_factor) if bonded else [plug] * len(cases)
    if bonded:
        stats["bonding"] = [{k: v for k, v in pl.info.items() if "bond" in k} for pl in plugs]
    members = []
    for k, (pl, p, (s, a, h)) in enumerate(zip(plugs, plist, cases)):
        if bonded or k == 0:  # unbonded, the cases share one plug and differ in velocity only
            state0, config = _impact_member(pl, p_max, sv, dtype, pair_capacity_factor)
        check_range(state0, p, config)
        members.append(state0.replace(velocity=jnp.zeros_like(state0.velocity).at[:, 2].set(-_impact_speed(h))))
    if bonded and len(members) > 1:
        from ..batch import harmonise
        members, config = harmonise(members, config, 1.0, 1.0)
    ckpt_path = os.path.join(out, "checkpoint.npz")
    meta = json.loads(json.dumps({"cases": cases, "VOL": vols, "time_step_s": dt, "dtype": dtype, "seed": seed,
                                  "scale": scale, "params": [p.to_dict() for p in plist],
                                  "scenario": {k: v for k, v in sv.items() if k not in _RESUME_MAY_CHANGE}},
                                 default=str))
    t_resume, steps_done = None, 0
    if resume:
        members, config, t_resume, steps_done = _resume(ckpt_path, meta, members, config)
    # Capillary binding of each plug at impact against its impact energy (the energy budget of
    # results/capillary_range; not known for a resumed run, whose states are later ones).
    binding = [None if resume else _binding(m, p, _impact_speed(h)) for m, p, (s, a, h) in zip(members, plist, cases)]
    states = _shard(_stack(members), len(cases))
    params_b = _shard(_stack(plist), len(cases))
    folders = []
    writers = []
    for k, (s, a, h) in enumerate(cases):
        d = os.path.join(out, f"S{s:g}_theta{a:g}_h{h:g}")
        os.makedirs(d, exist_ok=True)
        folders.append(d)
        writers.append(TrajectoryWriter(os.path.join(d, "trajectory.h5"), config, plist[k],
                                        extra_attrs={"scenario": "drop", "case": {"saturation": s, "contact_angle_deg": a,
                                                                                   "drop_height_cm": h}},
                                        append_after=t_resume))
    n = state0.n
    rest = sv["rest_ke_per_grain"] * n
    ke_b = jax.jit(jax.vmap(kinetic_energy))
    # The rest rule is translational (see `simulate.translational_kinetic_energy`).
    tke_b = jax.jit(jax.vmap(translational_kinetic_energy))

    every = max(1, int(round(sv["output_interval"] / dt)))
    # Chunks are short (progress, and an overflow re-runs only its chunk); a frame is written
    # every `per_frame` chunks (about `output_interval`) and at the end.
    per_frame = -(-every // _MAX_CHUNK)
    chunk = max(1, every // per_frame)
    # Counted in steps (the float32 clock drifts by steps over 1e6 of them).
    n_steps = max(0, int(math.ceil(sv["max_time"] / dt)) - steps_done)
    count = [0]

    def write_frame(b):
        ms = [_member(b, k) for k in range(len(cases))]
        for w, m in zip(writers, ms):
            w.append(m)
        _checkpoint.save(ckpt_path, ms, meta)

    def on_chunk(b):
        count[0] += 1
        if count[0] % per_frame == 0:
            write_frame(b)

    if t_resume is None:
        write_frame(states)
    states, config, info = run_batched(states, params_b, config, n_steps, chunk=chunk,
                                       on_chunk=on_chunk, progress=progress, label="drop sweep",
                                       stop_when=lambda b: bool(np.all(np.asarray(tke_b(b, params_b)) < rest)))
    if count[0] % per_frame:
        write_frame(states)
    for w in writers:
        w.close()
    rows = []
    kes = np.asarray(ke_b(states, params_b))
    tkes = np.asarray(tke_b(states, params_b))
    for k, ((s, a, h), v) in enumerate(zip(cases, vols)):
        m = _member(states, k)
        res = measure_pile(m.position, m.radius, m.active, sv["plate_size"])
        summary = {"scenario": "drop", "scale": scale, "seed": seed, "jaxdem_version": __version__, "dtype": dtype,
                   "saturation": s, "contact_angle_deg": a, "drop_height_cm": h, "impact_velocity_m_per_s": _impact_speed(h),
                   "VOL": v, **{k2: v2 for k2, v2 in stats.items()}, "time_step_s": dt, "steps": info["steps"],
                   "simulated_time_s": float(m.time), "kinetic_energy_J": float(kes[k]),
                   "translational_kinetic_energy_J": float(tkes[k]), "at_rest": bool(tkes[k] < rest),
                   "parameters": plist[k].to_dict(), "scenario_parameters": sv, **res,
                   "wall_time_s": clock.elapsed(), "particle_steps_per_s": info["particle_steps_per_s"],
                   "batch_size": len(cases), "status": Status.describe(int(m.status)),
                   "resumed_from_time_s": t_resume, **(binding[k] or {})}
        write_summary(os.path.join(folders[k], "summary.json"), summary)
        top_view_png(os.path.join(folders[k], "top_view.png"), m.position, m.radius, m.active, sv["plate_size"],
                     f"h = {h:g} cm, S = {s * 100:g} %, theta = {a:g} deg")
        rows.append({"saturation": s, "contact_angle_deg": a, "drop_height_cm": h, "VOL": v,
                     "pile_height_mm": res["pile_height_mm"],
                     "pile_height_contiguous_mm": res["pile_height_contiguous_mm"],
                     "pile_height_over_plug_height": res["pile_height_mm"] / (sv["specimen_height"] * 1e3),
                     "paper_ls_dyna_mm": PAPER_LSDYNA_MM.get((s, a, h)),
                     "paper_experiment_mm": (PAPER_EXPERIMENT_MM.get((s, a, h)) or (None,))[0],
                     "grains_beyond_20mm": res["grains_beyond_20mm"],
                     "capillary_binding_over_impact_kinetic_energy":
                         (binding[k] or {}).get("capillary_binding_over_impact_kinetic_energy"),
                     "lost_particles": res["lost_particles"], "at_rest": bool(tkes[k] < rest), "folder": os.path.basename(folders[k])})
    with open(os.path.join(out, "table.csv"), "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=list(rows[0]))
        wr.writeheader()
        wr.writerows(rows)
    write_summary(os.path.join(out, "table.json"), {"rows": rows, "plug": stats, "wall_time_s": clock.elapsed(),
                                                    "particle_steps_per_s": info["particle_steps_per_s"], "scale": scale,
                                                    "devices": _shard_count(len(cases))})
    return rows


def check_resume_meta(saved: dict, meta: dict, path: str = "checkpoint") -> None:
    """Refuse to resume a checkpoint whose cases, physics or scenario differ from this call's
    (`ValueError` naming the field); only the stopping rules `_RESUME_MAY_CHANGE` may change
    (`_common.check_resume_meta`)."""
    _check_resume_meta(saved, meta, PARAMETERS, _RESUME_MAY_CHANGE, path, what="Sweep")


def _binding(state, params, v_impact) -> dict:
    """Grain-grain capillary binding of `state` [J] (`measure.capillary_binding_energy`) and its
    ratio to the kinetic energy of the grains at the impact speed `v_impact` [m/s]."""
    act = np.asarray(state.active, bool)
    r = np.asarray(state.radius, float)
    e = measure.capillary_binding_energy(state.position, r, state.pairs.i, state.pairs.j,
                                         surface_tension=params.surface_tension,
                                         contact_angle=params.contact_angle, vol=params.VOL, active=act)
    ke = 0.5 * float(np.sum(np.asarray(sphere_mass(r[act], params.density), float))) * v_impact**2
    return {"capillary_binding_energy_J": e, "capillary_binding_over_impact_kinetic_energy": e / ke}


def _resume(path, meta, members, config):
    """Members restored from the checkpoint `path` of the same sweep; (members, config, time [s], steps done)."""
    from ..batch import harmonise

    arrays, saved = _checkpoint.load(path)
    check_resume_meta(saved, meta, path)
    restored = []
    for m, a in zip(members, arrays):
        st, config = _checkpoint.restore_state(m, a, config)
        restored.append(st)
    restored, config = harmonise(restored, config, 1.0, 1.0)
    return restored, config, float(max(float(a["time"]) for a in arrays)), int(max(int(a["step"]) for a in arrays))


def run_drop(out: str, scale: str = "small", seed: int = 0, dtype: str = "float32", progress: bool = True,
             resume: bool = False, **overrides) -> dict:
    """One drop test (a sweep of one case); writes the contract into `out` and returns its summary.
    `resume=True` continues the run in `out` from its checkpoint (see `sweep`)."""
    phys, scen = split_overrides(overrides, PARAMETERS)
    s = float(scen.pop("saturation", PARAMETERS["saturation"].small))
    h = float(scen.pop("drop_height_cm", PARAMETERS["drop_height_cm"].small))
    a = math.degrees(float(phys.pop("contact_angle", math.radians(40.0))))
    case = os.path.join(out, f"S{s:g}_theta{a:g}_h{h:g}")
    if resume and os.path.exists(os.path.join(out, "trajectory.h5")):
        # The trajectory goes back into the sweep's case folder to be continued there.
        os.makedirs(case, exist_ok=True)
        for name in ("trajectory.h5", "trajectory.xdmf"):
            if os.path.exists(os.path.join(out, name)):
                os.replace(os.path.join(out, name), os.path.join(case, name))
    rows = sweep(out, [s], [a], [h], scale=scale, seed=seed, dtype=dtype, progress=progress, resume=resume, **phys, **scen)
    case = os.path.join(out, rows[0]["folder"])
    for name in ("summary.json", "top_view.png"):
        os.replace(os.path.join(case, name), os.path.join(out, name))
    for name in ("trajectory.h5", "trajectory.xdmf"):
        if os.path.exists(os.path.join(case, name)):
            os.replace(os.path.join(case, name), os.path.join(out, name))
    os.rmdir(case)
    with open(os.path.join(out, "summary.json")) as f:
        return json.load(f)
