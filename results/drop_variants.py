"""Markdown table comparing drop runs of different plug sizes or physics, in plug-relative units.

For each run folder (written by results/drop_rest.py: OUT/table.json or an unfinished OUT with
its case folder) and each frame at the given times, prints: pile height at the centre (highest
tops; contiguous stack) in mm and over the plug's (the same estimator at the impact frame), the
fraction of the plug's grains within 0.4 plug radii of the axis (1 mm for the 5 mm plug), the 90th
percentile of the grains' radial distance over the plug radius, the kinetic energy over that of
the first frame (the impact), and, of the grains within 2 plug radii of the axis, the lowest grain
bottom (above 0: the plug is in the air) and the centre of mass height and vertical velocity.
Plug radius (outermost grain edge) and height are read from the run's first frame, so plugs of
any size compare.
Usage: python results/drop_variants.py [--times 5,10,15] LABEL=RUN_DIR [LABEL=RUN_DIR ...]
"""
import os
import sys

import numpy as np

from jaxdem.io import read_trajectory
from jaxdem.scenarios.drop import measure_pile

args = sys.argv[1:]
times = [5.0, 10.0, 15.0]
if args and args[0] == "--times":
    times = [float(t) for t in args[1].split(",")]
    args = args[2:]
print("| run | grains | plug D x H [mm] | t [ms] | H [mm] (highest / contiguous) | H / plug height | grains within 0.4 R of the axis | rho90 / R | KE / KE(impact) | lowest grain bottom [mm] | COM height, vz [mm, m/s] |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
for spec in args:
    label, root = spec.split("=", 1)
    folders = [f for f in sorted(os.listdir(root)) if os.path.exists(os.path.join(root, f, "trajectory.h5"))]
    for folder in folders:
        tr = read_trajectory(os.path.join(root, folder, "trajectory.h5"))
        rho_s = float(tr["params"]["density"])
        t_ms = np.asarray(tr["time"]) * 1e3

        def frame(k):
            x, v, act = tr["position"][k], tr["velocity"][k], tr["active"][k] > 0
            r = tr["radius"][k] if tr["radius"].ndim == 2 else tr["radius"]
            m = 4 / 3 * np.pi * r**3 * rho_s
            return x, v, r, act, m

        x0, v0, r0, a0, m0 = frame(0)
        rho0 = np.hypot(x0[:, 0], x0[:, 1])
        R = float(np.max(rho0[a0] + r0[a0]))
        Hp = measure_pile(x0, r0, a0, 0.12)["pile_height_mm"]  # the plug's own centre height [mm]
        ke0 = float(np.sum(0.5 * m0 * np.sum(v0 * v0, axis=1) * a0))
        n = int(a0.sum())
        for t in times:
            k = int(np.argmin(np.abs(t_ms - t)))
            if abs(t_ms[k] - t) > 1.0:
                continue
            x, v, r, act, m = frame(k)
            rho = np.hypot(x[:, 0], x[:, 1])
            res = measure_pile(x, r, act, 0.12)
            ke = float(np.sum(0.5 * m * np.sum(v * v, axis=1) * act))
            # Within 2 plug radii of the axis: the plug, not the ejecta. A lowest bottom above 0
            # means the plug is in the air (a hop), whatever the heights say.
            near = act & (rho < 2 * R)
            low = float(np.min(x[near, 2] - r[near])) * 1e3 if near.any() else float("nan")
            zc = float(np.average(x[near, 2], weights=m[near])) * 1e3 if near.any() else float("nan")
            vc = float(np.average(v[near, 2], weights=m[near])) if near.any() else float("nan")
            print(f"| {label} | {n} | {2 * R * 1e3:.1f} x {Hp:.2f} | {t_ms[k]:.1f} | "
                  f"{res['pile_height_mm']:.2f} / {res['pile_height_contiguous_mm']:.2f} | "
                  f"{res['pile_height_mm'] / Hp:.2f} | {np.sum((rho < 0.4 * R) & act) / n:.3f} | "
                  f"{np.percentile(rho[act], 90) / R:.2f} | {ke / ke0:.2e} | {low:.3f} | {zc:.2f}, {vc:+.3f} |", flush=True)
