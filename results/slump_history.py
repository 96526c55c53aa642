"""How a slump pile's height and base evolve after the lift (docs/results.md, "Is the pile at rest?").

Reads finished `jaxdem run slump` folders, measures H, R99 and the base angle atan(H / R99) at every
trajectory frame (`jaxdem.scenarios.slump.pile_history`) and writes them, with each run's
parameters, into one JSON; `--plot` draws R99 and the base angle against the time since the lift
started:

    python results/slump_history.py full=runs/slump/full_best_fit mid=runs/slump/mid_best_fit_t250 \
        --at 0.169 --out results/slump/best_fit_history.json --plot results/slump/best_fit_history.png

`--at T` also records the measures at the frame nearest T [s] after the lift started (the
calibration measures its members at the tube's clearing time + 80 ms, 0.169 s at the mid scale).
"""

from __future__ import annotations

import argparse
import json
import math
import os

from jaxdem.scenarios import slump

#: Summary keys copied per run.
KEYS = ("scale", "seed", "dtype", "particle_count", "at_rest", "simulated_time_s", "pile_height_mm",
        "footprint_radius_mm", "base_angle_deg", "profile_exponent", "angle_of_repose_deg", "lost_particles",
        "kinetic_energy_J", "wall_time_s", "particle_steps_per_s")
#: Parameters copied per run.
PARAMS = ("fricr", "fricd", "frics", "youngs_modulus")
#: Scenario values copied per run.
SCENARIO = ("size_scale", "lift_speed", "rolling_wall", "wall_sliding", "plate_size")


def collect(label: str, folder: str, at: float | None = None) -> dict:
    """One run's record: its summary keys, parameters, pile history and, with `at` [s], the
    measures at the frame nearest that time since the lift started."""
    try:
        with open(os.path.join(folder, "summary.json")) as f:
            summary = json.load(f)
    except OSError as e:
        raise ValueError(f"{label}: {folder} holds no finished slump run (summary.json: {e.strerror})") from None
    if summary.get("scenario") != "slump":
        raise ValueError(f"{label}: {folder} is a {summary.get('scenario')!r} run, not a slump")
    # Summaries written since the slump records its history carry it; older ones are measured again.
    hist = summary.get("history") or slump.pile_history(os.path.join(folder, "trajectory.h5"))
    rec = {"folder": folder, **{k: summary.get(k) for k in KEYS},
           "parameters": {k: summary["parameters"].get(k) for k in PARAMS},
           "scenario_parameters": {k: summary["scenario_parameters"].get(k) for k in SCENARIO},
           "footprint_growth_mm_per_s": hist["footprint_growth_mm_per_s"], "history": hist}
    if at is not None:
        k = min(range(len(hist["time_s"])), key=lambda i: abs(hist["time_s"][i] - at))
        rec["at"] = {name: hist[name][k] for name in ("time_s", "pile_height_mm", "footprint_radius_mm",
                                                      "base_angle_deg")}
    return rec


def plot(path: str, records: dict) -> None:
    """R99 and the base angle against the time since the lift started, one line per run."""
    from jaxdem.experiment import figure

    fig, axes = figure(1, 2, figsize=(9, 3.4), dpi=120)
    for label, rec in records.items():
        h = rec["history"]
        t = [1e3 * v for v in h["time_s"]]
        axes[0].plot(t, h["footprint_radius_mm"], label=f"{label} ({rec['particle_count']:,} grains)")
        axes[1].plot(t, h["base_angle_deg"], label=label)
    axes[1].axhspan(21.3 - 0.9, 21.3 + 0.9, color="k", alpha=0.15, label="experiment 21.3 +- 0.9 deg")
    axes[0].set_ylabel("R99 [mm]"); axes[1].set_ylabel("base angle atan(H / R99) [deg]")
    for ax in axes:
        ax.set_xlabel("time since the lift started [ms]"); ax.legend(fontsize=8)
    fig.tight_layout(); fig.savefig(path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", metavar="LABEL=FOLDER", help="finished slump run folders, each with a label")
    ap.add_argument("--at", type=float, default=None, help="also record the measures nearest this time [s] after the lift")
    ap.add_argument("--out", required=True, help="JSON file to write")
    ap.add_argument("--plot", default=None, help="PNG file to draw")
    a = ap.parse_args(argv)
    pairs = []
    for item in a.runs:
        label, sep, folder = item.partition("=")
        if not sep or not label or not folder:
            raise ValueError(f"run {item!r} must be LABEL=FOLDER, e.g. full=runs/slump/full_best_fit")
        pairs.append((label, folder))
    if a.at is not None and not (math.isfinite(a.at) and a.at >= 0):
        raise ValueError(f"--at = {a.at} [s] must be >= 0")
    records = {label: collect(label, folder, a.at) for label, folder in pairs}
    with open(a.out + ".tmp", "w") as f:
        json.dump({"runs": records}, f, indent=1)
    os.replace(a.out + ".tmp", a.out)
    if a.plot:
        plot(a.plot, records)
    print(f"wrote {a.out}" + (f" and {a.plot}" if a.plot else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
