"""Tabulate the member runs a calibration stored in its evaluation cache (`OUT/evaluations/`).

Every member run of a fit, a grid or a synthetic recovery is one JSON file there
(`jaxdem.calibrate.Ensemble(cache=...)`). This tool groups them by parameter point and reports,
per point, the ensemble mean and its standard error of the fitted outputs (H and the angle the fit
compared: the base angle or the flank fit) and of the hard measures (pile height, flank angle,
base angle atan(H / R99), profile exponent). Runs of other preparations (other laws) or other
observations at the same point are listed apart:

    python calibration/evaluations.py runs/calibration_mid                 # table on stdout
    python calibration/evaluations.py runs/calibration_mid --out points.json

A point is listed only with all of its members (`--members`, default: the most common count).
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import os
import sys
from collections import Counter

#: Hard measures reported per point (keys of `slump_calibration.measure_hard`).
HARD = ("pile_height_mm", "angle_of_repose_deg", "base_angle_deg", "profile_exponent")


def _mean_se(values):
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    if not v:
        return None, None
    m = sum(v) / len(v)
    se = math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1) / len(v)) if len(v) > 1 else None
    return m, se


def points(records: list[dict], members: int | None = None) -> list[dict]:
    """Per parameter point (theta, fixed values, and where recorded the preparation's fingerprint
    and the observation), the member count and the mean and standard
    error of each output and hard measure, sorted by theta. `members`: keep only points with that
    many member runs (default: the most common count)."""
    groups = {}
    for r in records:
        key = json.dumps({"theta": r["theta"], "fixed": r.get("fixed", {}), "prepared": r.get("prepared"),
                          "observe": r.get("observe")}, sort_keys=True)
        groups.setdefault(key, {})[int(r["member"])] = r
    if members is None and groups:
        members = Counter(len(g) for g in groups.values()).most_common(1)[0][0]
    out = []
    for key, g in groups.items():
        if members is not None and len(g) != members:
            continue
        runs = [g[k] for k in sorted(g)]
        row = {**json.loads(key), "members": len(runs), "outputs": [], "hard": {}}
        n_out = len(runs[0]["outputs"])
        for k in range(n_out):
            m, se = _mean_se([r["outputs"][k] for r in runs])
            row["outputs"].append({"mean": m, "se": se})
        for h in HARD:
            m, se = _mean_se([(r.get("hard") or {}).get(h) for r in runs])
            row["hard"][h] = {"mean": m, "se": se}
        row["wall_time_s"] = sum(float(r.get("wall_time_s", 0.0)) for r in runs)
        out.append(row)
    return sorted(out, key=lambda r: tuple(sorted(r["theta"].items())))


def read(folder: str) -> list[dict]:
    """The member-run records of `folder/evaluations/` (or of `folder` itself)."""
    d = os.path.join(folder, "evaluations")
    files = sorted(glob.glob(os.path.join(d if os.path.isdir(d) else folder, "*.json")))
    out = []
    for f in files:
        with open(f) as fh:
            out.append(json.load(fh))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folder", help="a calibration output folder (holding evaluations/)")
    ap.add_argument("--members", type=int, default=None, help="member runs a point needs (default: most common)")
    ap.add_argument("--out", default=None, help="write the points as JSON here")
    a = ap.parse_args(argv)
    recs = read(a.folder)
    if not recs:
        sys.exit(f"no member runs in {a.folder}/evaluations")
    rows = points(recs, a.members)
    fmt = lambda m, se, p: "-" if m is None else (f"{m:.{p}f}" + (f" +- {se:.{p}f}" if se is not None else ""))
    print("theta | fixed | members | H [mm] | fitted angle [deg] | flank [deg] | base angle [deg] | profile exponent")
    for r in rows:
        th = ", ".join(f"{k} {v:.4g}" for k, v in sorted(r["theta"].items()))
        fx = ", ".join(f"{k} {v:.4g}" for k, v in sorted(r["fixed"].items())) or "-"
        o, h = r["outputs"], r["hard"]
        print(f"{th} | {fx} | {r['members']} | {fmt(o[0]['mean'], o[0]['se'], 2)} | {fmt(o[1]['mean'], o[1]['se'], 1)} | "
              f"{fmt(h['angle_of_repose_deg']['mean'], h['angle_of_repose_deg']['se'], 1)} | "
              f"{fmt(h['base_angle_deg']['mean'], h['base_angle_deg']['se'], 1)} | "
              f"{fmt(h['profile_exponent']['mean'], h['profile_exponent']['se'], 2)}")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"folder": a.folder, "points": rows}, f, indent=1)
        print(f"written {a.out}")


if __name__ == "__main__":
    main()
