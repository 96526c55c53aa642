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

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

import jaxdem  # noqa: E402

jaxdem.enable_float64()

from jaxdem.scenarios import slump  # noqa: E402
from probe_common import describe, ensemble_point  # noqa: E402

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
    row = ensemble_point(model, fricr, fricd, target, sigma, fric=fric)
    res["rows"].append(row)
    print(f"fric {fric:.2f} " + describe(row), flush=True)
    with open(out, "w") as f:
        json.dump(res, f, indent=1)
