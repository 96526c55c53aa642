"""The `jaxdem` command line: run scenarios, sweeps, calibration and benchmarks (README, "Command line")."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

from . import scenarios as _scenarios
from .experiment import parse_sets
from .params import PARAM_UNITS, _DEFAULTS


def _param_help() -> str:
    lines = ["physical parameters (--set NAME=VALUE, SI units; defaults: Flores-Johnson et al. 2016 Tables 1, 3):"]
    for k, (unit, desc) in PARAM_UNITS.items():
        lines.append(f"  {k:<16} [{unit}] {desc} (default {_DEFAULTS[k]})")
    lines.append("  contact_angle_deg [deg] contact angle in degrees (sets contact_angle)")
    for name in _scenarios.available():
        mod = _scenarios.load(name)
        lines.append(f"scenario '{name}' parameters (--set NAME=VALUE; small / full defaults):")
        for k, p in mod.FIELDS.items():
            lines.append(f"  {k:<18} [{p.unit}] {p.help} (small {p.small}, full {p.full})")
    return "\n".join(lines)


def default_precision(scenario: str) -> str:
    """Precision of `jaxdem run SCENARIO`: the scenario module's `PRECISION`."""
    return _scenarios.load(scenario).PRECISION


def _precision(parser, default: str) -> None:
    parser.add_argument("--precision", choices=["float32", "mixed", "float64"], default=None,
                        help=f"float32, mixed (float64 positions, float32 contact laws) or float64 (default: {default})")
    parser.add_argument("--float64", action="store_true", help="same as --precision float64")


def _resolve_precision(args) -> str:
    chosen = getattr(args, "precision", None)
    if getattr(args, "float64", False):
        if chosen not in (None, "float64"):
            raise ValueError(f"--float64 contradicts --precision {chosen}")
        chosen = "float64"
    if chosen:
        return chosen
    if args.command == "run":
        return default_precision(args.scenario)
    return {"bench": "mixed"}.get(args.command, "float32")


def build_parser() -> argparse.ArgumentParser:
    """The `jaxdem` command's argument parser (every subcommand and option)."""
    epilog = _param_help()
    ap = argparse.ArgumentParser(prog="jaxdem", description="Differentiable DEM for dry and wet sand (JAX).",
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=epilog)
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run one scenario and write the output contract",
                       formatter_class=argparse.RawDescriptionHelpFormatter, epilog=epilog)
    r.add_argument("scenario", choices=_scenarios.available(), help="which experiment")
    r.add_argument("--scale", choices=["small", "full"], default="small",
                   help="small: minutes on 2 CPU cores; full: the paper's size")
    r.add_argument("--set", action="append", metavar="NAME=VALUE", help="override a parameter (repeatable)")
    r.add_argument("--seed", type=int, default=0, help="random seed of the specimen")
    r.add_argument("--out", required=True, help="output folder")
    _precision(r, "column and slump: mixed; drop and shpb: float32")
    r.add_argument("--quiet", action="store_true", help="no progress output")
    r.add_argument("--resume", action="store_true", help="column, drop and slump: continue the run in --out from "
                   "its checkpoint (same --set values; a larger max_time extends it; the slump also "
                   "resumes a filling that was interrupted before the lift)")
    r.add_argument("--overwrite", action="store_true", help="replace an earlier run in --out (without it, or "
                   "--resume, a folder holding one is refused)")
    sw = sub.add_parser("sweep", help="batched sweep of a scenario (one compilation for all cases)",
                        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=epilog)
    sw.add_argument("scenario", choices=["drop"])
    sw.add_argument("--saturation", default="0.1", help="comma-separated water saturations S [-], each in (0, 1)")
    sw.add_argument("--contact-angle-deg", default="40", help="comma-separated contact angles [deg], each in [0, 90)")
    sw.add_argument("--height-cm", default="25", help="comma-separated drop heights [cm]")
    sw.add_argument("--cases", default=None, metavar="S:THETA:H,...",
                    help="explicit cases instead of the product, e.g. 0.1:40:25,0.3:40:75 (S [-], theta [deg], h [cm])")
    sw.add_argument("--table5", action="store_true",
                    help="paper Table 5's cases: S 0.025-0.3 at 40 deg and theta 10-80 deg at S = 0.1, h 25 and 75 cm (18)")
    sw.add_argument("--scale", choices=["small", "full"], default="small")
    sw.add_argument("--set", action="append", metavar="NAME=VALUE", help="override a parameter (repeatable)")
    sw.add_argument("--seed", type=int, default=0)
    sw.add_argument("--out", required=True, help="output folder (table.csv, table.json, one folder per case)")
    _precision(sw, "float32")
    sw.add_argument("--quiet", action="store_true")
    sw.add_argument("--overwrite", action="store_true", help="replace an earlier sweep in --out")
    sw.add_argument("--resume", action="store_true", help="continue the sweep in --out from its checkpoint "
                    "(same cases and --set values; a larger max_time extends it)")
    cal = sub.add_parser("calibrate", help="fit fricr and fricd to the slump test with optax (writes DIR/summary.json)",
                         formatter_class=argparse.RawDescriptionHelpFormatter, epilog=epilog)
    cal.add_argument("scenario", choices=["slump"])
    cal.add_argument("--scale", choices=["mid", "reduced", "full", "small"], default="mid",
                     help="mid: the paper's tube with grains x 2 and E 70 MPa (calibration/README.md; at high friction "
                          "its piles do not predict the paper's grains, 'Where the columns are filled'); reduced: "
                          "tube and fill halved as well; full: the paper's grain sizes with E 70 MPa (about 28,000 "
                          "grains per column; a member run takes tens of minutes on a CPU core); small: the slump "
                          "scenario's small scale")
    cal.add_argument("--init", default="fricr=0.1,fricd=0.3", help="starting point, e.g. fricr=0.3,fricd=0.1")
    cal.add_argument("--seeds", default="0,1,2,3", help="comma-separated specimen seeds of the ensemble")
    cal.add_argument("--max-iter", type=int, default=6, help="optimiser iterations (default %(default)s)")
    cal.add_argument("--direction", choices=["gauss_newton", "gradient"], default="gauss_newton",
                     help="Levenberg-Marquardt steps (default; fitted = last iterate) or adam on the gradient "
                          "(fitted = mean of the last half of the iterates)")
    cal.add_argument("--angle", choices=["base", "flank"], default="base",
                     help="angle compared with the experiment's 21.3 deg: atan(H / R99) (default; docs/physics.md "
                          "§9 says why) or the flank fit of the radial profile")
    cal.add_argument("--prepare", choices=["iterate", "start", "defaults"], default="iterate",
                     help="where the columns are filled and settled: at every iterate (default; the loss is read on "
                          "columns packed by grains of the trial coefficients), once at the start, or once at the "
                          "scenario's default coefficients")
    cal.add_argument("--settle-ms", type=float, default=None,
                     help="simulated time after the tube has cleared the pile [ms] at which the piles are measured "
                          "(default 200: at rest)")
    cal.add_argument("--set", action="append", metavar="NAME=VALUE", help="override a parameter (repeatable)")
    cal.add_argument("--out", required=True, help="output folder")
    cal.add_argument("--quiet", action="store_true")
    ca = sub.add_parser("cache", help="list or clear the prepared specimens in $JAXDEM_CACHE (~/.cache/jaxdem)")
    ca.add_argument("--clear", action="store_true", help="delete every prepared specimen (they are re-made on demand)")
    b = sub.add_parser("bench", help="time steady stepping of a settled column; prints one JSON line")
    b.add_argument("--particles", type=int, default=32000, help="number of grains (river sand, 14 mm tube)")
    b.add_argument("--steps", type=int, default=2000, help="timed steps")
    _precision(b, "mixed")
    b.add_argument("--settle-steps", type=int, default=2000, help="steps with jaxdem's laws before the timed ones")
    b.add_argument("--liggghts-dump", default=None, help="start from a column LIGGGHTS settled (text dump "
                   "id radius x y z ...; benchmarks/bench_vs_liggghts.py makes one) instead of the shipped one")
    return ap


def _merge_settle(settle: dict, sets: dict) -> dict:
    """`--settle-ms` and the `--set` values together; naming the measuring time twice is refused."""
    if settle and "settle_s" in sets:
        raise ValueError("the measuring time is given twice: use --settle-ms or --set settle_s, not both")
    return {**sets, **settle}


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        dtype = _resolve_precision(args)
        if dtype != "float32":
            from . import enable_float64
            enable_float64()
        if args.command == "run":
            fn = vars(_scenarios.load(args.scenario))[f"run_{args.scenario}"]
            extra = {}
            if args.resume:
                if args.scenario == "shpb":
                    raise ValueError("--resume is available for the column, drop and slump tests, not 'shpb'")
                extra["resume"] = True
            if args.overwrite:
                extra["overwrite"] = True
            summary = fn(args.out, scale=args.scale, seed=args.seed, dtype=dtype, progress=not args.quiet,
                         **extra, **parse_sets(args.set))
            # Scalars only: a profile or a window (lists, dicts) is in summary.json, not on the terminal.
            keys = [k for k in summary if (k.endswith(("_mm", "_deg", "_MPa", "_s", "_per_s", "_J"))
                                           or k in ("particle_count", "packing_fraction", "coordination_number",
                                                    "profile_exponent", "at_rest", "lost_particles"))
                    and (summary[k] is None or isinstance(summary[k], (int, float, bool)))]
            print(json.dumps({k: summary[k] for k in keys}, indent=1))
            _warn(summary)
            print(f"outputs in {args.out}: summary.json, trajectory.h5 (+ .xdmf), PNG figures")
        elif args.command == "sweep":
            from .scenarios import drop

            floats = lambda t, name: [float(v) for v in t.split(",") if v.strip()] or (_ for _ in ()).throw(
                ValueError(f"--{name} needs at least one value"))
            cases = None
            if args.table5:
                cases = drop.table5_cases()
            elif args.cases:
                cases = []
                for item in args.cases.split(","):
                    parts = item.split(":")
                    if len(parts) != 3:
                        raise ValueError(f"--cases item {item!r} must be S:THETA_DEG:HEIGHT_CM, e.g. 0.1:40:25")
                    cases.append(tuple(float(v) for v in parts))
            rows = drop.sweep(args.out, floats(args.saturation, "saturation"), floats(args.contact_angle_deg, "contact-angle-deg"),
                              floats(args.height_cm, "height-cm"), scale=args.scale, seed=args.seed, dtype=dtype,
                              progress=not args.quiet, cases=cases, resume=args.resume, overwrite=args.overwrite,
                              **parse_sets(args.set))
            for r in rows:
                print(json.dumps(r))
            print(f"table in {args.out}/table.csv and table.json")
        elif args.command == "calibrate":
            from . import enable_float64
            from .scenarios import slump_calibration

            enable_float64()  # resting piles need float64 (README, Precision)
            init = {}
            for item in args.init.split(","):
                if not item.strip():
                    continue
                k, _, v = item.partition("=")
                if k.strip() not in ("fricr", "fricd") or not v:
                    raise ValueError(f"--init expects fricr=VALUE,fricd=VALUE, got {item!r}")
                try:
                    init[k.strip()] = float(v)
                except ValueError:
                    raise ValueError(f"--init field '{k.strip()}' [-] must be a number, got {v!r}") from None
            settle = {}
            if args.settle_ms is not None:
                if not (math.isfinite(args.settle_ms) and args.settle_ms >= 0):
                    raise ValueError(f"--settle-ms = {args.settle_ms} [ms] must be >= 0")
                settle = {"settle_s": args.settle_ms * 1e-3}
            seeds = tuple(int(v) for v in args.seeds.split(",") if v.strip())
            if not seeds:
                raise ValueError("--seeds needs at least one seed")
            summary = slump_calibration.calibrate_slump(args.out, init={"fricr": 0.1, "fricd": 0.3, **init}, seeds=seeds,
                                            max_iter=args.max_iter, scale=args.scale, progress=not args.quiet,
                                            angle=args.angle, direction=args.direction, prepare=args.prepare,
                                            **_merge_settle(settle, parse_sets(args.set)))
            print(json.dumps({k: summary.get(k) for k in ("target", "initial", "fitted", "achieved", "gradient_method",
                                                          "simulations")}, indent=1, default=str))
            print(f"summary in {args.out}/summary.json")
        elif args.command == "cache":
            from .experiment import cache_entries

            entries = cache_entries()
            for path, size in entries:
                print(f"{size / 2**20:9.2f} MiB  {path}")
            print(f"{len(entries)} prepared specimen(s), {sum(s_ for _, s_ in entries) / 2**20:.2f} MiB")
            if args.clear:
                for path, _ in entries:
                    os.remove(path)
                print(f"cleared {len(entries)} file(s)")
        elif args.command == "bench":
            from .bench import bench_main

            print(json.dumps(bench_main(args.particles, args.steps, dtype, settle_steps=args.settle_steps,
                                        liggghts_dump=args.liggghts_dump, progress=not getattr(args, "quiet", False))))
    except (ValueError, OSError) as e:
        print(f"jaxdem: error: {e}", file=sys.stderr)
        return 2
    return 0


def _warn(summary: dict) -> None:
    """A warning on stderr for lost grains or status bits in a summary."""
    lost = summary.get("lost_particles") or 0
    status = summary.get("status") or []
    if lost:
        print(f"jaxdem: warning: {lost} of {summary.get('particle_count')} grains left the domain (lost_particles)",
              file=sys.stderr)
    if status:
        print(f"jaxdem: warning: status {status}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
