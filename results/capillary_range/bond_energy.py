"""Static check: how much capillary binding does the reduced wet plug hold, and how much more would
a rupture distance read with the contact angle in DEGREES give? (issue 3, eighth session)

Eq. (11) in its closed form F = F0 (1 - s / sqrt(s^2 + a)), a = 2 V / (pi R), integrates to
W(s) = F0 [(dc - sqrt(dc^2 + a)) - (s - sqrt(s^2 + a))] (`jaxdem.contact.capillary_work`, checked
against it here; the degrees reading needs its own dc, so the formula is also written out): the work to pull a bridge from gap s
(0 for touching or overlapping grains) to rupture at dc. Summed over all pairs within dc of the
cached dry 5 x 3 mm plug (1,367 grains, seed 0; the bonded plug is a little denser) and divided by
the grain count, it is the binding energy per grain, compared with the kinetic energy per grain
that is left after the impact in every h = 25 cm run (12-15 % of 1/2 m v^2, v = 2.21 m/s).
Rupture distances: Lian et al. dc = (1 + theta/2) V^(1/3) with theta in radians (jaxdem, spec
PHYSICS 4) and the same formula fed theta = 40 (degrees): a hypothetical implementation slip.
Usage: python results/capillary_range/bond_energy.py [PLUG.npz] [VOL (0.2035, the bonded S = 0.1 run's;
the S = 0.3 runs used 0.6105)]; writes bond_energy_VOL<VOL>.json beside this script.
"""
import json
import math
import os
import sys

import numpy as np

plug = sys.argv[1] if len(sys.argv) > 1 else os.path.expanduser("~/.cache/jaxdem/drop-plug-4f8fbe385d385e7b.npz")
VOL = float(sys.argv[2]) if len(sys.argv) > 2 else 0.20349794337900648
z = np.load(plug)
x, r = np.asarray(z["position"], float), np.asarray(z["radius"], float)
N = len(r)
rho, gamma, theta = 2650.0, 0.072, math.radians(40.0)
m = 4.0 / 3.0 * math.pi * r**3 * rho
v0 = math.sqrt(2 * 9.81 * 0.25)
ke_grain = float(np.mean(0.5 * m * v0 * v0))
i, j = np.triu_indices(N, 1)
d = np.linalg.norm(x[i] - x[j], axis=1)
gap = d - r[i] - r[j]
R = 2 * r[i] * r[j] / (r[i] + r[j])
V = 4.0 / 3.0 * math.pi * (r[i] ** 3 + r[j] ** 3) * VOL / 10.0
a = 2 * V / (math.pi * R)
F0 = 2 * math.pi * R * gamma * math.cos(theta)
rows = {}
for name, th in (("radians (jaxdem)", theta), ("degrees (hypothetical)", 40.0)):
    dc = (1 + th / 2) * np.cbrt(V)
    s = np.maximum(gap, 0.0)
    on = gap <= dc
    W = F0 * ((dc - np.sqrt(dc * dc + a)) - (s - np.sqrt(s * s + a)))
    F = F0 * (1 - s / np.sqrt(s * s + a))
    e = float(np.sum(W[on])) / N
    rows[name] = {"rupture_distance_mean_mm": float(np.mean(dc)) * 1e3, "bridges_per_grain": 2 * int(on.sum()) / N,
                  "binding_energy_per_grain_J": e, "binding_over_impact_ke": e / ke_grain,
                  "sum_of_bridge_forces_per_grain_over_F0": 2 * float(np.sum(F[on] / F0[on])) / N,
                  "share_of_binding_from_gaps_over_2dc_radians": float(np.sum(W[on & (gap > 2 * (1 + theta / 2) * np.cbrt(V))])) / N / e}
    # Bulk estimate for a larger plug: grains whose centre lies more than 1 mm inside the plug's
    # side, top and bottom (a bridge's energy split half to each grain) against the whole plug.
    per_grain = 0.5 * (np.bincount(i[on], W[on], N) + np.bincount(j[on], W[on], N))
    rho_xy = np.hypot(x[:, 0], x[:, 1])
    inner = ((rho_xy < (rho_xy + r).max() - 1e-3) & (x[:, 2] < (x[:, 2] + r).max() - 1e-3)
             & (x[:, 2] > (x[:, 2] - r).min() + 1e-3))
    rows[name]["interior_grains"] = int(inner.sum())
    rows[name]["interior_binding_over_impact_ke"] = float(np.sum(per_grain[inner]) / np.sum(0.5 * m[inner] * v0 * v0))
    if th == theta:  # the library's closed form (jaxdem.contact.capillary_work) must agree
        import jax
        import jax.numpy as jnp

        from jaxdem.contact import capillary_work

        with jax.enable_x64(True):
            w_lib = np.asarray(capillary_work(jnp.asarray(gap), jnp.asarray(r[i]), jnp.asarray(r[j]),
                                              surface_tension=gamma, contact_angle=theta, vol=VOL))
        assert np.allclose(w_lib, np.where(on, W, 0.0), rtol=1e-9, atol=1e-30), "capillary_work disagrees"
out = {"plug": plug, "grains": N, "VOL": VOL, "impact_ke_per_grain_J": ke_grain, "readings": rows}
for k, v in rows.items():
    print(f"{k}: dc {v['rupture_distance_mean_mm']:.3f} mm, {v['bridges_per_grain']:.1f} bridges/grain, "
          f"binding {v['binding_energy_per_grain_J']:.2e} J/grain = {v['binding_over_impact_ke']:.3f} of the impact KE, "
          f"sum F / F0 per grain {v['sum_of_bridge_forces_per_grain_over_F0']:.2f}; interior "
          f"({v['interior_grains']} grains) {v['interior_binding_over_impact_ke']:.3f}")
json.dump(out, open(os.path.join(os.path.dirname(os.path.abspath(__file__)), f"bond_energy_VOL{VOL:.4f}.json"), "w"),
          indent=1)
