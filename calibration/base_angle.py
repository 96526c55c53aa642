"""The other reading of the paper's angle: atan(H / R_base) of the pile's height and base.

Spec PHYSICS 9 reads the paper's 21.3 deg as a flank slope. A photograph also gives the angle
from the pile's height and the radius of its base; with H = 7.0 mm that base is R = 7.0 /
tan(21.3 deg) = 17.95 mm (LS-DYNA's 7.2 mm / 23.1 deg: 16.88 mm). This script asks whether any
stored pile of the paper's tube comes near that pair under this reading, and which shape it would
need: the profile h(r) = H (1 - r / R)^n holding the tube's 1231.5 mm3 (`measure.profile_exponent`;
n = 1 is the cone, n > 1 a concave pile). For that family at H = 7.0 mm it also gives the flank
angle the spec's estimator would measure (the spec's reading).

Stored results only (seconds): every `results/slump_mid_soft*/` and `results/slump_full_soft/`
run; the base is `measure.footprint_radius` (99 % of the grain volume) of the last frame, from the
summary's `footprint_radius_mm` where the run wrote it, else from its `trajectory.h5` (not kept in
git: such a run is listed with its source) and skipped when neither exists. R99 counts the
scattered one-grain apron; the pile's body (the profile above a monolayer, from the summary's
radial profile) is reported beside it.

    python calibration/base_angle.py [OUT.json]     (default results/base_angle.json)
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
from jaxdem.measure import angle_of_repose, footprint_radius, profile_exponent  # noqa: E402
from jaxdem.scenarios import slump  # noqa: E402

FRACTION = 0.99
_T, _S = slump.calibration_target({"fill_height": slump.PARAMETERS["fill_height"].full})
TARGET, SIGMA = (_T["H_mm"], _T["angle_deg"]), (_S["H_mm"], _S["angle_deg"])
V_PAPER = math.pi * (0.5 * slump.PARAMETERS["tube_diameter"].full) ** 2 * slump.PARAMETERS["fill_height"].full


def _reading(H_mm, R_mm, v=V_PAPER):
    return {"base_angle_deg": math.degrees(math.atan2(H_mm, R_mm)),
            "profile_exponent": profile_exponent(H_mm * 1e-3, R_mm * 1e-3, v)}


def body_radius_mm(summary, size_scale):
    """Outer edge [mm] of the last radial-profile bin, counted outward from the centre, whose surface
    stands above a monolayer (`slump.monolayer_height` of the largest grain): the pile's body
    without the scattered one-grain apron that R99 includes."""
    from jaxdem.packing import SIZE_DISTRIBUTIONS

    largest_radius = 0.5 * size_scale * float(np.max(SIZE_DISTRIBUTIONS["river_sand"][0]))  # [m]
    mono_mm = slump.monolayer_height(largest_radius) * 1e3
    prof = summary["radial_profile_mm"]
    c = np.asarray(prof["r"], float)
    h = np.asarray([np.nan if v is None else v for v in prof["height"]], float)
    above = np.nan_to_num(h, nan=0.0) >= mono_mm
    k = int(np.argmin(above)) if not above.all() else len(above)
    return float(c[k - 1] + 0.5 * (c[1] - c[0])) if k > 0 else 0.0


def runs():
    rows = []
    for f in sorted(glob.glob(os.path.join(ROOT, "results", "slump_*soft*", "summary.json"))):
        d = json.load(open(f))
        folder = os.path.dirname(f)
        sv, p = d["scenario_parameters"], d["parameters"]
        if "footprint_radius_mm" in d:
            R, src = d["footprint_radius_mm"], "summary.json"
        elif os.path.exists(os.path.join(folder, "trajectory.h5")):
            import h5py

            with h5py.File(os.path.join(folder, "trajectory.h5"), "r") as h:
                x, r, act = h["position"][-1], h["radius"][-1], h["active"][-1].astype(bool)
            R, src = footprint_radius(x, r, act, FRACTION) * 1e3, "trajectory.h5 (last frame)"
        else:
            continue
        v = math.pi * (0.5 * sv["tube_diameter"]) ** 2 * sv["fill_height"]
        H = d["pile_height_mm"]
        Rb = body_radius_mm(d, sv["size_scale"])
        body, base = _reading(H, Rb, v), _reading(H, R, v)
        rows.append({"folder": os.path.basename(folder), "source": src, "size_scale": sv["size_scale"],
                     "seed": d.get("seed"), "fricr": p["fricr"], "fricd": p["fricd"],
                     # The wall law and the rolling law's reading, so that every row says what it ran.
                     "frics": p.get("frics", 0.3), "fricr_wall": p.get("fricr_wall"),
                     "rolling_lever": p.get("rolling_lever"),
                     "lift_speed_m_per_s": sv["lift_speed"], "simulated_time_s": d["simulated_time_s"],
                     "at_rest": d.get("at_rest"), "H_mm": H, "flank_angle_deg": d["angle_of_repose_deg"],
                     "footprint_radius_mm": R, **base,
                     "body_radius_mm": Rb, "body_base_angle_deg": body["base_angle_deg"],
                     "lost_particles": d.get("lost_particles"),
                     # The paper's (7.0 mm, 21.3 deg) with the calibration's weights, each reading.
                     "loss_flank_reading": weighted_loss([H, d["angle_of_repose_deg"]], TARGET, SIGMA),
                     "loss_base_reading_R99": weighted_loss([H, base["base_angle_deg"]], TARGET, SIGMA),
                     "loss_base_reading_body": weighted_loss([H, body["base_angle_deg"]], TARGET, SIGMA)})
    return rows


def power_law_family(H_mm=7.0, exponents=(0.6, 0.8, 1.0, 1.2, 1.4, 1.6, 1.8, 1.93, 2.0, 2.5, 3.0, 4.0),
                     bin_mm=0.5):
    """Profiles h = H (1 - r/R)^n holding the tube's fill at H = `H_mm`: their base radius, base
    angle and the flank angle the spec's estimator (`measure.angle_of_repose`, 0.2-0.8 of the
    top, `bin_mm` bins sampled at the bin centres) gives them."""
    out = []
    for n in exponents:
        R = math.sqrt(V_PAPER * 1e9 * (n + 1) * (n + 2) / (2 * math.pi * H_mm))
        c = np.arange(0.5 * bin_mm, R, bin_mm)
        a, win = angle_of_repose(c * 1e-3, H_mm * 1e-3 * (1 - c / R) ** n)
        out.append({"profile_exponent": n, "base_radius_mm": R, "base_angle_deg": math.degrees(math.atan(H_mm / R)),
                    "flank_angle_deg": a, "flank_window_mm": [w * 1e3 for w in win]})
    return out


def main(out):
    rows = runs()
    family = power_law_family()
    need = {}
    for name, (H, a) in {"experiment": (7.0, 21.3), "ls_dyna": (7.2, 23.1)}.items():
        R = H / math.tan(math.radians(a))
        need[name] = {"H_mm": H, "angle_deg": a, "base_radius_mm": R,
                      "profile_exponent": profile_exponent(H * 1e-3, R * 1e-3, V_PAPER)}
    ex = np.array([r["profile_exponent"] for r in rows]) if rows else np.zeros(0)
    result = {"fraction_of_grain_volume": FRACTION, "fill_volume_mm3": V_PAPER * 1e9, "paper_needs": need,
              "power_law_profiles_at_7mm": family,
              "runs": rows,
              "profile_exponent_spread": ({"mean": float(ex.mean()), "min": float(ex.min()), "max": float(ex.max()),
                                           "n": int(ex.size)} if ex.size else None)}
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with open(out, "w") as f:
        json.dump(result, f, indent=1)
    for k, v in need.items():
        print(f"{k}: H {v['H_mm']} mm, {v['angle_deg']} deg as atan(H/R): R {v['base_radius_mm']:.2f} mm, "
              f"n {v['profile_exponent']:.2f}")
    for f in family:
        print(f"  h = H (1 - r/R)^{f['profile_exponent']:g} at 7.0 mm: R {f['base_radius_mm']:.2f} mm, base angle "
              f"{f['base_angle_deg']:.1f} deg, flank fit {f['flank_angle_deg']:.1f} deg")
    for r in rows:
        print(f"  {r['folder']:44s} {r['fricr']:.3g} {r['fricd']:.3g} lift {r['lift_speed_m_per_s']:g}: H {r['H_mm']:.2f} "
              f"R99 {r['footprint_radius_mm']:.2f} base {r['base_angle_deg']:.1f} (flank {r['flank_angle_deg']:.1f}) "
              f"n {r['profile_exponent']:.2f}; body R {r['body_radius_mm']:.2f} base {r['body_base_angle_deg']:.1f}; "
              f"loss flank {r['loss_flank_reading']:.1f}, base R99 {r['loss_base_reading_R99']:.1f}, "
              f"body {r['loss_base_reading_body']:.1f}")
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else os.path.join(HERE, "results", "base_angle.json"))
