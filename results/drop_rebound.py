"""What makes the reduced-scale wet plug rebound? Short single runs (2 ms after impact) from the
cached plug of results/drop_reduced.py, S = 0.1, theta = 40 deg, h = 25 cm, one change each.

Prints, per variant, the mass-weighted mean vertical velocity of the grains within 1 mm of the
axis (the rebound) and the 90th percentile of the radial position (the spreading) at each frame.
Usage: python results/drop_rebound.py OUT [variant,variant,...]
"""
import json
import os
import sys

import numpy as np

from jaxdem.io import read_trajectory
from jaxdem.scenarios import drop

out = sys.argv[1]
common = dict(**drop.REDUCED_PLUG, bond_time=0.0, max_time=0.002,
              output_interval=5e-4, pair_capacity_factor=1.3, progress=False)
# Physics that also shapes the dry plug (NDAMP, friction, ...) would need its own preparation
# (a cache miss: 15 min here), so only impact-time switches are varied.
variants = {
    "baseline": {},
    "capillary_walls": dict(capillary_walls=1),
    "nearly_dry_S0.001": dict(saturation=0.001),
    "capillary_on_contact": dict(capillary_on_contact=1),
}
only = sys.argv[2].split(",") if len(sys.argv) > 2 else list(variants)
variants = {k: v for k, v in variants.items() if k in only}
res = {}
for name, kw in variants.items():
    s = kw.pop("saturation", 0.1)
    d = os.path.join(out, name)
    rows = drop.sweep(d, cases=[(s, 40.0, 25.0)], **common, **kw)
    t = read_trajectory(os.path.join(d, rows[0]["folder"], "trajectory.h5"))
    line = []
    for k in range(1, len(t["time"])):
        x, v, r = t["position"][k], t["velocity"][k], t["radius"][k]
        rho = np.hypot(x[:, 0], x[:, 1])
        c = rho < 1e-3
        line.append({"t_ms": float(t["time"][k]) * 1e3, "vz_centre_m_per_s": float(np.average(v[c, 2], weights=r[c] ** 3)),
                     "rho90_mm": float(np.percentile(rho, 90)) * 1e3})
    res[name] = {"overrides": kw, "saturation": s, "VOL": rows[0]["VOL"], "frames": line}
    print(name, " | ".join(f"{f['t_ms']:.1f} ms: vz {f['vz_centre_m_per_s']:.3f} rho90 {f['rho90_mm']:.2f}" for f in line), flush=True)
os.makedirs(out, exist_ok=True)
json.dump(res, open(os.path.join(out, f"rebound_{'_'.join(variants)}.json"), "w"), indent=1)
