"""Benchmark jaxdem alone on the settled river-sand column (up to 32,000 grains, 14 mm tube).

Prints one JSON line: particle-steps per second, the state timed (contacts per grain and kinetic
energy at the start and end of the timed run), pair slots, peak memory. The same as `jaxdem bench`.
Usage: python benchmarks/bench_column.py [--particles N] [--steps N] [--precision mixed]
For LIGGGHTS on the same grains, back to back: python benchmarks/bench_vs_liggghts.py
"""

import argparse
import json

from jaxdem.bench import bench_main

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--particles", type=int, default=32000)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--settle-steps", type=int, default=2000)
    ap.add_argument("--precision", default="mixed", choices=("float32", "mixed", "float64"))
    ap.add_argument("--liggghts-dump", default=None, help="start from a LIGGGHTS text dump of the column instead")
    a = ap.parse_args()
    if a.precision != "float32":
        import jaxdem
        jaxdem.enable_float64()
    print(json.dumps(bench_main(a.particles, a.steps, a.precision, settle_steps=a.settle_steps,
                                liggghts_dump=a.liggghts_dump)))
