"""Calibrate fricr (rolling friction) and fricd (particle-wall friction) to the slump test with optax.

The staged study behind the stored fits in calibration/results (calibration/README.md);
`jaxdem calibrate slump` is the one-fit command. Every stage writes its JSON after each iteration:

    python calibration/calibrate_slump.py --stage all --out runs/calibration     # 3-4 h on 2 CPU cores

Stages (`--stage`, comma-separated): `study` (single-trajectory forward-mode derivatives vs
common-random-number central finite differences of the ensemble mean, at 4 horizons, several
steps), `real` (fit to the paper's target at the reduced scale), `synthetic` (recover known
parameters from the `--starts` given; `--lift-speeds 0.1,0.02` fits H and the angle at several lift
speeds of the same columns together), `grid` (baseline: grid search with the real fit's
simulation budget).
`--fix frics=1.5` holds other Params values fixed during every lift (here the wall's static limit;
the columns are filled with the same values unless `--prepare defaults`).
Scale: `jaxdem.scenarios.slump_calibration.CALIBRATION_SCALES` (`--scale`; calibration/README.md says what is scaled).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

PAPER = {"fricr": 0.1, "fricd": 0.3}
#: The coefficients a fit may name (`--fit`) and their Table 3 values [-].
FITTABLE = {"fricr": 0.1, "fricd": 0.3, "frics": 0.3}
BOUNDS = cal = slump = None  # set by _load(): jaxdem is imported after the arguments are parsed


def _load(precision="float64"):
    global BOUNDS, cal, slump
    import jaxdem
    from jaxdem import calibrate as cal_
    from jaxdem.scenarios import slump_calibration as slump_

    if precision == "float64":
        jaxdem.enable_float64()  # the mid-scale piles rest only in float64 at the paper's small overlaps
    cal, slump, BOUNDS = cal_, slump_, slump_.CALIBRATION_BOUNDS
TRUTH = {"fricr": 0.3, "fricd": 0.6}
STARTS = [{"fricr": 0.1, "fricd": 0.3}, {"fricr": 0.7, "fricd": 0.15}, {"fricr": 0.05, "fricd": 1.0},
          {"fricr": 0.3, "fricd": 0.1}, {"fricr": 0.03, "fricd": 0.6}]  # 3, 4: starts for a truth at the paper's point
FD_REL = 0.25          # central FD step, fraction of the parameter (chosen from the gradient study)
STUDY_STEPS = (0.1, 0.25, 0.5)


def targets(sv):
    """Reduced-scale target: H = 7.0/8.0 of the fill height, angle 21.3 +- 0.9 deg kept
    (`slump.calibration_target`)."""
    return slump.calibration_target(sv)


def param_uncertainty(summary):
    """Uncertainty of the fitted parameters through the last Jacobian's inverse: "sd" from the
    seed noise (the ensemble mean's standard error, member spread / sqrt(M) at the fitted point;
    NaN with one member) and "sd_experiment" from the experiment's own sigma (how far the
    parameters move while the outputs stay within one sigma of the target)."""
    it = summary["iterations"][-1]
    J = np.asarray(it["jacobian"])
    Y = np.asarray(summary["achieved_members"])
    sig = np.asarray([summary["sigma"][k] for k in summary["target"]])
    cov_y = np.cov(Y.T) / Y.shape[0] if Y.shape[0] > 1 else np.full((Y.shape[1], Y.shape[1]), np.nan)
    try:
        cov_t = cal.parameter_covariance(J, cov_y, sig)
        cov_e = cal.parameter_covariance(J, np.diag(sig**2), sig)
    except np.linalg.LinAlgError:
        return None
    sd, sd_e = np.sqrt(np.diag(cov_t)), np.sqrt(np.diag(cov_e))
    corr = cov_t / np.outer(sd, sd)
    corr_e = cov_e / np.outer(sd_e, sd_e)
    # One coefficient for two parameters, the matrix (in the order of "fitted") for more.
    pick = (lambda c: float(c[0, 1])) if len(sd) == 2 else (lambda c: c.tolist())
    return {"sd": dict(zip(summary["fitted"], sd.tolist())), "correlation": pick(corr),
            "sd_experiment": dict(zip(summary["fitted"], sd_e.tolist())), "correlation_experiment": pick(corr_e),
            "jacobian_condition_number": float(np.linalg.cond(J))}


def study(model, out, theta0=PAPER):
    prep = model.prepared
    th = np.array([theta0[k] for k in model.names])
    chunk = int(math.ceil(prep.n_steps / 4))
    dt = float(prep.params.dt)
    res = {"theta0": theta0, "seeds": list(prep.seeds), "chunk_steps": chunk,
           "horizons_s": [min(prep.n_steps, chunk * (q + 1)) * dt for q in range(4)], "t_clear_s": prep.t_clear,
           "outputs": ["H_mm (soft)", "angle_deg (soft)"], "scale": prep.describe()}
    path = os.path.join(out, "gradient_study.json")
    t0 = time.perf_counter()
    model.evaluate(th, chunk=chunk)
    res["centre_members"] = model.last_horizon_outputs.tolist()
    res["centre_hard"] = model.last_hard
    res["sim_wall_time_s"] = (time.perf_counter() - t0) / model.n_members
    cal.write_json(path, res)
    t0 = time.perf_counter()
    model.evaluate_jvp(th, chunk=chunk)
    res["jvp_wall_time_s"] = (time.perf_counter() - t0) / model.n_members
    # jvp per member and horizon: [member][horizon] = (y, dy (K, P))
    res["jvp_members"] = [[{"steps": h[0], "y": h[1].tolist(), "dy": h[2].tolist()} for h in hist]
                          for hist in model.last_horizons]
    cal.write_json(path, res)
    fd = {}
    for p, name in enumerate(model.names):
        for rel in STUDY_STEPS:
            h = rel * th[p]
            e = np.zeros_like(th)
            e[p] = h
            model.evaluate(th + e, chunk=chunk)
            yp = model.last_horizon_outputs
            model.evaluate(th - e, chunk=chunk)
            ym = model.last_horizon_outputs
            d = (yp - ym) / (2 * h)  # (M, horizons, K)
            fd[f"{name}:{rel}"] = {"param": name, "rel_step": rel, "h": h, "mean": d.mean(0).tolist(),
                                   "se": (d.std(0, ddof=1) / math.sqrt(d.shape[0])).tolist(),
                                   "members": d.tolist()}
            res["fd"] = fd
            cal.write_json(path, res)
            print(f"[study] FD {name} rel {rel}: end {np.round(d.mean(0)[-1], 3).tolist()} "
                  f"+- {np.round(d.std(0, ddof=1)[-1] / math.sqrt(d.shape[0]), 3).tolist()}", file=sys.stderr)
    # Summary table per horizon and parameter.
    table = []
    J = np.array([[[m[q]["dy"] for q in range(4)] for m in res["jvp_members"]]])[0]  # (M, 4, K, P)
    for q in range(4):
        for p, name in enumerate(model.names):
            row = {"horizon_s": res["horizons_s"][q], "param": name,
                   "jvp_members": J[:, q, :, p].tolist(), "jvp_mean": J[:, q, :, p].mean(0).tolist(),
                   "jvp_se": (J[:, q, :, p].std(0, ddof=1) / math.sqrt(J.shape[0])).tolist()}
            for rel in STUDY_STEPS:
                f = fd[f"{name}:{rel}"]
                row[f"fd_rel{rel}_mean"] = f["mean"][q]
                row[f"fd_rel{rel}_se"] = f["se"][q]
            table.append(row)
    res["table"] = table
    res["wall_time_s_total"] = time.perf_counter() - t0
    cal.write_json(path, res)
    return res


def fit(model, target, sigma, init, out_path, max_iter, extra, lr0=0.5, decay=0.9, fitted="average",
        direction="gradient", lm_damping=0.1, loss_tol=0.25):
    import optax

    sched = optax.exponential_decay(lr0, transition_steps=1, decay_rate=decay)
    if direction == "gauss_newton":
        # lr0 is the fraction of the Levenberg-Marquardt step taken (1 = full step).
        opt, label = optax.sgd(sched), f"Levenberg-Marquardt (damping {lm_damping}) steps x {lr0} x {decay}^k (optax.sgd)"
    else:
        opt, label = optax.adam(sched), f"adam, lr = {lr0} x {decay}^k"
    extra = {**extra, "learning_rate_schedule": label}
    s = cal.calibrate(model, target, sigma, init, BOUNDS, method="crn_fd", fd_steps={k: FD_REL for k in model.names},
                      learning_rate=sched, optimizer=opt, max_iter=max_iter, loss_tol=loss_tol,
                      out=out_path, extra=extra, fitted=fitted, direction=direction, lm_damping=lm_damping)
    s["fitted_uncertainty"] = param_uncertainty(s)
    rest = [h.get("at_rest") for h in s.get("achieved_hard") or []]
    s["achieved_at_rest"] = all(rest) if rest and None not in rest else None
    if s["achieved_at_rest"] is False:
        print(f"[fit] not every pile at the fitted point is at rest (per seed {rest}): measure later (--settle-ms)",
              file=sys.stderr)
    cal.write_json(out_path, s)
    return s


def parse_fixed(text: str) -> dict:
    """`--fix` values {name: value}: Params fields other than the fitted ones, checked eagerly."""
    from jaxdem.params import PARAM_UNITS, make_params

    out = {}
    for item in text.split(","):
        if "=" not in item:
            raise ValueError(f"--fix item {item!r} must be name=value, e.g. frics=1.5")
        k, v = (t.strip() for t in item.split("=", 1))
        if k not in PARAM_UNITS:
            raise ValueError(f"--fix field {k!r} is not a Params field; one of {sorted(PARAM_UNITS)}")
        out[k] = float(v)
    make_params(**out)  # range checks with the field's name and unit
    return out


def parse_bounds(text: str) -> dict:
    """`--bounds` values {name: (lo, hi)} for fittable coefficients, 0 < lo < hi, checked eagerly."""
    out = {}
    for item in text.split(","):
        k, sep, rng = (t.strip() for t in item.partition("="))
        if k not in FITTABLE or not sep:
            raise ValueError(f"--bounds item {item!r} must be NAME=LO:HI with NAME one of {', '.join(FITTABLE)}")
        try:
            lo, hi = (float(v) for v in rng.split(":"))
        except ValueError:
            raise ValueError(f"--bounds {k}: {rng!r} must be LO:HI, two numbers [-]") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
            raise ValueError(f"--bounds {k} = {lo}:{hi} [-] needs 0 < LO < HI")
        out[k] = (lo, hi)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--stage", default="all", help="study,real,synthetic,grid,point or all (point: the ensemble at "
                                                   "--init only, written to point{tag}.json; not part of all)")
    ap.add_argument("--seeds", default="0,1,2,3")
    ap.add_argument("--out", default=os.path.join("runs", "calibration"), help="output folder (default %(default)s)")
    ap.add_argument("--max-iter", type=int, default=8)
    ap.add_argument("--starts", default="0,1,2", help="indices into STARTS for the synthetic recovery")
    ap.add_argument("--budget", type=int, default=0, help="grid budget (default: the real fit's simulations)")
    ap.add_argument("--lr0", type=float, default=0.5, help="adam learning rate of the first iteration (logit space)")
    ap.add_argument("--lr-decay", type=float, default=0.9, help="learning rate factor per iteration")
    ap.add_argument("--fitted", default="average", choices=("average", "last", "best", "step"),
                    help="fitted point: mean of the last half of the iterates, last iterate, lowest estimated loss, "
                         "or the last iterate moved by its step (with --max-iter 1: one Gauss-Newton step)")
    ap.add_argument("--direction", default="gradient", choices=("gradient", "gauss_newton"),
                    help="optimiser direction: the loss gradient (adam) or Levenberg-Marquardt steps (sgd)")
    ap.add_argument("--loss-tol", type=float, default=0.25,
                    help="stop when the weighted loss (sum of squared residuals in sigmas) is below this (default "
                         "%(default)s: both outputs within half a sigma)")
    ap.add_argument("--lm-damping", type=float, default=0.1, help="Levenberg-Marquardt damping (gauss_newton)")
    ap.add_argument("--init", default=None, help="start of the real fit, e.g. fricr=0.3,fricd=0.1 (default the "
                    "paper's %s)" % PAPER)
    ap.add_argument("--truth", default=None, help="synthetic truth, e.g. fricr=0.1,fricd=0.3 (default %s)" % TRUTH)
    ap.add_argument("--settle-ms", type=float, default=None,
                    help="simulated time after the tube has cleared the pile [ms] (default: "
                         "jaxdem.scenarios.slump_calibration.CALIBRATION_SETTLE_S, 200 ms: the pile at rest; the stored "
                         "fits before it name theirs)")
    ap.add_argument("--tag", default="", help="suffix of the result files of every stage (summary{tag}.json, "
                    "synthetic_*{tag}.json, grid_baseline{tag}.json): keeps earlier runs")
    ap.add_argument("--lift-speeds", default=None,
                    help="synthetic stage only: lift the same columns at each of these speeds [m/s] and fit H and the "
                         "angle of every speed together, e.g. 0.1,0.02 (default: the scale's one speed)")
    ap.add_argument("--fix", default=None,
                    help="other Params values held fixed during every lift, e.g. frics=1.5 (the static wall limit; "
                         "default: the paper's Table 3); the columns are prepared with them too unless --prepare defaults")
    ap.add_argument("--fit", default="fricr,fricd",
                    help="the fitted coefficients: fricr,fricd (default) or fricr,fricd,frics (the wall's sliding "
                         "or static coefficient as a third parameter; starts and truths take frics from "
                         "the paper's 0.3 unless --init / --truth name it)")
    ap.add_argument("--seed-noise", action="store_true",
                    help="weight the loss by sqrt(sigma_experiment^2 + se_seed^2), se_seed the "
                         "ensemble mean's standard error at the start (one more evaluation; cal.noise_weighted_sigma)")
    ap.add_argument("--scale", default="mid", choices=("mid", "reduced", "full"),
                    help="mid: the paper's tube, grains x 2 (default); reduced: tube and fill halved as well (the "
                         "stored fits); full: the paper's grain sizes, E 70 MPa (about 28,000 grains per column)")
    ap.add_argument("--precision", default="float64", choices=("float64", "float32"),
                    help="float64 (default; the stored mid-scale fits) or float32 (the full scale: its piles rest "
                         "in float32, docs/results.md, and a member run is about twice as fast)")
    ap.add_argument("--angle", default="base", choices=("flank", "base"),
                    help="angle compared with the experiment's 21.3 deg: base (atan(H / R99), default; "
                         "docs/physics.md §9 says why) or flank (the fit of the radial profile between 0.2 and "
                         "0.8 of the top; the stored reduced-scale fits)")
    ap.add_argument("--bounds", default=None,
                    help="box of fitted coefficients, e.g. fricr=0.005:2 (default slump_calibration.CALIBRATION_BOUNDS)")
    ap.add_argument("--prepare", default="iterate", choices=("iterate", "start", "defaults"),
                    help="where the columns are filled and settled (slump_calibration.PREPARE_MODES): at every "
                         "iterate (default: the loss is read on columns packed by grains of the trial coefficients, "
                         "--fix values included), once at --init, or once at the default coefficients (the stored "
                         "mid- and reduced-scale fits: their reproducing commands name it)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="a slump scenario field for the preparation and every lift, e.g. rolling_wall=same "
                         "(repeatable; the stored fits name the paper-text wall reading: rolling_wall=same, "
                         "wall_sliding=static_dynamic)")
    a = ap.parse_args(argv)
    _load(a.precision)
    global BOUNDS
    if a.bounds:
        BOUNDS = {**BOUNDS, **parse_bounds(a.bounds)}
    if a.settle_ms is None:
        a.settle_ms = slump.CALIBRATION_SETTLE_S * 1e3

    def parse_point(text, flag, base):
        out = dict(base)
        for item in text.split(","):
            k, v = item.split("=")
            if k.strip() not in out:
                raise ValueError(f"{flag} field {k.strip()!r} must be one of {sorted(out)}")
            out[k.strip()] = float(v)
            lo, hi = BOUNDS[k.strip()]
            if not lo < out[k.strip()] < hi:
                raise ValueError(f"{flag} {k.strip()} = {v} [-] must lie inside the calibration bounds ({lo}, {hi})")
        return out

    names = tuple(k.strip() for k in a.fit.split(",") if k.strip())
    if not names or len(set(names)) != len(names) or not set(names) <= set(FITTABLE):
        raise ValueError(f"--fit {a.fit!r} must name one to three different coefficients of {', '.join(FITTABLE)}")
    names = tuple(k for k in FITTABLE if k in names)
    # Starts and truths hold exactly the fitted coefficients (the paper's Table 3 value where unnamed).
    only = lambda d: {k: d.get(k, FITTABLE[k]) for k in names}
    truth_d = parse_point(a.truth, "--truth", only(TRUTH)) if a.truth else only(TRUTH)
    init_d = parse_point(a.init, "--init", only(PAPER)) if a.init else only(PAPER)
    starts = [only(st) for st in STARTS]
    if not (math.isfinite(a.loss_tol) and a.loss_tol >= 0):
        raise ValueError(f"--loss-tol = {a.loss_tol} [-] must be >= 0")
    fkw = dict(lr0=a.lr0, decay=a.lr_decay, fitted=a.fitted, direction=a.direction, lm_damping=a.lm_damping,
               loss_tol=a.loss_tol)
    stages = {"study", "real", "synthetic", "grid"} if a.stage == "all" else set(a.stage.split(","))
    if not stages <= {"study", "real", "synthetic", "grid", "point"}:
        raise ValueError(f"--stage {a.stage!r}: expected stages of study, real, synthetic, grid, point (or all)")
    clock = time.perf_counter()
    seeds = tuple(int(s) for s in a.seeds.split(","))
    if not a.settle_ms >= 0:
        raise ValueError(f"--settle-ms = {a.settle_ms} [ms] must be >= 0")
    speeds = None
    if a.lift_speeds:
        speeds = [float(v) for v in a.lift_speeds.split(",")]
        if stages != {"synthetic"}:
            raise ValueError(f"--lift-speeds {a.lift_speeds} applies to --stage synthetic only (the paper measured "
                             f"one lift, at an unstated speed), got --stage {a.stage}")
        for v in speeds:
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"--lift-speeds: {v} [m/s] must be > 0")
    fixed = parse_fixed(a.fix) if a.fix else {}
    if set(fixed) & set(names):
        raise ValueError(f"--fix {sorted(set(fixed) & set(names))} names a fitted coefficient (--fit {a.fit})")
    from jaxdem.experiment import parse_sets

    laws = parse_sets(a.set)
    law_slots = ("tangential_law", "rolling_law", "rolling_wall", "wall_sliding")
    for k, v in laws.items():
        if k not in law_slots or not isinstance(v, str):
            raise ValueError(f"--set {k}={v}: expected NAME=VALUE with NAME one of {', '.join(law_slots)} "
                             f"(physical values: --fix)")
    if a.prepare != "defaults" and speeds:
        raise ValueError(f"--lift-speeds needs columns prepared once (--prepare defaults), got --prepare {a.prepare}")
    if a.prepare != "defaults" and "study" in stages:
        raise ValueError(f"--stage study reads one preparation (--prepare defaults), got --prepare {a.prepare}")
    if a.prepare == "iterate" and "synthetic" in stages:
        raise ValueError("--stage synthetic: give --prepare start or defaults (the truth's measurements and every "
                         "start must share one preparation for the recovery to be a test of the fit alone)")
    os.makedirs(a.out, exist_ok=True)  # after every check: a refused command leaves nothing behind
    base_scale, base = slump.CALIBRATION_SCALES[a.scale]
    cache = os.path.join(a.out, "evaluations")  # every member run: a rerun of the command replays them
    # The grid's first point is its own start; "start" and "iterate" fits start at --init.
    model, sv = slump.slump_model(seeds, a.scale, a.precision, names=names, fixed=fixed, prepare=a.prepare,
                                  start=init_d, cache=cache, angle=a.angle, settle_s=a.settle_ms * 1e-3,
                                  progress=False, member_progress=True, **laws)
    prep = model.prepared
    prep_s = time.perf_counter() - clock
    target, sigma = targets(sv)
    noise = None
    if a.seed_noise:
        if speeds:
            raise ValueError("--seed-noise applies to one lift speed (the real and grid stages)")
        sigma, noise = cal.noise_weighted_sigma(model, init_d, sigma)
        print(f"[seed noise] at {noise['at']}: se {noise['seed_standard_error']} -> sigma {sigma}", file=sys.stderr)
    if speeds:
        # One model per speed on the same columns (common random numbers across speeds).
        model = cal.StackedModel([slump.SlumpEnsemble(prep.with_lift(lift_speed=v, settle_s=a.settle_ms * 1e-3),
                                                      names=names, fixed=fixed, progress=True, cache=cache,
                                                      angle=a.angle)
                                  for v in speeds])
        sigma = {f"{k}@{v:g}m/s": sigma[k] for v in speeds for k in sigma}
        target = {f"{k}@{v:g}m/s": target[k] for v in speeds for k in target}
    scaled = {"reduced": "tube 14->7 mm, fill 8->4 mm, grain diameters x2, E 70 GPa -> 70 MPa, lift 0.05 -> 0.1 m/s; "
                         "H target 7.0 mm -> 7.0/8.0 x fill = 3.5 mm, angle target 21.3 +- 0.9 deg kept; ",
              "mid": "the paper's tube and fill, grain diameters x2, E 70 GPa -> 70 MPa, lift 0.1 m/s; "
                     "targets H 7.0 mm, angle 21.3 +- 0.9 deg; ",
              "full": "the paper's tube, fill and grain sizes, E 70 GPa -> 70 MPa, lift 0.1 m/s; "
                      "targets H 7.0 mm, angle 21.3 +- 0.9 deg; "}[a.scale]
    scale = {"name": {"reduced": "calibration (reduced)", "mid": "mid", "full": "full"}[a.scale], "overrides": base,
             **prep.describe(), "preparation_wall_time_s": prep_s, "machine": "2-core CPU (shared)",
             "dtype": a.precision,
             "scaled": scaled + f"measured {a.settle_ms:g} ms after the tube has cleared the pile"
                       + (f"; lifted with {fixed}" if fixed else "")
                       + {"defaults": "; columns prepared at the default coefficients",
                          "start": "; columns prepared at the start of the fit",
                          "iterate": "; columns prepared at every iterate"}[a.prepare]
                       + (f"; laws {laws}" if laws else ""),
             "fixed_during_lift": fixed, "loss_weights": noise or "experiment only", "angle": a.angle,
             "prepared_at": a.prepare}
    print(f"[prepare] {prep.describe()['grains_per_seed']} grains, {prep.n_steps} lift steps, {prep_s:.0f} s",
          file=sys.stderr)
    if "study" in stages:
        study(model, a.out, only(PAPER))
    if "real" in stages:
        s = fit(model, target, sigma, init_d, os.path.join(a.out, f"summary{a.tag}.json"), a.max_iter,
                {"scale": scale, "seeds": list(seeds), "stage": f"real fit to the experiment's target ({a.scale} scale)",
                 "paper_hand_calibration": {"fricr": 0.1, "fricd": 0.3, "ls_dyna_H_mm": 7.2, "ls_dyna_angle_deg": 23.1}},
                **fkw)
        print(json.dumps({k: s[k] for k in ("fitted", "achieved", "simulations", "wall_time_s")}), file=sys.stderr)
    if "synthetic" in stages:
        TRUTH_ = truth_d
        path = os.path.join(a.out, f"synthetic_recovery{a.tag}.json")
        res = json.load(open(path)) if os.path.exists(path) else {"truth": TRUTH_, "runs": {}}
        same = (res.get("truth") == TRUTH_ and res.get("seeds") == list(seeds) and "measurements" in res
                and res.get("scale", {}).get("scaled") == scale["scaled"] and res.get("lift_speeds") == speeds)
        if not same:
            if res.get("runs"):
                raise ValueError(f"{path} holds runs for truth {res.get('truth')}, seeds {res.get('seeds')} and another "
                                 f"scale or settling time; give another --tag for truth {TRUTH_}")
            res = {"truth": TRUTH_, "runs": {}}
            truth = np.array([TRUTH_[k] for k in model.names])
            y = model.evaluate(truth)
            meas = dict(zip(target, y.mean(0).tolist()))
        else:
            # Re-evaluating the truth in another process can differ by the seed noise (the shared
            # neighbour capacity may grow differently), so later starts fit the stored measurements.
            meas, y = res["measurements"], np.asarray(res["measurement_members"])
            print(f"[synthetic] reusing the stored measurements of {path}: {meas}", file=sys.stderr)
        res.update({"truth": TRUTH_, "measurements": meas, "measurement_members": y.tolist(), "sigma": sigma,
                    "scale": scale, "seeds": list(seeds), "lift_speeds": speeds})
        for q in (int(i) for i in a.starts.split(",")):
            s = fit(model, meas, sigma, starts[q], os.path.join(a.out, f"synthetic_start{q}{a.tag}.json"), a.max_iter,
                    {"scale": scale, "seeds": list(seeds), "stage": f"synthetic recovery, start {q}", "truth": TRUTH_},
                    **fkw)
            u = s.get("fitted_uncertainty") or {}
            res["runs"][str(q)] = {"start": starts[q], "measurements": meas, "fitted": s["fitted"], "achieved": s["achieved"],
                                   "simulations": s["simulations"], "loss_history": s["loss_history"],
                                   "fitted_uncertainty": u, "wall_time_s": s["wall_time_s"], "direction": a.direction,
                                   "error": {k: s["fitted"][k] - TRUTH_[k] for k in TRUTH_},
                                   "within_2sd": ({k: abs(s["fitted"][k] - TRUTH_[k]) <= 2 * u["sd"][k] for k in TRUTH_}
                                                  if u else None)}
            cal.write_json(path, res)
    if "point" in stages:
        path = os.path.join(a.out, f"point{a.tag}.json")
        th = np.array([init_d[k] for k in model.names])
        cal.at_centre(model, th)
        t0 = time.perf_counter()
        y = np.asarray(model.evaluate(th))
        pr = model.prepared
        res = {"at": init_d, "fixed_during_lift": fixed, "target": target, "sigma": sigma,
               "outputs": dict(zip(target, y.mean(0).tolist())),
               "member_sd": dict(zip(target, (y.std(0, ddof=1) if len(y) > 1 else np.zeros(y.shape[1])).tolist())),
               "members": y.tolist(), "hard": model.last_hard, "grains_per_seed": list(pr.n_grains),
               "hard_mean": {k: float(np.mean([h[k] for h in model.last_hard])) for k in (model.last_hard or [{}])[0]
                             if all(isinstance(h.get(k), (int, float)) for h in model.last_hard)},
               "at_rest": [h.get("at_rest") for h in model.last_hard],
               "loss": cal.weighted_loss(y.mean(0), [target[k] for k in target], [sigma[k] for k in target]),
               "wall_time_s": time.perf_counter() - t0, "scale": scale, "seeds": list(seeds)}
        cal.write_json(path, res)
        print(json.dumps({k: res[k] for k in ("at", "outputs", "grains_per_seed")}), file=sys.stderr)
    if "grid" in stages:
        budget = a.budget
        if not budget:
            real = os.path.join(a.out, f"summary{a.tag}.json")
            budget = json.load(open(real))["simulations"] if os.path.exists(real) else 8 * 4 * len(seeds) + len(seeds)
        g = cal.grid_search(model, target, sigma, BOUNDS, budget, out=os.path.join(a.out, f"grid_baseline{a.tag}.json"),
                            extra={"scale": scale, "seeds": list(seeds)},
                            log_axes=tuple(k for k in ("fricr", "fricd") if k in names))
        print(json.dumps({k: g[k] for k in ("fitted", "achieved", "achieved_loss", "simulations")}), file=sys.stderr)
    print(f"[done] {time.perf_counter() - clock:.0f} s", file=sys.stderr)


if __name__ == "__main__":
    main()
