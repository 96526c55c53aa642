"""Benchmark the steady stepping of a settled river-sand column (about 32,000 grains, 14 mm tube).

Prints one JSON line: particle-steps per second, peak memory, contact and pair counts.
Usage: python benchmarks/bench_column.py [--particles N] [--steps N] [--float64]
For the LIGGGHTS 3.8 reference on the same machine: bash ../shared/peers/liggghts/timed.sh 2000 2
Same grains in both codes (after timed.sh has cached the settled column):
  d=$(mktemp -d) && cp benchmarks/liggghts_dump.in $d && ln -s ~/.cache/jaxdem-liggghts/column.settled.restart $d/ \
    && (cd $d && liggghts -in liggghts_dump.in) && python benchmarks/bench_column.py --liggghts-dump $d/column_settled.dump
"""

import argparse
import json

from jaxdem.bench import bench_main

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--particles", type=int, default=32000)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--float64", action="store_true")
    ap.add_argument("--liggghts-dump", default=None,
                    help="start from the column LIGGGHTS settled (text dump: id radius x y z ...), for a like-for-like comparison")
    a = ap.parse_args()
    if a.float64:
        import jaxdem
        jaxdem.enable_float64()
    print(json.dumps(bench_main(a.particles, a.steps, "float64" if a.float64 else "float32",
                                liggghts_dump=a.liggghts_dump)))
