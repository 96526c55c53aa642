"""One reduced-scale drop case run towards rest (the plug of results/drop_reduced.py: paper-size
grains, 5 mm x 3 mm, 1,367 grains, nc = 5.5, float32), single case per process: on this 2-core
CPU a one-case run steps at about 2-3e5 particle-steps/s with two such processes side by side,
more per case than a batch sharing the largest case's cutoff. Frames (and the checkpoint) every
5 ms; the run stops at rest (mean kinetic energy per grain < rest_ke_per_grain) or at max_time.
Usage: python results/drop_rest.py OUT S:THETA_DEG:H_CM [max_time_s (0.12)] [rest_ke_per_grain_J (1e-12)]
       [NAME=VALUE ...] [resume]
NAME=VALUE: any other scenario or physical parameter of drop.sweep (e.g. capillary_walls=1,
fricr=0.3); prep.NAME=VALUE: physics of the plug preparation only (prep.fricr=0.1 keeps the cached
plug for an impact at fricr=0.3); `resume`: continue OUT from its checkpoint (e.g. with a larger max_time).
The plug first bonds in its ring for the scenario's bond_time (5 ms); the runs recorded before the
fifth session switched the bridges on at the impact: bond_time=0 reproduces them.
"""
import sys

from jaxdem.scenarios import drop

args = [a for a in sys.argv[1:] if "=" not in a and a != "resume"]
extra = {a.split("=")[0]: float(a.split("=")[1]) for a in sys.argv[1:] if "=" in a}
extra = {k: int(v) if k in ("capillary_walls", "capillary_on_contact", "rolling_constant_torque", "seed") else v
         for k, v in extra.items()}
prep = {k[5:]: v for k, v in extra.items() if k.startswith("prep.")}
extra = {k: v for k, v in extra.items() if not k.startswith("prep.")}
if prep:
    extra["prep_physics"] = prep
out = args[0]
case = tuple(float(v) for v in args[1].split(":"))
max_time = float(args[2]) if len(args) > 2 else 0.12
rest = float(args[3]) if len(args) > 3 else 1e-12
rows = drop.sweep(out, cases=[case], **{**drop.REDUCED_PLUG, "output_interval": 5e-3, "pair_capacity_factor": 1.3, **extra},
                  max_time=max_time, rest_ke_per_grain=rest, resume="resume" in sys.argv[1:])
for r in rows:
    print(r, flush=True)
