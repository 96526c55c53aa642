"""Tabulate the member runs a calibration stored in its evaluation cache (`OUT/evaluations/`).

Every member run of a fit, a grid or a synthetic recovery is one JSON file there
(`jaxdem.calibrate.Ensemble(cache=...)`). This tool groups them by parameter point and reports,
per point, the ensemble mean and its standard error of the fitted outputs (H and the angle the fit
compared: the base angle or the flank fit) and of the hard measures (pile height, flank angle,
base angle atan(H / R99), profile exponent). Runs of other preparations (other laws) or other
observations at the same point are listed apart:

    python calibration/evaluations.py runs/calibration_mid                 # table on stdout
    python calibration/evaluations.py runs/calibration_mid --out points.json   # {group: {point: row}}

A point is listed only with all of its members (`--members`, default: the most common count).

An archive keeps a folder's member runs in one JSON file ({file name: record}; the file name is
the run's cache key), so that the runs behind a stored fit can be kept with it and a later fit
replays them instead of running them again:

    python calibration/evaluations.py runs/calibration_mid --archive calibration/results/mid_member_runs.json
    python calibration/evaluations.py calibration/results/mid_member_runs.json        # table from the archive
    python calibration/evaluations.py runs/calibration_mid --restore calibration/results/mid_member_runs.json

`--restore` writes the archived runs missing from `FOLDER/evaluations/` (never overwriting one),
so the fit's command with `--out FOLDER` continues where the archived fit stopped.

`--plot FILE.png` draws the reachable set: every point's mean H against its base angle and its
flank angle (bars: standard errors), the experiment's target, and the lines of the profiles
H (1 - r/R)^n that hold the tube's fill (n = 1 a cone, n = 2 concave; docs/physics.md §9).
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


def _files(folder: str) -> list[str]:
    d = os.path.join(folder, "evaluations")
    return sorted(glob.glob(os.path.join(d if os.path.isdir(d) else folder, "*.json")))


def read_named(source: str) -> dict[str, dict]:
    """{file name: record} of the member runs of a folder (`source/evaluations/` or `source`
    itself) or of an archive file written by `archive`."""
    if os.path.isfile(source):
        with open(source) as fh:
            d = json.load(fh)
        if not isinstance(d, dict) or not isinstance(d.get("runs"), dict):
            raise ValueError(f"{source} is not an archive of member runs (no 'runs' object)")
        return d["runs"]
    out = {}
    for f in _files(source):
        with open(f) as fh:
            out[os.path.basename(f)] = json.load(fh)
    return out


def read(source: str) -> list[dict]:
    """The member-run records of a folder or an archive (`read_named`), in file-name order."""
    named = read_named(source)
    return [named[k] for k in sorted(named)]


def archive(folder: str, path: str) -> int:
    """Write every member run of `folder` into one JSON file at `path`; returns the count."""
    named = read_named(folder)
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        json.dump({"source": os.path.basename(os.path.normpath(folder)), "runs": named}, fh, indent=0,
                  sort_keys=True)
    os.replace(tmp, path)
    return len(named)


def restore(path: str, folder: str) -> int:
    """Write the archived runs of `path` that are missing into `folder/evaluations/` under their
    own names (the cache keys); returns how many were written."""
    named = read_named(path)
    d = os.path.join(folder, "evaluations")
    os.makedirs(d, exist_ok=True)
    n = 0
    for name, rec in named.items():
        if os.path.basename(name) != name or not name.endswith(".json"):
            raise ValueError(f"{path}: run name {name!r} is not a cache file name")
        target = os.path.join(d, name)
        if not os.path.exists(target):
            with open(target + ".tmp", "w") as fh:
                json.dump(rec, fh, default=float)
            os.replace(target + ".tmp", target)
            n += 1
    return n


#: The experiment's pile (Flores-Johnson et al. 2016, Table 2) and the 14 mm x 8 mm tube's fill [mm^3].
TARGET = {"H_mm": 7.0, "angle_deg": 21.3, "angle_sd_deg": 0.9}
FILL_MM3 = math.pi * 7.0**2 * 8.0


def profile_base_angle(H_mm: float, n: float, volume_mm3: float = FILL_MM3) -> float:
    """Base angle atan(H / R) [deg] of the profile H (1 - r/R)^n that holds `volume_mm3`."""
    R = math.sqrt(volume_mm3 * (n + 1) * (n + 2) / (2 * math.pi * H_mm))
    return math.degrees(math.atan(H_mm / R))


def _group(row: dict) -> str:
    """A label of a point's preparation and fixed values (points of one label share them)."""
    fixed = ", ".join(f"{k} {v:g}" for k, v in sorted(row["fixed"].items())) or "defaults"
    prep = row.get("prepared")
    return fixed + (f" [{prep[:6]}]" if prep else "")


def plot(rows: list[dict], path: str, title: str = "", labels: dict | None = None) -> None:
    """The reachable set of `rows` (`points`) as PNG at `path`; `labels` renames the groups
    ({group label as printed by `_group`, with or without its preparation digest: legend text});
    groups that share a legend text share a colour."""
    labels = labels or {}
    from jaxdem.experiment import figure

    fig, axes = figure(1, 2, figsize=(10, 4), dpi=120, sharey=True)
    hs = [1.0 + 0.05 * k for k in range(161)]
    for ax, key, label in ((axes[0], "base_angle_deg", "base angle atan(H / R99) [deg]"),
                           (axes[1], "angle_of_repose_deg", "flank angle [deg]")):
        # Points are coloured by their legend text, so groups given one label share a colour.
        text = lambda r: labels.get(_group(r), labels.get(_group(r).split(" [")[0], _group(r)))
        groups = sorted({text(r) for r in rows})
        for g_i, g in enumerate(groups):
            pts = [r for r in rows if text(r) == g and r["hard"]["pile_height_mm"]["mean"] is not None
                   and r["hard"][key]["mean"] is not None]
            for j, r in enumerate(pts):
                h, a = r["hard"]["pile_height_mm"], r["hard"][key]
                ax.errorbar(a["mean"], h["mean"], xerr=a["se"] or 0.0, yerr=h["se"] or 0.0, fmt="o", ms=4,
                            color=f"C{g_i % 10}",
                            label=(g if len(groups) > 1 or labels else None) if j == 0 else None)
        ax.errorbar(TARGET["angle_deg"], TARGET["H_mm"], xerr=TARGET["angle_sd_deg"], fmt="*", ms=12, color="C3",
                    label="experiment")
        if key == "base_angle_deg":
            for n, style in ((1.0, "-"), (2.0, "--")):
                ax.plot([profile_base_angle(h, n) for h in hs], hs, style, color="0.5", lw=1,
                        label=f"fill as H (1 - r/R)^{n:g}")
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("pile height H [mm]")
    axes[0].set_xlim(5, 35)
    axes[0].set_ylim(2, 9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folder", help="a calibration output folder (holding evaluations/), or an archive file")
    ap.add_argument("--archive", default=None, metavar="FILE", help="write the folder's member runs into FILE")
    ap.add_argument("--restore", default=None, metavar="FILE",
                    help="write the runs archived in FILE that are missing into FOLDER/evaluations/")
    ap.add_argument("--members", type=int, default=None, help="member runs a point needs (default: most common)")
    ap.add_argument("--out", default=None, help="write the points as JSON here")
    ap.add_argument("--plot", default=None, metavar="FILE.png", help="draw the reachable set (H against both angles)")
    ap.add_argument("--title", default="", help="title of the plot")
    ap.add_argument("--label", action="append", default=[], metavar="GROUP=TEXT",
                    help="legend text of a group of points (GROUP as the table's fixed column, 'defaults' "
                         "when none), e.g. 'frics 1.5=paper-text wall, frics 1.5' (repeatable)")
    a = ap.parse_args(argv)
    if a.restore:
        n = restore(a.restore, a.folder)
        print(f"restored {n} member run(s) into {os.path.join(a.folder, 'evaluations')}")
        return
    if a.archive:
        print(f"archived {archive(a.folder, a.archive)} member run(s) in {a.archive}")
        return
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
    if a.plot:
        labels = {}
        for item in a.label:
            g, sep, text = item.partition("=")
            if not sep:
                raise SystemExit(f"--label expects GROUP=TEXT, got {item!r}")
            labels[g.strip()] = text.strip()
        plot(rows, a.plot, a.title, labels)
        print(f"written {a.plot}")
    if a.out:
        groups = {}
        for r in rows:
            th = ",".join(f"{k}={v:.4g}" for k, v in sorted(r["theta"].items()))
            groups.setdefault(_group(r), {})[th] = r
        with open(a.out, "w") as f:
            json.dump({"source": os.path.basename(os.path.normpath(a.folder)), "groups": groups}, f, indent=1)
        print(f"written {a.out}")


if __name__ == "__main__":
    main()
