"""One reduced-scale drop case run towards rest (the plug of results/drop_reduced.py: paper-size
grains, 5 mm x 3 mm, 1,367 grains, nc = 5.5, float32), single case per process: on this 2-core
CPU a one-case run steps at about 6-7e5 particle-steps/s, twice the per-case rate of a batch that
shares the largest case's cutoff. Frames every 5 ms; the run stops at rest (mean kinetic energy
per grain < 1e-12 J) or at max_time.
Usage: python results/drop_rest.py OUT S:THETA_DEG:H_CM [max_time_s]
"""
import sys

from jaxdem.scenarios import drop

out = sys.argv[1]
case = tuple(float(v) for v in sys.argv[2].split(":"))
max_time = float(sys.argv[3]) if len(sys.argv) > 3 else 0.12
rows = drop.sweep(out, cases=[case], size_scale=1.0, specimen_diameter=5e-3, specimen_height=3e-3,
                  coordination=5.5, max_time=max_time, output_interval=5e-3, pair_capacity_factor=1.3)
for r in rows:
    print(r, flush=True)
