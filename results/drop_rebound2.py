"""Does the contact law make the reduced-scale wet plug rebound? Single 2 ms runs from the cached
plug of results/drop_reduced.py (S = 0.1, theta = 40 deg, h = 25 cm), one change each at impact
(the plug itself is the cached one, prepared with the default physics: `prep_physics`).

Variants: NDAMP/TDAMP 0.9 and 0.99, dt halved (TSSFAC 0.05), no friction (fric = frics = fricd
= 0), each friction off alone, grain-grain friction 0.3 or 0.15, no bridges (surface tension 0),
contacts 10x stiffer or softer (NORMK 0.1, 0.001),
the constant rolling torque (`rolling_constant_torque`, type A, instead of the rolling spring),
the plate contact alone critically damped or 10x / 100x softer (patched, see PLATE), and "unclipped": the normal dashpot may pull while overlapped (FN = Kn d + Dn d_dot, not
clipped at 0; e = exp(-pi zeta / sqrt(1 - zeta^2)) = 0.046 at zeta 0.7). The unclipped law is
patched into the contact model here, for this diagnosis only.

Prints per frame: the mass-weighted mean vz of the grains within 1 mm of the axis, of the whole
plug (centre of mass), the kinetic energy over the impact energy, and rho90.
Usage: python results/drop_rebound2.py OUT [variant,variant,...]
(one process per variant: a patched law must not meet a cached compilation)
"""
import json
import os
import sys

import jax.numpy as jnp
import numpy as np

import dataclasses

from jaxdem import forces as _forces
from jaxdem.contact import model as _model
from jaxdem.contact.mixing import mix_particle_wall as _mix_wall
from jaxdem.contact.normal import normal_damping_coefficient
from jaxdem.io import read_trajectory
from jaxdem.params import make_params
from jaxdem.scenarios import drop

out = sys.argv[1]
common = dict(**drop.REDUCED_PLUG, bond_time=0.0, max_time=0.002,
              output_interval=2.5e-4, pair_capacity_factor=1.3, progress=False)
defaults = make_params()
variants = {
    "baseline": {},
    "ndamp0.9": dict(NDAMP=0.9, TDAMP=0.9),
    "ndamp0.99": dict(NDAMP=0.99, TDAMP=0.99),
    "dt_half": dict(TSSFAC=0.05),
    "frictionless": dict(fric=0.0, frics=0.0, fricd=0.0),
    "unclipped": {},
    "no_grain_friction": dict(fric=0.0),
    "no_wall_friction": dict(frics=0.0, fricd=0.0),
    "no_rolling_friction": dict(fricr=0.0),
    "no_bridges": dict(surface_tension=0.0),
    "normk0.1": dict(NORMK=0.1),
    "constant_rolling": dict(rolling_constant_torque=1),
    "plate_critical": {},
    "plate_soft10": {},
    "plate_soft100": {},
    # Eighth session: the paper cites fric = 0.6 to Uesugi & Kishida 1986, a sand-on-steel interface
    # friction, and frics = 0.3 to Karajan 2012; if LS-DYNA's particle-particle friction was 0.3,
    # the grain-grain Coulomb limit is half ours. Dose-response in the grain-grain friction alone:
    "grain_fric0.3": dict(fric=0.3),
    "grain_fric0.15": dict(fric=0.15),
    # Softer grain contacts (NORMK 10x lower than the default; the 10x stiffer case is normk0.1).
    "normk0.001": dict(NORMK=0.001),
}
# Plate-contact variants (patched, this diagnosis only): LS-DYNA's DES-to-surface coupling has its
# own damping and penalty scale; here the grain-plate contact gets critical damping (NDAMP = TDAMP
# = 1 on the plate only) or a 10x / 100x softer normal (and tangential) spring on the plate only.
PLATE = {"plate_critical": dict(ndamp=1.0, tdamp=1.0), "plate_soft10": dict(stiffness=0.1),
         "plate_soft100": dict(stiffness=0.01)}
only = sys.argv[2].split(",") if len(sys.argv) > 2 else list(variants)


def unclipped_normal_force(overlap, overlap_rate, kn, meff, ndamp):
    f = kn * overlap + normal_damping_coefficient(kn, meff, ndamp) * overlap_rate
    return jnp.where(overlap > 0.0, f, 0.0)


clipped_normal_force = _model.normal_force


def plate_mix(change):
    def mix(r1, m1, params):
        m = _mix_wall(r1, m1, params)
        if "stiffness" in change:
            f = change["stiffness"]
            m = dataclasses.replace(m, kn=m.kn * f, kt=m.kt * f, kr=m.kr * f)
        if "ndamp" in change:
            m = dataclasses.replace(m, ndamp=jnp.full_like(m.kn, change["ndamp"]), tdamp=jnp.full_like(m.kn, change["tdamp"]))
        return m
    return mix


res = {}
for name in only:
    kw = dict(variants[name])
    _model.normal_force = unclipped_normal_force if name == "unclipped" else clipped_normal_force
    _forces.mix_particle_wall = plate_mix(PLATE[name]) if name in PLATE else _mix_wall
    # The cached plug was prepared with the defaults.
    prep = {k: float(getattr(defaults, k)) for k in kw if hasattr(defaults, k)}
    d = os.path.join(out, name)
    rows = drop.sweep(d, cases=[(0.1, 40.0, 25.0)], prep_physics=prep or None, **common, **kw)
    t = read_trajectory(os.path.join(d, rows[0]["folder"], "trajectory.h5"))
    v0 = float(np.sqrt(2 * 9.81 * 0.25))
    line = []
    for k in range(1, len(t["time"])):
        x, v, r = t["position"][k], t["velocity"][k], t["radius"][k]
        m = r ** 3
        rho = np.hypot(x[:, 0], x[:, 1])
        c = rho < 1e-3
        line.append({"t_ms": float(t["time"][k]) * 1e3,
                     "vz_centre": float(np.average(v[c, 2], weights=m[c])),
                     "vz_com": float(np.average(v[:, 2], weights=m)),
                     "ke_over_impact": float(np.sum(m * np.sum(v * v, 1)) / (np.sum(m) * v0 * v0)),
                     "rho90_mm": float(np.percentile(rho, 90)) * 1e3})
    res[name] = {"overrides": kw, "frames": line}
    print(name, flush=True)
    for f in line:
        print(f"  {f['t_ms']:.2f} ms: vz centre {f['vz_centre']:+.3f} com {f['vz_com']:+.3f} m/s, "
              f"KE/KE0 {f['ke_over_impact']:.3f}, rho90 {f['rho90_mm']:.2f} mm", flush=True)
    os.makedirs(out, exist_ok=True)
    json.dump(res, open(os.path.join(out, "rebound2.json"), "w"), indent=1)
