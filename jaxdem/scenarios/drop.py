"""Drop test (Flores-Johnson et al. 2016, sections 2.3 and 4.2; docs/scenarios.md, "Drop").

A plug of river sand (Table 4 sizes) shaped by the 14 mm x 8 mm ring is settled dry (cached:
`prepare_plug`); its capillary bridges are switched on (eqs. 11-15, VOL from the plug's porosity
and coordination) while it rests in the ring (phase `bond`); then it is given the impact velocity
sqrt(2 g h) with its bottom just above a bare plate (the free fall has no contacts to resolve)
and runs until the pile is at rest (phase `impact`). Any number of (saturation, contact angle,
height) cases run as one batch (`sweep`); `run_drop` is the one-case run.
"""

from __future__ import annotations

import itertools
import math
import os

import jax
import jax.numpy as jnp
import numpy as np

from .. import measure
from ..batch import harmonise, member, shard, shard_count, stack
from ..contact.capillary import vol_from_saturation
from ..experiment import Field, Phase, Run, Trajectories, law_fields, laws_of, nonnegative, positive, switch, top_view_png
from ..simulate import check_range, kinetic_energy, resolve_params, translational_kinetic_energy
from ..state import Status
from ..transfer import carry_history, reallocate
from .drop_plug import in_ring, on_plate, prepare_plug, ring_top, specimen_stats

FIELDS = {
    "specimen_diameter": positive(7.0e-3, 14.0e-3, "m", "diameter of the ring that shapes the plug"),
    "specimen_height": positive(4.0e-3, 8.0e-3, "m", "length of the ring (plug height)"),
    "dry_density": positive(1410.0, 1410.0, "kg/m^3", "dry density of the plug (sets the grain count: 1.74 g at "
                            "full scale)"),
    "size_scale": positive(2.0, 1.0, "-", "factor on every grain diameter (capillary cohesion against inertia falls "
                           "as 1/size_scale^2: use 1 for wet trends)"),
    "n_particles": nonnegative(0, 0, "-", "grain count; 0 = from dry_density and the ring volume"),
    "saturation": Field(0.10, 0.10, "-", "water saturation S in (0, 1), eqs. (14)-(15)", lo=0, hi=1, lo_open=True,
                        hi_open=True),
    "coordination": nonnegative(0.0, 0.0, "-", "nc of eq. (15); 0 = measured on the prepared plug"),
    "drop_height_cm": positive(25.0, 25.0, "cm", "drop height h (impact speed sqrt(2 g h))"),
    "plate_size": positive(0.12, 0.12, "m", "side of the square steel plate (domain); grains beyond are counted lost"),
    "prep_time": nonnegative(0.06, 0.08, "s", "settling time of the dry plug in the ring"),
    "max_time": nonnegative(0.04, 0.3, "s", "longest simulated time after impact"),
    "rest_ke_per_grain": nonnegative(1e-12, 1e-13, "J", "run stops when the mean translational kinetic energy per "
                                     "grain falls below this (a grain spinning in place keeps its rotational energy)"),
    "output_interval": positive(2.0e-3, 5.0e-3, "s", "simulated time between trajectory frames"),
    "capillary_walls": switch(0, "1 = liquid bridges between grains and the plate too (sphere-plane, "
                              "docs/physics.md §3); 0 = grain-grain only, as LS-DYNA"),
    "capillary_on_contact": switch(0, "1 = a bridge forms only on contact and lasts to rupture; 0 = exists "
                                   "whenever the gap is below d_crit, as LS-DYNA"),
    "bond_time": nonnegative(0.005, 0.005, "s", "longest time the dry-settled plug rests in its ring on the plate "
                             "with its bridges on (each case's S and theta) before the impact (earlier once at "
                             "rest); 0 = the bridges are switched on at the impact"),
    **law_fields("in the bonding and the impact (the dry plug is prepared with the default spring)"),
}
PRECISION = "float32"  # an impact: overlaps are large
MAY_CHANGE_ON_RESUME = ("max_time", "rest_ke_per_grain")  # stopping rules, not physics

# The reduced plug of the wet-trend studies: the paper's grains in a 5 mm x 3 mm ring, 1,367
# grains, nc of eq. (15) given as the paper's 5.5.
REDUCED_PLUG = dict(size_scale=1.0, specimen_diameter=5e-3, specimen_height=3e-3, coordination=5.5)

_MAX_CHUNK = 2000  # steps per jitted call of a batch
_DERIVED = ("VOL", "contact_angle", "dt", "time_step_s")  # per case, from the plug

# Flores-Johnson et al. 2016, Table 2 (experiment: mean, sd) and Table 5 (LS-DYNA): pile height at
# the centre [mm] of the full 14 mm x 8 mm plug by (saturation [-], contact angle [deg], height [cm]).
PAPER_EXPERIMENT_MM = {(0.1, 40.0, 25.0): (6.8, 0.4), (0.2, 40.0, 25.0): (7.4, 0.4), (0.3, 40.0, 25.0): (8.3, 0.5),
                       (0.1, 40.0, 75.0): (4.6, 0.6), (0.2, 40.0, 75.0): (5.0, 0.1), (0.3, 40.0, 75.0): (6.2, 0.2)}
PAPER_LSDYNA_MM = {
    **{(s, 40.0, 25.0): h for s, h in ((0.025, 5.2), (0.05, 5.4), (0.1, 5.4), (0.2, 5.5), (0.3, 5.7))},
    **{(0.1, a, 25.0): h for a, h in ((80.0, 4.0), (60.0, 5.1), (50.0, 5.2), (10.0, 5.7))},
    **{(s, 40.0, 75.0): h for s, h in ((0.025, 4.3), (0.05, 4.5), (0.1, 4.5), (0.2, 4.6), (0.3, 5.2))},
    **{(0.1, a, 75.0): h for a, h in ((80.0, 3.1), (60.0, 4.2), (50.0, 4.4), (10.0, 4.7))},
}


def table5_cases(heights_cm=(25.0, 75.0)) -> list[tuple[float, float, float]]:
    """Paper Table 5's cases (saturation [-], contact angle [deg], drop height [cm]): S = 2.5-30 %
    at 40 deg and theta = 10-80 deg at S = 10 % (the shared point once), at each height."""
    out = []
    for h in heights_cm:
        out += [(s, 40.0, float(h)) for s in (0.025, 0.05, 0.1, 0.2, 0.3)]
        out += [(0.1, a, float(h)) for a in (10.0, 50.0, 60.0, 80.0)]
    return out


def _impact_speed(h_cm) -> float:
    return math.sqrt(2 * 9.81 * h_cm / 100.0)


def _cases(saturations, contact_angles_deg, heights_cm, cases):
    if cases is None:
        cases = itertools.product(saturations, contact_angles_deg, heights_cm)
    cases = [tuple(float(v) for v in c) for c in cases]
    if not cases or any(len(c) != 3 for c in cases):
        raise ValueError(f"Sweep field 'cases' = {cases!r} must be a non-empty list of "
                         "(saturation [-], contact_angle_deg [deg], drop_height_cm [cm]) triples")
    for s, a, h in cases:
        FIELDS["saturation"].cast("saturation", s, "small")
        FIELDS["drop_height_cm"].cast("drop_height_cm", h, "small")
        if not 0 <= a < 90:
            raise ValueError(f"Sweep field 'contact_angle_deg' = {a} [deg] must lie in [0, 90)")
    return cases


def sweep(out: str, saturations=(0.1,), contact_angles_deg=(40.0,), heights_cm=(25.0,), scale: str = "small",
          seed: int = 0, dtype: str = "float32", progress: bool = True, pair_capacity_factor: float = 2.0,
          cases=None, cache: bool = True, prep_physics: dict | None = None, resume: bool = False,
          overwrite: bool = False, single: bool = False, **overrides) -> list[dict]:
    """Run every (saturation, contact angle, drop height) case as one batched computation.

    The cases are the product of the three lists, or exactly the `cases` triples (saturation [-],
    contact angle [deg], drop height [cm]). `cache`: reuse a dry plug prepared earlier with the
    same inputs. `prep_physics`: physics overrides for the dry plug only (default: the impact's).
    `out/checkpoint.npz` holds every case's complete state after every chunk; `resume=True`
    continues from it (the same call; a larger `max_time` extends it); `overwrite` replaces an
    earlier run in `out` (otherwise refused). Writes `out/table.csv`,
    `out/table.json` and per case summary.json, trajectory.h5, top_view.png: in one folder per
    case, or (`single`, one case) in `out` itself. Returns the table rows. The batch is split
    over all devices when their number divides the case count.
    """
    cases = _cases(saturations, contact_angles_deg, heights_cm, cases)
    overrides = {**overrides, "saturation": cases[0][0]}
    runner = Run("drop", FIELDS, out, scale=scale, seed=seed, dtype=dtype, progress=progress, resume=resume,
                 overwrite=overwrite, may_change=MAY_CHANGE_ON_RESUME, overrides=overrides)
    sv = runner.sv
    prep_base = runner.params.replace(**{k: float(v) for k, v in (prep_physics or {}).items()})
    if runner.resume:  # everything but what the plug decides, before the plug is prepared or cached
        runner.check_resume(runner.identity([runner.params] * len(cases), cases=cases), derived=_DERIVED)
    plug = prepare_plug(sv, prep_base, dtype, seed, progress, cache=cache, runner=runner, members=len(cases))
    stats = {**specimen_stats(plug, sv), "plug_preparation": {**plug.info, "physics_overrides": dict(prep_physics or {})}}
    vols = [vol_from_saturation(s, stats["porosity"], stats["coordination_number"], stats["mean_radius_m"],
                                stats["specimen_volume_m3"], stats["particle_count"]) for s, _, _ in cases]
    for (s, _, _), v in zip(cases, vols):
        if not 0 < v <= 1:
            raise ValueError(f"Saturation {s} gives VOL = {v:.3g}, outside (0, 1] (eq. 13)")
    base = runner.params
    p_max = base.replace(VOL=max(vols), contact_angle=math.radians(max(a for _, a, _ in cases)))
    plist = [resolve_params(base.replace(VOL=v, contact_angle=math.radians(a)), plug.radius)
             for (s, a, h), v in zip(cases, vols)]
    dt = min(float(p.dt) for p in plist)
    plist = [p.replace(dt=dt) for p in plist]
    params_b = shard(stack(plist), len(cases))
    identity = runner.identity(plist, cases=cases, VOL=vols, time_step_s=dt)
    if runner.resume:
        runner.check_resume(identity)
    runner.prepare_out()
    bridges = "lsdyna_on_contact" if sv["capillary_on_contact"] else "lsdyna"
    wet_kw = dict(params=p_max)
    rest = lambda b: bool(np.all(np.asarray(tke_b(b, params_b)) < sv["rest_ke_per_grain"] * plug.n))
    tke_b = jax.jit(jax.vmap(translational_kinetic_energy))
    bonded = sv["bond_time"] > 0

    # The domain of each phase, fixed when the phase starts (a resumed run rebuilds the same).
    geometry = dict(runner.saved["geometry"]) if runner.resume else {"bond": ring_top(plug.position, plug.radius)}

    def make(phase, x, r, **kw):
        if phase == "bond":
            return in_ring(sv, dtype, x, r, geometry["bond"], laws=laws_of(sv, capillary=bridges), **wet_kw, **kw)
        return on_plate(sv, dtype, x, r, geometry["impact"], **wet_kw, **kw, laws=laws_of(
            sv, capillary=bridges, capillary_wall="sphere_plane" if sv["capillary_walls"] else "none"))

    def impact(run_, states, config):
        """Every case's plug lifted just above the bare plate at its impact velocity, bridges and
        springs carried over (the same grains and pairs; no wall contacts yet)."""
        out_members = []
        for k, (s, a, h) in enumerate(cases):
            pl = member(states, k) if bonded else plug
            x = np.asarray(pl.position, float).copy()
            r = np.asarray(pl.radius, float)
            x[:, 2] += -float((x[:, 2] - r).min()) + 0.25 * float(r.max())
            geometry["impact"] = float(x[:, 2].max()) + 0.02
            st, cfg = make("impact", x, r)
            st, cfg = reallocate(carry_history(pl, st, walls=False), cfg, pair_capacity_factor)
            check_range(st, plist[k], cfg)
            out_members.append(st.replace(velocity=jnp.zeros_like(st.velocity).at[:, 2].set(-_impact_speed(h))))
            if not bonded:
                break
        if not bonded:
            out_members = [out_members[0].replace(velocity=jnp.zeros_like(out_members[0].velocity).at[:, 2].set(
                -_impact_speed(h))) for _, _, h in cases]
        elif len(out_members) > 1:
            out_members, cfg = harmonise(out_members, cfg, 1.0, 1.0)
        binding.extend(measure.capillary_binding(m_, p, _impact_speed(h)) for m_, p, (_, _, h) in zip(out_members, plist, cases))
        return shard(stack(out_members), len(cases)), cfg

    folders = [out if single else os.path.join(out, f"S{s:g}_theta{a:g}_h{h:g}") for s, a, h in cases]
    every = max(1, int(round(sv["output_interval"] / dt)))
    # Short chunks (progress, and an overflow re-runs only its chunk); a frame every `per_frame`.
    per_frame = -(-every // _MAX_CHUNK)
    count, binding, bond_info = [0], [], []
    traj = Trajectories(runner, [os.path.join(f, "trajectory.h5") for f in folders], plist,
                        [{"scenario": "drop", "case": {"saturation": s, "contact_angle_deg": a, "drop_height_cm": h}}
                         for s, a, h in cases], phase="impact")
    write_frame = lambda b: traj.append(b, batch=True)

    def start_impact(run_, b, cfg):
        if bonded:
            bond_info.extend(_bond_info(b, plist, plug))
        b, runner.config = impact(run_, b, cfg)
        write_frame(b)
        return b, runner.config

    def on_chunk(b):
        count[0] += 1
        if count[0] % per_frame == 0:
            write_frame(b)

    states = config = None
    if bonded and not runner.resume:
        st, config = make("bond", plug.position, plug.radius)
        st, config = reallocate(carry_history(plug, st, walls=False), config, pair_capacity_factor)
        states = shard(stack([st] * len(cases)), len(cases))
    phases = ([Phase("bond", int(math.ceil(sv["bond_time"] / dt)), _MAX_CHUNK, stop_when=rest)] if bonded else []) + [
        Phase("impact", int(math.ceil(sv["max_time"] / dt)), max(1, every // per_frame), start=start_impact,
              stop_when=rest, on_chunk=on_chunk)]
    with traj:
        states, config, info = runner.phases(states, config, params_b, phases, batch=True,
                                             meta={**identity, "geometry": geometry}, make=make)
        if count[0] % per_frame:
            write_frame(states)
    info = info["impact"]
    return _report(runner, cases, vols, plist, params_b, states, stats, bond_info, binding, folders, info, single)


def _bond_info(states, plist, plug):
    out = []
    for k, p in enumerate(plist):
        m = member(states, k)
        xs, rs = np.asarray(m.position, float), np.asarray(m.radius, float)
        out.append({"bond_steps": int(m.step), "kinetic_energy_after_bond_J": float(kinetic_energy(m, p)),
                    "coordination_number_after_bond": measure.coordination_number(xs, rs, m.pairs.i, m.pairs.j),
                    "plug_height_after_bond_mm": measure.column_height(xs, rs) * 1e3})
    return out


def _report(runner, cases, vols, plist, params_b, states, stats, bond_info, binding, folders, info, single):
    sv = runner.sv
    kes = np.asarray(jax.jit(jax.vmap(kinetic_energy))(states, params_b))
    tkes = np.asarray(jax.jit(jax.vmap(translational_kinetic_energy))(states, params_b))
    rest = sv["rest_ke_per_grain"] * states.position.shape[1]
    if bond_info:
        stats = {**stats, "bonding": bond_info}
    rows = []
    for k, ((s, a, h), v) in enumerate(zip(cases, vols)):
        m = member(states, k)
        res = measure.splash(m.position, m.radius, m.active)
        b = binding[k] if binding else {}
        summary = {**runner.header(), "saturation": s, "contact_angle_deg": a, "drop_height_cm": h,
                   "impact_velocity_m_per_s": _impact_speed(h), "VOL": v, **stats, "time_step_s": float(plist[k].dt),
                   "steps": info["steps"], "simulated_time_s": float(m.time), "kinetic_energy_J": float(kes[k]),
                   "translational_kinetic_energy_J": float(tkes[k]), "at_rest": bool(tkes[k] < rest),
                   "parameters": plist[k].to_dict(runner.config.laws), "scenario_parameters": sv, **res,
                   "wall_time_s": runner.elapsed(), "particle_steps_per_s": info["particle_steps_per_s"],
                   "batch_size": len(cases), "status": Status.describe(int(m.status)),
                   "resumed_from_time_s": runner.resumed_at, **b}
        runner.finish(summary, folders[k])
        top_view_png(os.path.join(folders[k], "top_view.png"), m.position, m.radius, m.active, sv["plate_size"],
                     f"h = {h:g} cm, S = {s * 100:g} %, theta = {a:g} deg")
        rows.append({"saturation": s, "contact_angle_deg": a, "drop_height_cm": h, "VOL": v,
                     "pile_height_mm": res["pile_height_mm"], "pile_height_contiguous_mm": res["pile_height_contiguous_mm"],
                     "pile_height_over_plug_height": res["pile_height_mm"] / (sv["specimen_height"] * 1e3),
                     "paper_ls_dyna_mm": PAPER_LSDYNA_MM.get((s, a, h)),
                     "paper_experiment_mm": (PAPER_EXPERIMENT_MM.get((s, a, h)) or (None,))[0],
                     "grains_beyond_20mm": res["grains_beyond_20mm"],
                     "capillary_binding_over_impact_kinetic_energy": b.get("capillary_binding_over_impact_kinetic_energy"),
                     "lost_particles": res["lost_particles"], "at_rest": bool(tkes[k] < rest),
                     "folder": os.path.relpath(folders[k], runner.out)})
    runner.write_table(rows, plug=stats, wall_time_s=runner.elapsed(), particle_steps_per_s=info["particle_steps_per_s"],
                       scale=runner.scale, devices=shard_count(len(cases)))
    runner._manifest(status="finished", wall_time_s=runner.elapsed())
    return rows


def run_drop(out: str, scale: str = "small", seed: int = 0, dtype: str = "float32", progress: bool = True,
             resume: bool = False, overwrite: bool = False, **overrides) -> dict:
    """One drop test: summary.json, trajectory.h5 and top_view.png in `out`; returns the summary.
    `resume=True` continues the run in `out` from its checkpoint (see `sweep`)."""
    s = overrides.pop("saturation", FIELDS["saturation"].default(scale))
    h = overrides.pop("drop_height_cm", FIELDS["drop_height_cm"].default(scale))
    a = overrides.pop("contact_angle_deg", None)
    if a is None:
        a = math.degrees(float(overrides.pop("contact_angle", math.radians(40.0))))
    case = [tuple(FIELDS[n].cast(n, v, scale) for n, v in (("saturation", s), ("drop_height_cm", h)))]
    sweep(out, scale=scale, seed=seed, dtype=dtype, progress=progress, resume=resume, overwrite=overwrite, single=True,
          cases=[(case[0][0], float(a), case[0][1])], **overrides)
    import json

    with open(os.path.join(out, "summary.json")) as f:
        return json.load(f)
