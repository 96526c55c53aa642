"""Does the other reading of the paper's friction table move the reduced-scale slump pile? (issue 4)

The paper's Table 3 gives fric = 0.6 (cited to Uesugi & Kishida 1986, a sand-on-steel interface
study) and frics = 0.3 (Karajan et al. 2012); jaxdem reads fric as the grain-grain Coulomb
coefficient (spec PHYSICS 2). If LS-DYNA's particle-particle friction was 0.3 instead, the pile
changes. The calibration columns (`slump.CALIBRATION_SCALE`, seeds 0-3, float64, prepared once at
the defaults, fric = 0.6) are lifted with the grain-grain fric given here at a few (fricr, fricd)
points; the fric = 0.6 rows at the same points are in calibration/results/rolling_law_probe.json
(rolling_law "spring": the same columns and lifts). Prints and writes the 4-seed mean and standard
error of H and the angle (soft estimators, the calibration's outputs, and the hard ones).

Usage: python calibration/friction_probe.py OUT.json [FRIC (0.3)] [fricr:fricd,fricr:fricd,...]
"""
from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

import jaxdem  # noqa: E402

jaxdem.enable_float64()

from jaxdem.scenarios import slump  # noqa: E402

out = sys.argv[1]
fric = float(sys.argv[2]) if len(sys.argv) > 2 else 0.3
points = [(0.1, 0.3), (0.5, 0.65), (1.0, 0.65)]
if len(sys.argv) > 3:
    points = [tuple(float(v) for v in p.split(":")) for p in sys.argv[3].split(",")]
t0 = time.time()
prep = slump.prepare_columns(seeds=(0, 1, 2, 3), progress=False, **slump.CALIBRATION_SCALE)
target, sigma = slump.calibration_target(prep.sv)
res = {"fric": fric, "target": target, "sigma": sigma, "preparation_wall_s": time.time() - t0,
       "columns": prep.describe(), "rows": []}
model = slump.SlumpEnsemble(prep, fixed={"fric": fric})
for fricr, fricd in points:
    t1 = time.time()
    y = model.evaluate(np.array([fricr, fricd]))
    hard = np.array([[h["pile_height_mm"], h["angle_of_repose_deg"]] for h in model.last_hard])
    n = len(y)
    row = {"fric": fric, "fricr": fricr, "fricd": fricd,
           "H_soft_mm": float(y[:, 0].mean()), "H_soft_se_mm": float(y[:, 0].std(ddof=1) / np.sqrt(n)),
           "angle_soft_deg": float(y[:, 1].mean()), "angle_soft_se_deg": float(y[:, 1].std(ddof=1) / np.sqrt(n)),
           "H_hard_mm": float(hard[:, 0].mean()), "angle_hard_deg": float(np.nanmean(hard[:, 1])),
           "members": y.tolist(), "members_hard": hard.tolist(),
           "loss": float(((y[:, 0].mean() - target["H_mm"]) / sigma["H_mm"]) ** 2
                         + ((y[:, 1].mean() - target["angle_deg"]) / sigma["angle_deg"]) ** 2),
           "wall_s": time.time() - t1}
    res["rows"].append(row)
    print(f"fric {fric:.2f} fricr {fricr:.3f} fricd {fricd:.3f}: H {row['H_soft_mm']:.2f} +- {row['H_soft_se_mm']:.2f} mm "
          f"(hard {row['H_hard_mm']:.2f}), angle {row['angle_soft_deg']:.1f} +- {row['angle_soft_se_deg']:.1f} deg "
          f"(hard {row['angle_hard_deg']:.1f}), loss {row['loss']:.1f}, {row['wall_s']:.0f} s", flush=True)
    with open(out, "w") as f:
        json.dump(res, f, indent=1)
