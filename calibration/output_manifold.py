"""Do the slump's two outputs carry two numbers? H against the angle over every stored pile.

A slump pile holds the tube's fill (mass balance). If its shape is a cone, H alone fixes the
flank angle (`jaxdem.measure.equal_volume_cone_angle`), so (H, angle) is one observable and two
parameters cannot both be fitted to it; a target off that curve cannot be reached by any
(fricr, fricd). This script reads stored results only (no simulation, seconds):

- calibration scale (7 x 4 mm tube, grains x 2, settle 80 ms): every 4-seed mean in
  `results/*_rest80*.json` (the fits' iterates and their FD points, the grid, the valley probe);
  a cubic angle = g(H) fitted over the piles with H > 1.5 mm, its residuals against the 4-seed
  standard error of the angle;
- paper's tube with grains x 2 (`../results/slump_mid_soft*/`, lift 0.1 m/s): the measured angle
  against the equal-volume cone of the tube's 1231.5 mm3;
- on that cone curve, the point of least loss for the paper's target (7.0 mm, 21.3 +- 0.9 deg,
  sigma_H 4.2 %, `slump.calibration_target`): the best any parameters can do if the piles stay
  cones.

    python calibration/output_manifold.py [OUT.json]     (default results/output_manifold.json)
"""

from __future__ import annotations

import glob
import json
import math
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

from jaxdem.calibrate import weighted_loss  # noqa: E402
from jaxdem.measure import equal_volume_cone_angle  # noqa: E402
from jaxdem.scenarios import slump  # noqa: E402


def _scale(tube_diameter, fill_height):
    """(fill volume [mm3], target (H [mm], angle [deg]), sigma) of a tube: `slump.calibration_target`."""
    t, sg = slump.calibration_target({"fill_height": fill_height})
    v = math.pi * (0.5 * tube_diameter * 1e3) ** 2 * fill_height * 1e3
    return v, (t["H_mm"], t["angle_deg"]), (sg["H_mm"], sg["angle_deg"])


V_CAL, T_CAL, S_CAL = _scale(slump.CALIBRATION_SCALE["tube_diameter"], slump.CALIBRATION_SCALE["fill_height"])
V_PAPER, T_PAPER, S_PAPER = _scale(slump.PARAMETERS["tube_diameter"].full, slump.PARAMETERS["fill_height"].full)


def iteration_points(it: dict) -> list:
    """[(fricr, fricd, members)] of one stored fit iteration: its centre (where stored) and its FD points."""
    th = [it["theta"]["fricr"], it["theta"]["fricd"]]
    mem = it.get("members", {})
    out = [(th[0], th[1], mem["centre"])] if "centre" in mem else []
    for j, (k, step) in enumerate(zip(("fricr", "fricd"), it.get("fd_steps", []))):
        for sgn in ("+", "-"):
            if k + sgn in mem:
                t = list(th)
                t[j] += step if sgn == "+" else -step
                out.append((t[0], t[1], mem[k + sgn]))
    return out


def fixed_during_lift(d: dict) -> dict:
    """The Params values a stored fit held fixed during its lifts (`calibrate_slump.py --fix`)."""
    return (d.get("scale") or {}).get("fixed_during_lift") or {}


def calibration_points():
    """(source, fricr, fricd, H [mm], angle [deg], angle SE [deg]) of every 4-seed mean at 80 ms
    lifted with the paper's wall law (fits with `--fix` are left out)."""
    pts = []

    def add(src, th, members):
        y = np.asarray(members, float)
        se = float(y[:, 1].std(ddof=1) / math.sqrt(len(y))) if len(y) > 1 else float("nan")
        pts.append((src, float(th[0]), float(th[1]), float(y[:, 0].mean()), float(y[:, 1].mean()), se))

    for f in sorted(glob.glob(os.path.join(HERE, "results", "*_rest80*.json"))):
        d = json.load(open(f))
        name = os.path.basename(f)
        # A fit over several lift speeds stores their outputs side by side: columns 0-1 are its first speed.
        if any("@" in k for k in d.get("target", {})) and not next(iter(d["target"])).endswith("@0.1m/s"):
            continue
        if fixed_during_lift(d):
            continue  # another wall law (e.g. frics 1.5): valley_region.py
        for fr, fd, members in (p for it in d.get("iterations", []) for p in iteration_points(it)):
            add(name, (fr, fd), members)
        for p in d.get("points", []):  # the grid
            pts.append((name, p["theta"]["fricr"], p["theta"]["fricd"], p["outputs"]["H_mm"],
                        p["outputs"]["angle_deg"], float("nan")))
        for r in d.get("rows", []):  # the valley probe
            if r.get("settle_after_clear_s") == 0.08 and r.get("lift_speed") == 0.1:
                pts.append((name, r["fricr"], r["fricd"], r["H_soft_mm"], r["angle_soft_deg"], r["angle_soft_se_deg"]))
    return pts


def mid_points():
    rows = []
    for f in sorted(glob.glob(os.path.join(ROOT, "results", "slump_mid_soft*", "summary.json"))):
        d = json.load(open(f))
        sv, p = d["scenario_parameters"], d["parameters"]
        if abs(p.get("frics", 0.3) - 0.3) > 1e-6 or p.get("fricr_wall") is not None:
            continue  # the paper's wall law only (frics 0.3, wall rolling = fricr): others in base_angle.py
        if p.get("rolling_lever") is not None:
            continue  # eq. (10) read literally: its fricr is not the coefficient the rows list
        v = math.pi * (0.5 * sv["tube_diameter"]) ** 2 * sv["fill_height"]
        H = d["pile_height_mm"]
        cone = equal_volume_cone_angle(H * 1e-3, v)
        rows.append({"folder": os.path.basename(os.path.dirname(f)), "seed": d.get("seed"), "fricr": p["fricr"], "fricd": p["fricd"],
                     "lift_speed_m_per_s": sv["lift_speed"], "simulated_time_s": d["simulated_time_s"],
                     "at_rest": d.get("at_rest"), "H_mm": H, "angle_deg": d["angle_of_repose_deg"],
                     "angle_above_monolayer_deg": d.get("angle_above_monolayer_deg"),
                     "fill_volume_cone_angle_deg": cone, "angle_minus_cone_deg": d["angle_of_repose_deg"] - cone,
                     "run_to_rest": sv["max_time"] >= 0.3 and bool(d.get("tube_cleared")) and bool(d.get("at_rest")),
                     "loss_vs_paper_target": weighted_loss([H, d["angle_of_repose_deg"]], T_PAPER, S_PAPER)})
    return rows


def _spread(v):
    v = np.asarray(v, float)
    return {"mean": float(v.mean()), "sd": float(v.std(ddof=1)), "min": float(v.min()), "max": float(v.max()), "n": int(v.size)}


def best_on_cone(volume_mm3, target=T_PAPER, sigma=S_PAPER, offset=0.0):
    H = np.linspace(0.5 * target[0], 1.5 * target[0], 20001)
    a = equal_volume_cone_angle(H * 1e-3, volume_mm3 * 1e-9) + offset
    loss = ((H - target[0]) / sigma[0]) ** 2 + ((a - target[1]) / sigma[1]) ** 2
    k = int(np.argmin(loss))
    return {"H_mm": float(H[k]), "angle_deg": float(a[k]), "loss": float(loss[k]),
            "cone_angle_at_target_H_deg": float(equal_volume_cone_angle(target[0] * 1e-3, volume_mm3 * 1e-9) + offset),
            "H_of_target_angle_mm": float(H[int(np.argmin(np.abs(a - target[1])))])}


def main(out):
    pts = calibration_points()
    P = np.array([p[1:] for p in pts], float)
    H, A, SE = P[:, 2], P[:, 3], P[:, 4]
    use = H > 1.5
    coef = np.polyfit(H[use], A[use], 3)
    res = A - np.polyval(coef, H)
    v_cal, tgt, tgt_sigma = V_CAL, T_CAL, S_CAL
    g_target = float(np.polyval(coef, tgt[0]))
    Hs = np.linspace(H[use].min(), H[use].max(), 2001)
    lossc = ((Hs - tgt[0]) / tgt_sigma[0]) ** 2 + ((np.polyval(coef, Hs) - tgt[1]) / tgt_sigma[1]) ** 2
    kc = int(np.argmin(lossc))
    near = np.abs(H - 3.1) < 0.3
    cal = {
        "points": [{"source": s, "fricr": a, "fricd": b, "H_mm": h, "angle_deg": g, "angle_se_deg": e,
                    "angle_minus_curve_deg": float(r), "fill_volume_cone_angle_deg": equal_volume_cone_angle(h * 1e-3, v_cal * 1e-9)}
                   for (s, a, b, h, g, e), r in zip(pts, res)],
        "curve": {"form": "angle_deg = cubic in H_mm over the piles with H > 1.5 mm", "coefficients": coef.tolist(),
                  "n_points": int(use.sum()), "residual_sd_deg": float(res[use].std(ddof=4)),
                  "median_angle_se_deg": float(np.nanmedian(SE[use])),
                  "residual_sd_deg_H_2.8_to_3.4_mm": float(res[near].std(ddof=1)) if near.sum() > 2 else None,
                  "n_points_H_2.8_to_3.4_mm": int(near.sum()),
                  "angle_on_curve_at_target_H_deg": g_target,
                  "best_on_curve": {"H_mm": float(Hs[kc]), "angle_deg": float(np.polyval(coef, Hs[kc])), "loss": float(lossc[kc])}},
        "fill_volume_mm3": v_cal,
    }
    cal["angle_minus_cone_deg"] = _spread([p["angle_deg"] - p["fill_volume_cone_angle_deg"] for p in cal["points"]
                                           if p["H_mm"] > 1.5])
    mid = mid_points()
    slow = [m for m in mid if m["lift_speed_m_per_s"] == 0.1 and m["simulated_time_s"] < 0.31]
    d = np.array([m["angle_minus_cone_deg"] for m in slow])
    v_mid = V_PAPER
    rest = [m for m in mid if m["lift_speed_m_per_s"] == 0.1 and m["run_to_rest"]]
    paper = {"experiment": {"H_mm": 7.0, "angle_deg": 21.3}, "ls_dyna": {"H_mm": 7.2, "angle_deg": 23.1}}
    for v in paper.values():
        v["fill_volume_cone_angle_deg"] = equal_volume_cone_angle(v["H_mm"] * 1e-3, v_mid * 1e-9)
        v["angle_minus_cone_deg"] = v["angle_deg"] - v["fill_volume_cone_angle_deg"]
    result = {
        "paper": paper,
        "calibration_scale": cal,
        "paper_tube_grains_x2": {"runs": mid, "lift_0.1_runs_to_300ms": [m["folder"] for m in slow],
                                 "angle_minus_cone_deg": _spread(d),
                                 "angle_minus_cone_deg_at_rest": _spread([m["angle_minus_cone_deg"] for m in rest]) if len(rest) > 1 else None,
                                 "runs_to_rest": [m["folder"] for m in rest],
                                 "least_loss_run_to_rest": min(rest, key=lambda m: m["loss_vs_paper_target"]) if rest else None,
                                 "fill_volume_mm3": v_mid,
                                 "best_on_cone": best_on_cone(v_mid),
                                 "best_on_cone_with_mean_offset": best_on_cone(v_mid, offset=float(d.mean()))},
    }
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with open(out, "w") as f:
        json.dump(result, f, indent=1)
    c = cal["curve"]
    print(f"calibration scale: {len(pts)} piles, {c['n_points']} with H > 1.5 mm; angle = g(H) residual sd "
          f"{c['residual_sd_deg']:.2f} deg (median 4-seed SE {c['median_angle_se_deg']:.2f}); g(3.5 mm) = {g_target:.1f} deg; "
          f"best on the curve {c['best_on_curve']}")
    for m in mid:
        print(f"  {m['folder']:44s} {m['fricr']:.3f} {m['fricd']:.3f} lift {m['lift_speed_m_per_s']:g} "
              f"t {m['simulated_time_s']:.3f}: H {m['H_mm']:.2f} angle {m['angle_deg']:.1f} "
              f"(above monolayer {m['angle_above_monolayer_deg'] or float('nan'):.1f}) cone {m['fill_volume_cone_angle_deg']:.1f} "
              f"loss {m['loss_vs_paper_target']:.1f}{' rest' if m['run_to_rest'] else ''}")
    p = result["paper_tube_grains_x2"]
    print(f"paper tube, grains x2, lift 0.1, <= 300 ms: angle - cone {p['angle_minus_cone_deg']}; at rest "
          f"{p['angle_minus_cone_deg_at_rest']}; best on the cone {p['best_on_cone']}")
    print(f"calibration scale: angle - cone {cal['angle_minus_cone_deg']}")
    print(f"paper: {paper}")
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else os.path.join(HERE, "results", "output_manifold.json"))
