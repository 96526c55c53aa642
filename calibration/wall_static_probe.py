"""Does a wall that sticks strongly and slides easily (frics > fricd) make concave piles at the
calibration scale too? (issue 4)

On the paper's tube with grains x 2 (thirteenth session, calibration/README.md "Stick strongly,
slide easily"), frics = 1.5 over fricd = 0.05 at fricr = 1.0 gave concave piles (profile exponent
n 2.00 +- 0.07 over four seeds) near the paper's pair. This probe asks the same of the reduced
calibration scale (`slump.CALIBRATION_SCALE`, 7 x 4 mm tube, seeds 0-3, float64, columns prepared
once at the defaults, frics = 0.3 during the filling): the same prepared columns are lifted with
the static wall limit `frics` given here (a fixed Params value, so no recompilation) at a few
(fricr, fricd) points. Prints and writes, per point, the 4-seed means of H and the angle (soft and
hard estimators), of the base angle atan(H / R99) and of n.

Usage: python calibration/wall_static_probe.py OUT.json FRICS fricr:fricd[,fricr:fricd ...]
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

from jaxdem import calibrate as cal  # noqa: E402
from jaxdem.scenarios import slump  # noqa: E402
from probe_common import describe, ensemble_point  # noqa: E402

if len(sys.argv) != 4:
    raise SystemExit(__doc__)
out = sys.argv[1]
frics = float(sys.argv[2])
if not (np.isfinite(frics) and frics > 0):
    raise ValueError(f"FRICS = {sys.argv[2]} [-] must be a finite number > 0")
points = [tuple(float(v) for v in p.split(":")) for p in sys.argv[3].split(",")]
t0 = time.time()
prep = slump.prepare_columns(seeds=(0, 1, 2, 3), progress=False, **slump.CALIBRATION_SCALE)
target, sigma = slump.calibration_target(prep.sv)
model = slump.SlumpEnsemble(prep, fixed={"frics": frics})
res = {"frics": frics, "target": target, "sigma": sigma, "preparation_wall_s": time.time() - t0,
       "columns": prep.describe(), "machine": "2-core CPU", "dtype": "float64", "rows": []}
if os.path.exists(out):
    old = json.load(open(out))
    if old.get("frics") == frics and old.get("columns") == res["columns"]:
        res["rows"] = old["rows"]
done = {(r["fricr"], r["fricd"]) for r in res["rows"]}
for fricr, fricd in points:
    if (fricr, fricd) in done:
        continue
    row = ensemble_point(model, fricr, fricd, target, sigma, frics=frics)
    for k in ("footprint_radius_mm", "base_angle_deg", "profile_exponent"):
        v = np.array([h[k] for h in model.last_hard], float)
        row[k] = float(v.mean())
        row[k + "_se"] = float(v.std(ddof=1) / np.sqrt(len(v)))
        row[k + "_members"] = v.tolist()
    res["rows"].append(row)
    cal.write_json(out, res)
    print(describe(row) + f"; R99 {row['footprint_radius_mm']:.2f} mm, base angle {row['base_angle_deg']:.1f} deg, "
          f"n {row['profile_exponent']:.2f} +- {row['profile_exponent_se']:.2f}", flush=True)
print(f"[done] {time.time() - t0:.0f} s", flush=True)
