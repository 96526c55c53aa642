"""Pile height and kinetic energy against time for every case folder of a drop sweep.

Reads each case's trajectory.h5 (frames every `output_interval`) and prints, per case, H at the
centre [mm] and the kinetic energy [J] of the grains within 2 plug radii of the axis (the pile)
and of all grains; writes SWEEP_DIR/history.json. Shows whether the pile height has stopped
changing when the run ends. Works on an unfinished sweep too (no summary.json yet: the case
folders' trajectories, the grain density from the trajectory's parameters).
Usage: python results/drop_history.py SWEEP_DIR [specimen_diameter_m (default 5e-3)] [plate_size_m (0.12)]
"""
import json
import os
import sys

import numpy as np

from jaxdem.io import read_trajectory
from jaxdem.scenarios.drop import measure_pile

root = sys.argv[1]
R = 0.5 * float(sys.argv[2]) if len(sys.argv) > 2 else 2.5e-3
plate = float(sys.argv[3]) if len(sys.argv) > 3 else 0.12
out = {}
for folder in sorted(f for f in os.listdir(root) if os.path.exists(os.path.join(root, f, "trajectory.h5"))):
    d = os.path.join(root, folder)
    tr = read_trajectory(os.path.join(d, "trajectory.h5"))
    rho_s = float(tr["params"]["density"])
    hist = []
    for k in range(len(tr["time"])):
        x, v, r, act = tr["position"][k], tr["velocity"][k], tr["radius"][k] if tr["radius"].ndim == 2 else tr["radius"], tr["active"][k]
        m = 4 / 3 * np.pi * r**3 * rho_s
        ke = 0.5 * m * np.sum(v * v, axis=1) * act
        rho = np.hypot(x[:, 0], x[:, 1])
        near = rho < 2 * R
        res = measure_pile(x, r, act, plate)
        hist.append({"t_ms": float(tr["time"][k]) * 1e3, "H_mm": res["pile_height_mm"],
                     "H_contiguous_mm": res["pile_height_contiguous_mm"],
                     # NaN once no grain is left within 1 mm of the axis (a hollow centre).
                     "vz_centre_m_per_s": float(np.average(v[c, 2], weights=m[c])) if (c := (rho < 1e-3) & (act > 0)).any() else float("nan"),
                     "grains_within_1mm": int(np.sum((rho < 1e-3) & (act > 0))),
                     "z_max_centre_mm": float(np.max(x[c, 2] + r[c])) * 1e3 if c.any() else float("nan"),
                     "z_com_mm": float(np.average(x[act > 0, 2], weights=m[act > 0])) * 1e3,
                     "rho90_mm": float(np.percentile(rho[act > 0], 90)) * 1e3,
                     "ke_pile_J": float(ke[near].sum()), "ke_all_J": float(ke.sum()),
                     "beyond_20mm": res["grains_beyond_20mm"]})
    out[folder] = hist
    print(folder, " ".join(f"{h['t_ms']:.1f}:{h['H_mm']:.2f}/{h['H_contiguous_mm']:.2f}" for h in hist))
    print("   vz centre", " ".join(f"{h['vz_centre_m_per_s']:.3f}" for h in hist), " rho90", " ".join(f"{h['rho90_mm']:.2f}" for h in hist))
    print("   grains < 1 mm", " ".join(str(h["grains_within_1mm"]) for h in hist), " z_com", " ".join(f"{h['z_com_mm']:.2f}" for h in hist))
    print("   KE pile", " ".join(f"{h['ke_pile_J']:.1e}" for h in hist[-4:]), " all", f"{hist[-1]['ke_all_J']:.1e}")
json.dump(out, open(os.path.join(root, "history.json"), "w"), indent=1)
