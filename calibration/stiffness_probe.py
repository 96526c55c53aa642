"""Does the calibration scale's 1000x softer grain change the slump pile? (issue 4)

The calibration columns (`slump.CALIBRATION_SCALE`: 7 x 4 mm tube, grains x 2, seeds 0-3,
float64) are prepared once at E = 70 MPa, as the calibration prepares them, and then lifted with
grains of Young's modulus E (the time step re-derived from eq. (5) with TSSFAC 0.1 for each E, so
a stiffer grain takes proportionally more steps over the same lift + 20 ms of settling). The
first steps of a stiffer lift relax the 70 MPa resting overlaps (< 0.5 % of a radius), a small
transient next to the collapse. Prints and writes the 4-seed mean and standard error of H and the
angle (soft estimators, the calibration's outputs, and the hard ones) and the largest grain-grain
overlap after the lift, per E. The default E values are 70 MPa, 700 MPa and 7 GPa (the paper's
70 GPa would take 32x the steps of 70 MPa per lift; not in the defaults).

RELAX_MS > 0: before the lift each column first rests RELAX_MS [ms] in the standing tube at the
new E (the resting overlaps of the 70 MPa column hold 1000x their elastic energy at 70 GPa,
comparable to lifting each grain by a diameter: without the rest the column is kicked loose
just as the tube starts to move). The rest's steps are not part of the lift's 69.2 ms.

Usage: python calibration/stiffness_probe.py OUT.json [E1,E2,... [Pa]] [fricr:fricd] [RELAX_MS]
"""
from __future__ import annotations

import json
import math
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

import jaxdem  # noqa: E402

jaxdem.enable_float64()

import dataclasses  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxdem.scenarios import slump  # noqa: E402
from jaxdem.simulate import advance, resolve_params  # noqa: E402

out = sys.argv[1]
moduli = [70e6, 700e6, 7e9]
if len(sys.argv) > 2:
    moduli = [float(v) for v in sys.argv[2].split(",")]
fricr, fricd = 0.1, 0.3
if len(sys.argv) > 3:
    fricr, fricd = (float(v) for v in sys.argv[3].split(":"))
relax_ms = float(sys.argv[4]) if len(sys.argv) > 4 else 0.0
if relax_ms < 0:
    raise ValueError(f"RELAX_MS = {relax_ms} [ms] must be >= 0")
for E in moduli:
    if not E > 0:
        raise ValueError(f"Young's modulus E = {E} [Pa] must be > 0")
t0 = time.time()
prep = slump.prepare_columns(seeds=(0, 1, 2, 3), progress=False, **slump.CALIBRATION_SCALE)
target, sigma = slump.calibration_target(prep.sv)
res = {"fricr": fricr, "fricd": fricd, "relax_ms_at_new_E": relax_ms, "prepared_at_youngs_modulus_Pa": slump.CALIBRATION_SCALE["youngs_modulus"],
       "target": target, "sigma": sigma, "preparation_wall_s": time.time() - t0, "columns": prep.describe(),
       "lift_and_settle_s": prep.t_clear + prep.settle_s, "rows": []}
radius = prep.member(0).radius
for E in moduli:
    t1 = time.time()
    params = resolve_params(prep.params.replace(youngs_modulus=E, dt=float("nan"), fricr=fricr, fricd=fricd), radius)
    dt = float(params.dt)
    n_steps = int(math.ceil((prep.t_clear + prep.settle_s) / dt))
    ys, hard, over = [], [], []
    n_relax = int(math.ceil(relax_ms * 1e-3 / dt))
    for k in range(prep.n_members):
        while True:
            s = prep.member(k)
            if n_relax:
                w = s.walls
                s = advance(s.replace(walls=dataclasses.replace(w, cyl_velocity=jnp.zeros_like(w.cyl_velocity))),
                            params, prep.config, jnp.asarray(n_relax, jnp.int32))
                s = s.replace(walls=dataclasses.replace(s.walls, cyl_velocity=w.cyl_velocity))
            s = advance(s, params, prep.config, jnp.asarray(n_steps, jnp.int32))
            if int(s.status) & 1:
                prep.grow(1.5)
                continue
            if int(s.status) & 2:
                raise RuntimeError(f"member {k}: non-finite state at E = {E} Pa")
            break
        ys.append(np.asarray(slump.measure_soft(s, prep.sv)))
        h = slump.measure_hard(s, prep.sv)
        hard.append([h["pile_height_mm"], h["angle_of_repose_deg"]])
        over.append(slump.max_overlap_ratio(s))
    y, hard = np.stack(ys), np.asarray(hard)
    n = len(y)
    row = {"youngs_modulus_Pa": E, "time_step_s": dt, "steps": n_steps, "relax_steps": n_relax,
           "H_soft_mm": float(y[:, 0].mean()), "H_soft_se_mm": float(y[:, 0].std(ddof=1) / np.sqrt(n)),
           "angle_soft_deg": float(y[:, 1].mean()), "angle_soft_se_deg": float(y[:, 1].std(ddof=1) / np.sqrt(n)),
           "H_hard_mm": float(hard[:, 0].mean()), "angle_hard_deg": float(np.nanmean(hard[:, 1])),
           "max_overlap_over_radius": float(max(over)), "members": y.tolist(), "members_hard": hard.tolist(),
           "wall_s": time.time() - t1}
    res["rows"].append(row)
    print(f"E {E:.3g} Pa (dt {dt:.3g} s, {n_steps} steps): H {row['H_soft_mm']:.2f} +- {row['H_soft_se_mm']:.2f} mm "
          f"(hard {row['H_hard_mm']:.2f}), angle {row['angle_soft_deg']:.1f} +- {row['angle_soft_se_deg']:.1f} deg "
          f"(hard {row['angle_hard_deg']:.1f}), max overlap {row['max_overlap_over_radius']:.2e} R, "
          f"{row['wall_s']:.0f} s", flush=True)
    with open(out, "w") as f:
        json.dump(res, f, indent=1)
