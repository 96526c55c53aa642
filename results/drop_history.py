"""Pile height and kinetic energy against time for every case folder of a drop sweep.

Reads each case's trajectory.h5 (frames every `output_interval`) and prints, per case, H at the
centre [mm] and the kinetic energy [J] of the grains within 2 plug radii of the axis (the pile)
and of all grains; writes OUT/history.json. Shows whether the pile height has stopped changing
when the run ends. Usage: python results/drop_history.py SWEEP_DIR
"""
import json
import os
import sys

import numpy as np

from jaxdem.io import read_trajectory
from jaxdem.scenarios.drop import measure_pile

root = sys.argv[1]
table = json.load(open(os.path.join(root, "table.json")))
out = {}
for row in table["rows"]:
    d = os.path.join(root, row["folder"])
    s = json.load(open(os.path.join(d, "summary.json")))
    R = 0.5 * s["scenario_parameters"]["specimen_diameter"]
    tr = read_trajectory(os.path.join(d, "trajectory.h5"))
    rho_s = s["parameters"]["density"]
    hist = []
    for k in range(len(tr["time"])):
        x, v, r, act = tr["position"][k], tr["velocity"][k], tr["radius"][k] if tr["radius"].ndim == 2 else tr["radius"], tr["active"][k]
        m = 4 / 3 * np.pi * r**3 * rho_s
        ke = 0.5 * m * np.sum(v * v, axis=1) * act
        near = np.hypot(x[:, 0], x[:, 1]) < 2 * R
        res = measure_pile(x, r, act, s["scenario_parameters"]["plate_size"])
        hist.append({"t_ms": float(tr["time"][k]) * 1e3, "H_mm": res["pile_height_mm"],
                     "ke_pile_J": float(ke[near].sum()), "ke_all_J": float(ke.sum()),
                     "beyond_20mm": res["grains_beyond_20mm"]})
    out[row["folder"]] = hist
    print(row["folder"], " ".join(f"{h['t_ms']:.1f}:{h['H_mm']:.2f}" for h in hist))
    print("   KE pile", " ".join(f"{h['ke_pile_J']:.1e}" for h in hist[-4:]), " all", f"{hist[-1]['ke_all_J']:.1e}")
json.dump(out, open(os.path.join(root, "history.json"), "w"), indent=1)
