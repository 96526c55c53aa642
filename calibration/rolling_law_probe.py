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

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

import jaxdem  # noqa: E402

jaxdem.enable_float64()

from jaxdem.scenarios import slump  # noqa: E402
from probe_common import describe, ensemble_point  # noqa: E402

out = sys.argv[1]
points = [(0.1, 0.3), (0.259, 0.289), (0.171, 0.651), (0.5, 0.65), (1.0, 0.65)]
if len(sys.argv) > 2:
    points = [tuple(float(v) for v in p.split(":")) for p in sys.argv[2].split(",")]
t0 = time.time()
prep = slump.prepare_columns(seeds=(0, 1, 2, 3), progress=False, **slump.CALIBRATION_SCALE)
target, sigma = slump.calibration_target(prep.sv)
res = {"target": target, "sigma": sigma, "preparation_wall_s": time.time() - t0,
       "columns": prep.describe(), "rows": []}
for law in ("spring", "constant"):
    for fricr, fricd in points:
        prep.config = dataclasses.replace(prep.config, rolling_law=law)
        model = slump.SlumpEnsemble(prep)
        row = ensemble_point(model, fricr, fricd, target, sigma, rolling_law=law)
        res["rows"].append(row)
        print(f"{law:8s} " + describe(row), flush=True)
        with open(out, "w") as f:
            json.dump(res, f, indent=1)
