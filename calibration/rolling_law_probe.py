"""Does the rolling-resistance law change the reduced-scale slump pile? (issue 4)

The calibration columns (`slump.CALIBRATION_SCALE`, seeds 0-3, float64, prepared once with the
default rolling spring) are lifted with both `Config.rolling_law` choices at a few (fricr, fricd)
points: "spring" (elastic-plastic, Ai et al. 2011 type C, the default) and "constant" (constant
directional torque with a no-reversal limiter, type A). Prints and writes the 4-seed mean and
standard error of H and the angle (soft estimators, the calibration's outputs, and the hard ones).

Usage: python calibration/rolling_law_probe.py OUT.json [fricr:fricd,fricr:fricd,...]
"""
from __future__ import annotations

import dataclasses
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
points = [(0.1, 0.3), (0.259, 0.289), (0.171, 0.651), (0.5, 0.65), (1.0, 0.65)]
if len(sys.argv) > 2:
    points = [tuple(float(v) for v in p.split(":")) for p in sys.argv[2].split(",")]
t0 = time.time()
prep = slump.prepare_columns(seeds=(0, 1, 2, 3), progress=False, **slump.CALIBRATION_SCALE)
target, sigma = slump.calibration_target(prep.sv)
res = {"target": target, "sigma": sigma, "preparation_wall_s": time.time() - t0,
       "columns": prep.describe(), "rows": []}
spring_config = prep.config
for law in ("spring", "constant"):
    for fricr, fricd in points:
        t1 = time.time()
        prep.config = dataclasses.replace(prep.config, rolling_law=law)
        model = slump.SlumpEnsemble(prep)
        y = model.evaluate(np.array([fricr, fricd]))
        hard = np.array([[h["pile_height_mm"], h["angle_of_repose_deg"]] for h in model.last_hard])
        n = len(y)
        row = {"rolling_law": law, "fricr": fricr, "fricd": fricd,
               "H_soft_mm": float(y[:, 0].mean()), "H_soft_se_mm": float(y[:, 0].std(ddof=1) / np.sqrt(n)),
               "angle_soft_deg": float(y[:, 1].mean()), "angle_soft_se_deg": float(y[:, 1].std(ddof=1) / np.sqrt(n)),
               "H_hard_mm": float(hard[:, 0].mean()), "angle_hard_deg": float(np.nanmean(hard[:, 1])),
               "members": y.tolist(), "members_hard": hard.tolist(),
               "loss": float(((y[:, 0].mean() - target["H_mm"]) / sigma["H_mm"]) ** 2
                             + ((y[:, 1].mean() - target["angle_deg"]) / sigma["angle_deg"]) ** 2),
               "wall_s": time.time() - t1}
        res["rows"].append(row)
        print(f"{law:8s} fricr {fricr:.3f} fricd {fricd:.3f}: H {row['H_soft_mm']:.2f} +- {row['H_soft_se_mm']:.2f} mm "
              f"(hard {row['H_hard_mm']:.2f}), angle {row['angle_soft_deg']:.1f} +- {row['angle_soft_se_deg']:.1f} deg "
              f"(hard {row['angle_hard_deg']:.1f}), loss {row['loss']:.1f}, {row['wall_s']:.0f} s", flush=True)
        with open(out, "w") as f:
            json.dump(res, f, indent=1)
