"""The uncertainty region along the (fricr, fricd) valley at frics = 1.5, from stored fits only.

The linearised parameter sd of a fit (`jaxdem.calibrate.parameter_covariance`) uses the Jacobian at
the fitted point; along a curved valley it can understate the uncertainty. This tool puts every
4-seed mean lifted at frics = 1.5 on the calibration scale (the finite-difference points of the
real fits and of the synthetic recovery, the wall probe's rows) through a quadratic surface in
(ln fricr, ln fricd) per output, and maps

    chi2(theta) = sum_k ((y_k(theta) - m_k) / s_k)^2

on a grid, where m are the measurements (the synthetic truth's 4-seed mean, or the paper's target)
and s_k^2 = (scatter of a 4-seed mean about the surface)^2 + (the measurement's own sigma)^2.
The region chi2 <= 6.18 is the 2-sigma (95.4 %) region of two parameters. The columns are common
to every point (common random numbers), so the scatter about the surface is the trajectory chaos
between nearby parameters, which no fit averages away.

    python calibration/valley_region.py [--results DIR] [--out OUT.json]     (seconds, numpy only)

Reads DIR/*_rest80*.json (fits written by calibration/calibrate_slump.py with --fix frics=1.5),
DIR/wall_static_probe_frics1.5.json and DIR/synthetic_recovery_rest80_frics1.5.json.
"""
import argparse
import glob
import json
import math
import os

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
RES = os.path.join(HERE, "results")
CHI2_2SIGMA_2DOF = 6.18
FRICR_RANGE, FRICD_RANGE = (0.25, 1.0), (0.01, 0.7)  # where the surface is fitted and mapped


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


def points(res=RES):
    """[(source, fricr, fricd, H_mm, angle_deg)]: 4-seed means lifted at frics = 1.5."""
    pts = []
    for f in sorted(glob.glob(os.path.join(res, "*_rest80*.json"))):
        d = json.load(open(f))
        if fixed_during_lift(d) != {"frics": 1.5}:
            continue
        for fr, fd, members in (p for it in d.get("iterations", []) for p in iteration_points(it)):
            y = np.asarray(members, float).mean(0)
            pts.append((os.path.basename(f), fr, fd, float(y[0]), float(y[1])))
    probe = os.path.join(res, "wall_static_probe_frics1.5.json")
    if os.path.exists(probe):
        for r in json.load(open(probe)).get("rows", []):
            if abs(r.get("frics", 1.5) - 1.5) < 1e-12:
                pts.append(("wall_static_probe_frics1.5.json", r["fricr"], r["fricd"], r["H_soft_mm"],
                            r["angle_soft_deg"]))
    return pts


def design(fr, fd):
    """Quadratic design matrix in (ln fricr, ln fricd), fricr and fricd [-] of any equal shape."""
    u, v = np.log(fr), np.log(fd)
    return np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], -1)


def fit_surface(pts):
    """Least-squares quadratic per output over the points inside the mapped ranges."""
    sel = [p for p in pts if FRICR_RANGE[0] <= p[1] <= FRICR_RANGE[1] and FRICD_RANGE[0] <= p[2] <= FRICD_RANGE[1]]
    if len(sel) < 12:
        raise ValueError(f"only {len(sel)} stored points at frics 1.5 inside fricr {FRICR_RANGE}, fricd {FRICD_RANGE}")
    A = design(np.array([p[1] for p in sel]), np.array([p[2] for p in sel]))
    Y = np.array([[p[3], p[4]] for p in sel])
    coef, *_ = np.linalg.lstsq(A, Y, rcond=None)
    resid = Y - A @ coef
    dof = len(sel) - A.shape[1]
    scatter = np.sqrt((resid ** 2).sum(0) / dof)
    return coef, scatter, len(sel)


def region(coef, scatter, meas, sigma, marks):
    """chi2 map of the surface `coef` against `meas` (H [mm], angle [deg]) with sigma^2 = scatter^2 +
    sigma^2; the 2-sigma region's extent, fricd's interval per fricr, and chi2 at each of `marks`
    {name: (fricr, fricd)}."""
    fr = np.exp(np.linspace(*np.log(FRICR_RANGE), 241))
    fd = np.exp(np.linspace(*np.log(FRICD_RANGE), 241))
    FR, FD = np.meshgrid(fr, fd, indexing="ij")
    s = np.sqrt(scatter ** 2 + np.asarray(sigma) ** 2)
    chi2 = lambda a, b: (((design(np.asarray(a, float), np.asarray(b, float)) @ coef - meas) / s) ** 2).sum(-1)
    C = chi2(FR, FD)
    inside = C <= CHI2_2SIGMA_2DOF
    out = {"measurements": {"H_mm": meas[0], "angle_deg": meas[1]},
           "measurement_sigma": {"H_mm": sigma[0], "angle_deg": sigma[1]},
           "total_sigma": {"H_mm": float(s[0]), "angle_deg": float(s[1])},
           "min_chi2": float(C.min()),
           "at_min": {"fricr": float(FR.flat[C.argmin()]), "fricd": float(FD.flat[C.argmin()])},
           "region_fraction_of_map": float(inside.mean())}
    if inside.any():
        out["region_2sigma"] = {"fricr": [float(FR[inside].min()), float(FR[inside].max())],
                                "fricd": [float(FD[inside].min()), float(FD[inside].max())],
                                "touches_map_edge": bool(inside[0].any() or inside[-1].any() or inside[:, 0].any()
                                                         or inside[:, -1].any())}
    # The region is a curved valley: its bounding box says little, so list fricd's interval per fricr.
    out["fricd_interval_by_fricr"] = {}
    for a in (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0):
        i = int(np.abs(fr - a).argmin())
        row = FD[i][inside[i]]
        out["fricd_interval_by_fricr"][f"{a:.1f}"] = [float(row.min()), float(row.max())] if row.size else None
    out["points"] = {k: {"fricr": a, "fricd": b, "chi2": float(chi2(a, b)), "inside_2sigma": bool(chi2(a, b) <= CHI2_2SIGMA_2DOF)}
                     for k, (a, b) in marks.items()}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 epilog="Writes the region (JSON) and prints its summary.")
    ap.add_argument("--results", default=RES, help="folder of the stored fits (default calibration/results)")
    ap.add_argument("--out", default=os.path.join(RES, "valley_region_frics1.5.json"), help="output JSON")
    a = ap.parse_args(argv)
    RES_, out_path = a.results, a.out
    pts = points(RES_)
    coef, scatter, n_used = fit_surface(pts)
    res = {"what": __doc__.split("\n\n")[0], "points_stored": len(pts), "points_used": n_used,
           "fricr_range": FRICR_RANGE, "fricd_range": FRICD_RANGE,
           "surface": "quadratic in (ln fricr, ln fricd) per output, least squares",
           "scatter_about_surface": {"H_mm": float(scatter[0]), "angle_deg": float(scatter[1])},
           "chi2_2sigma_2dof": CHI2_2SIGMA_2DOF}
    syn = json.load(open(os.path.join(RES_, "synthetic_recovery_rest80_frics1.5.json")))
    m = np.asarray(syn["measurement_members"], float)
    se = m.std(0, ddof=1) / math.sqrt(len(m))
    marks = {"truth": (syn["truth"]["fricr"], syn["truth"]["fricd"])}
    marks.update({f"start {q} fitted": (r["fitted"]["fricr"], r["fitted"]["fricd"]) for q, r in syn["runs"].items()})
    res["synthetic"] = region(coef, scatter, m.mean(0), se, marks)
    real = {}
    for f in sorted(glob.glob(os.path.join(RES_, "summary_rest80_frics1.5*.json"))):
        d = json.load(open(f))
        real[os.path.basename(f)] = d
    if real:
        d0 = next(iter(real.values()))
        tgt = np.array([d0["target"]["H_mm"], d0["target"]["angle_deg"]])
        sig = np.array([d0["sigma"]["H_mm"], d0["sigma"]["angle_deg"]])
        marks = {f"{k} fitted": (d["fitted"]["fricr"], d["fitted"]["fricd"]) for k, d in real.items()}
        res["real_target"] = region(coef, scatter, tgt, sig, marks)
    with open(out_path, "w") as fh:
        json.dump(res, fh, indent=1)
    print(json.dumps({k: res[k] for k in ("points_stored", "points_used", "scatter_about_surface")}))
    for key in ("synthetic", "real_target"):
        if key in res:
            r = res[key]
            print(key, {k: r[k] for k in ("min_chi2", "at_min", "region_2sigma", "fricd_interval_by_fricr") if k in r})
            for k, p in r["points"].items():
                print("   ", k, p)
    print("wrote", out_path)


if __name__ == "__main__":
    main()
