"""How much each contact-law option moves the mid-scale slump pile (docs/results.md, "Law options").

The mid-scale slump (the paper's tube, grains x 2, E 70 MPa, lift 0.1 m/s, the paper's Table 3
values, the paper-text wall reading) is run once per option of the law table and seed, and the
piles' height, flank angle, base angle and profile exponent are collected with their seed
spread:

    python results/law_options.py --runs runs/options                 # run what is missing, then collect
    python results/law_options.py --runs runs/options --seeds 0,1,2,3
    python results/law_options.py --runs runs/options --collect       # collect the finished runs only

Each run is `jaxdem run slump` with the fields below (its folder `RUNS/NAME_sSEED` holds the output
contract; an interrupted run is resumed). The collection is written to
`results/slump/law_options.json` (or `--out`).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))

#: The common set-up: the mid-scale slump at the paper's values, under the paper-text wall reading
#: (frics static, fricd sliding, the wall rolling at fricr) that the LIGGGHTS comparison used.
BASE = {"size_scale": 2.0, "youngs_modulus": 70e6, "lift_speed": 0.1, "max_time": 0.3,
        "rolling_wall": "same", "wall_sliding": "static_dynamic"}

#: Option name -> the law-table fields it changes (docs/physics.md §2).
OPTIONS = {
    "default": {},
    "tang_outside": {"tangential_law": "coulomb_dashpot_outside"},
    "roll_outside": {"rolling_law": "spring_dashpot_outside"},
    "both_outside": {"tangential_law": "coulomb_dashpot_outside", "rolling_law": "spring_dashpot_outside"},
    "particle_radius": {"rolling_law": "spring_particle_radius"},
}

#: Summary keys collected per run.
KEYS = ("pile_height_mm", "angle_of_repose_deg", "base_angle_deg", "profile_exponent", "footprint_radius_mm")


def command(name: str, seed: int, out: str) -> list[str]:
    """The `jaxdem run slump` arguments of one option and seed."""
    sets = {**BASE, **OPTIONS[name]}
    args = ["run", "slump", "--scale", "full", "--precision", "mixed", "--seed", str(seed), "--out", out]
    for k, v in sets.items():
        args += ["--set", f"{k}={v}"]
    return args


def finished(folder: str) -> bool:
    """Whether `folder` holds a finished run (its manifest says so)."""
    try:
        with open(os.path.join(folder, "manifest.json")) as f:
            return json.load(f).get("status") == "finished"
    except (OSError, ValueError):
        return False


def _stats(values: list[float]) -> dict:
    n = len(values)
    mean = sum(values) / n
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1)) if n > 1 else None
    return {"n": n, "mean": mean, "sd": sd}


def collect(summaries: dict[str, dict[int, dict]]) -> dict:
    """The collection from {option: {seed: summary}}: per run the `KEYS`, `at_rest` and wall time;
    per option the mean and seed sd of each key; per option other than "default" the difference
    of means from "default" with its standard error (each side's sd / sqrt(n), pooled over the
    options with two or more seeds where a side has one seed)."""
    runs, per = {}, {}
    for name, by_seed in summaries.items():
        runs[name] = {str(s): {**{k: d.get(k) for k in KEYS}, "at_rest": d.get("at_rest"),
                               "particle_count": d.get("particle_count"), "wall_time_s": d.get("wall_time_s"),
                               "simulated_time_s": d.get("simulated_time_s")}
                      for s, d in sorted(by_seed.items())}
        per[name] = {k: _stats([float(d[k]) for d in by_seed.values()]) for k in KEYS} if by_seed else {}
    # Pooled seed sd per key over the options with >= 2 seeds (the runs' own noise).
    pooled = {}
    for k in KEYS:
        num = sum((s[k]["n"] - 1) * s[k]["sd"] ** 2 for s in per.values() if s and s[k]["sd"] is not None)
        dof = sum(s[k]["n"] - 1 for s in per.values() if s and s[k]["sd"] is not None)
        pooled[k] = {"sd": math.sqrt(num / dof) if dof else None, "dof": dof}
    diff = {}
    base = per.get("default")
    for name, s in per.items():
        if name == "default" or not s or not base:
            continue
        diff[name] = {}
        for k in KEYS:
            sd = pooled[k]["sd"]
            se = (math.sqrt(sd**2 / s[k]["n"] + sd**2 / base[k]["n"]) if sd is not None else None)
            d = s[k]["mean"] - base[k]["mean"]
            diff[name][k] = {"difference": d, "standard_error": se,
                             "in_standard_errors": (d / se if se else None)}
    return {"base": BASE, "options": OPTIONS, "runs": runs, "per_option": per, "pooled_seed_sd": pooled,
            "difference_from_default": diff}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", default=os.path.join("runs", "options"), help="folder of the runs")
    ap.add_argument("--seeds", default="0,1", help="comma-separated seeds (default %(default)s)")
    ap.add_argument("--options", default=",".join(OPTIONS), help="comma-separated option names")
    ap.add_argument("--collect", action="store_true", help="do not run: collect the finished runs only")
    ap.add_argument("--out", default=os.path.join(HERE, "slump", "law_options.json"))
    a = ap.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",") if s.strip()]
    names = [n.strip() for n in a.options.split(",") if n.strip()]
    unknown = sorted(set(names) - set(OPTIONS))
    if unknown:
        ap.error(f"--options {unknown}: known options are {list(OPTIONS)}")
    if not a.collect:
        from jaxdem.cli import main as jaxdem_main

        for s in seeds:
            for name in names:
                folder = os.path.join(a.runs, f"{name}_s{s}")
                if finished(folder):
                    continue
                resume = ["--resume"] if os.path.exists(os.path.join(folder, "manifest.json")) else []
                print(f"[law_options] {name} seed {s}", file=sys.stderr, flush=True)
                rc = jaxdem_main(command(name, s, folder) + resume)
                if rc:
                    sys.exit(f"jaxdem run for {name} seed {s} failed (exit {rc})")
    summaries = {}
    for name in names:
        summaries[name] = {}
        for s in seeds:
            folder = os.path.join(a.runs, f"{name}_s{s}")
            if finished(folder):
                with open(os.path.join(folder, "summary.json")) as f:
                    summaries[name][s] = json.load(f)
    out = collect(summaries)
    out["command"] = "python results/law_options.py " + " ".join(argv if argv is not None else sys.argv[1:])
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    with open(a.out, "w") as f:
        json.dump(out, f, indent=1)
    for name in names:
        s = out["per_option"].get(name)
        if s:
            print(f"{name:16s} n={s['pile_height_mm']['n']}  H {s['pile_height_mm']['mean']:.2f} mm  "
                  f"flank {s['angle_of_repose_deg']['mean']:.1f} deg  base {s['base_angle_deg']['mean']:.1f} deg")
    print(f"written {a.out}")


if __name__ == "__main__":
    main()
