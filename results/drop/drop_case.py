"""One drop-test case at the reduced plug, run towards rest (the stored tables in results/drop/).

The reduced plug (`jaxdem.scenarios.drop.REDUCED_PLUG`): river sand at the paper's grain sizes
(size_scale 1) in a 5 mm x 3 mm ring (1,367 grains), nc = 5.5 in eq. (15), float32. The plug is
prepared dry (cached), bonds in its ring for the scenario's `bond_time`, and is dropped on the
plate. Frames and the checkpoint every 5 ms; the run stops at rest (mean translational kinetic
energy per grain below --rest-ke) or at --max-time. One case per process.

    python results/drop/drop_case.py OUT S:THETA_DEG:H_CM [--max-time 0.12] [--rest-ke 1e-12]
        [--set NAME=VALUE ...] [--resume]

--set: any scenario or physical parameter of `drop.sweep` (e.g. surface_tension=0.36,
capillary_walls=1, rolling_law=constant); prep.NAME=VALUE sets the physics of the dry plug's preparation only.
Writes OUT/table.json, OUT/table.csv and one folder per case (`jaxdem.scenarios.drop.sweep`).
"""
import argparse

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", help="output folder")
    ap.add_argument("case", help="S:THETA_DEG:H_CM, e.g. 0.1:40:25")
    ap.add_argument("--max-time", type=float, default=0.12, help="simulated time after impact [s]")
    ap.add_argument("--rest-ke", type=float, default=1e-12, help="at rest below this kinetic energy per grain [J]")
    ap.add_argument("--set", action="append", metavar="NAME=VALUE", help="scenario or physical parameter (repeatable)")
    ap.add_argument("--resume", action="store_true", help="continue OUT from its checkpoint")
    a = ap.parse_args(argv)
    case = tuple(float(v) for v in a.case.split(":"))
    if len(case) != 3:
        raise ValueError(f"case {a.case!r} must be S:THETA_DEG:H_CM")
    from jaxdem.experiment import parse_sets
    from jaxdem.scenarios import drop

    sets = parse_sets(a.set)
    extra = {k: v for k, v in sets.items() if not k.startswith("prep.")}
    prep = {k[5:]: v for k, v in sets.items() if k.startswith("prep.")}
    if prep:
        extra["prep_physics"] = prep

    kw = {**drop.REDUCED_PLUG, "output_interval": 5e-3, "pair_capacity_factor": 1.3, **extra}
    for row in drop.sweep(a.out, cases=[case], **kw, max_time=a.max_time, rest_ke_per_grain=a.rest_ke,
                          resume=a.resume):
        print(row, flush=True)


if __name__ == "__main__":
    main()
