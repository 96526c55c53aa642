"""Drop test at a reduced scale: paper-size grains in a 5 mm x 3 mm plug, paper Table 5's cases.

Paper Table 5 varies S at theta = 40 deg and theta at S = 10 %, at h = 25 and 75 cm (18 cases).
Here they run as batched computations (`drop.sweep(cases=...)`): river sand at its real sizes
(size_scale 1; coarser grains weaken cohesion against inertia as 1/size_scale^2), a plug of
5 mm x 3 mm (1,367 grains) instead of 14 mm x 8 mm (28,579), nc = 5.5 as in the paper's eq. 15
example, 20 ms after impact, float32. Two batches of the same plug (seed 0), so that each fits a
session on 2 CPU cores:
  main: S 0.05, 0.1, 0.3 at 40 deg and theta 10, 80 deg at S 0.1, both heights (10 cases)
  rest: S 0.025, 0.2 at 40 deg and theta 50, 60 deg at S 0.1, both heights (8 cases)
  h25: the h = 25 cm cases of main (5 cases; what the slow trend test runs)
Usage: python results/drop_reduced.py OUT [main|rest|all|h25] [max_time_s] [pair_capacity_factor]
"""
import sys

from jaxdem.scenarios import drop

out = sys.argv[1]
which = sys.argv[2] if len(sys.argv) > 2 else "main"
max_time = float(sys.argv[3]) if len(sys.argv) > 3 else 0.02
factor = float(sys.argv[4]) if len(sys.argv) > 4 else 2.0
main = [(s, 40.0, h) for h in (25.0, 75.0) for s in (0.05, 0.1, 0.3)]
main += [(0.1, a, h) for h in (25.0, 75.0) for a in (10.0, 80.0)]
rest = [(s, 40.0, h) for h in (25.0, 75.0) for s in (0.025, 0.2)]
rest += [(0.1, a, h) for h in (25.0, 75.0) for a in (50.0, 60.0)]
cases = {"main": main, "rest": rest, "all": drop.table5_cases(), "h25": [c for c in main if c[2] == 25.0]}[which]
rows = drop.sweep(out, cases=cases, **drop.REDUCED_PLUG, max_time=max_time, output_interval=1e-3,
                  pair_capacity_factor=factor)
for r in rows:
    print(r)
