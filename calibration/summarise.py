"""Summarise calibration/results/*.json into calibration/results/report.json (and print it).

    python calibration/summarise.py [--results calibration/results]

For every fit: start, fitted (the run's rule) and, from the iterations, the mean of the last half
of the iterates (logit space); achieved outputs and loss at the fitted point; simulations; wall
time. For the synthetic runs: the error against the truth and its Mahalanobis distance under
the seed-noise covariance (ensemble-mean standard error mapped through the inverse Jacobian).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from jaxdem.calibrate import BoxTransform, write_json  # noqa: E402

BT = BoxTransform.from_dict({"fricr": (0.005, 1.0), "fricd": (0.01, 1.5)})


def fit_row(d):
    th = np.array([[it["theta"]["fricr"], it["theta"]["fricd"]] for it in d["iterations"]])
    us = np.array([BT.to_unconstrained(t) for t in th])
    row = {"initial": d["initial"], "fitted": d["fitted"], "fitted_rule": d.get("fitted_rule", "lowest estimated loss"),
           "mean_of_last_half_iterates": BT.as_dict(BT.to_physical(us[len(us) // 2:].mean(0))),
           "achieved": d.get("achieved"), "achieved_member_sd": d.get("achieved_member_sd"),
           "achieved_loss": d.get("achieved_loss"), "loss_history": d["loss_history"],
           "iterations": len(d["iterations"]), "simulations": d["simulations"], "wall_time_s": d.get("wall_time_s"),
           "learning_rate_schedule": d.get("learning_rate_schedule", "adam, lr = 0.4 x 0.8^k"),
           "fitted_uncertainty": d.get("fitted_uncertainty")}
    if "truth" in d and d.get("fitted_uncertainty"):
        u = d["fitted_uncertainty"]
        sd = np.array([u["sd"]["fricr"], u["sd"]["fricd"]])
        c = u["correlation"]
        cov = np.array([[sd[0] ** 2, c * sd[0] * sd[1]], [c * sd[0] * sd[1], sd[1] ** 2]])
        err = np.array([d["fitted"]["fricr"] - d["truth"]["fricr"], d["fitted"]["fricd"] - d["truth"]["fricd"]])
        row["error"] = dict(zip(("fricr", "fricd"), err.tolist()))
        row["error_in_sd"] = dict(zip(("fricr", "fricd"), (err / sd).tolist()))
        row["mahalanobis"] = float(np.sqrt(err @ np.linalg.solve(cov, err)))
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--results", default=os.path.join(HERE, "results"))
    a = ap.parse_args(argv)
    R = a.results
    rep = {}
    for name in sorted(glob.glob(os.path.join(R, "synthetic_start*.json"))):
        rep[os.path.basename(name)[:-5]] = fit_row(json.load(open(name)))
    reals = sorted(glob.glob(os.path.join(R, "summary*.json"))) + [os.path.join(R, "run1", "summary.json")]
    for p in reals:
        if os.path.exists(p):
            rep["real:" + os.path.relpath(p, R)] = fit_row(json.load(open(p)))
    for p in sorted(glob.glob(os.path.join(R, "grid_baseline*.json"))):
        g = json.load(open(p))
        key = "grid" + os.path.basename(p)[len("grid_baseline"):-5]  # grid, grid_gn, ...
        rep[key] = {k: g.get(k) for k in ("method", "fitted", "achieved", "achieved_loss", "simulations", "wall_time_s")}
    p = os.path.join(R, "synthetic_recovery.json")
    if os.path.exists(p):
        s = json.load(open(p))
        rep["synthetic_truth"] = {"truth": s["truth"], "measurements": s["measurements"],
                                  "member_sd": np.std(np.asarray(s["measurement_members"]), 0, ddof=1).tolist()}
    write_json(os.path.join(R, "report.json"), rep)
    print(json.dumps(rep, indent=1))


if __name__ == "__main__":
    main()
