"""What each throughput lever gives on the settled 32,000-grain column, one configuration at a time.

    python benchmarks/bench_levers.py [--steps 1000] [--only NAME,...]

Each configuration runs in its own process (the pair-kernel switches are environment variables
read at trace time: JAXDEM_PAIR_KERNEL=jax for the pure-JAX reference, JAXDEM_THREADS for the
kernel's threads) on the shipped column (`jaxdem.bench.shipped_column`), `--steps` warm-up and
`--steps` timed steps; "random order" shuffles the grains first (the shipped order is that of
LIGGGHTS' fcc lattice, spatially coherent like a cell ordering). Prints one JSON line per
configuration and then a table: particle-steps/s and the speed-up over the first row.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

CONFIGS = {
    "jax-float32": ("float32", {"JAXDEM_PAIR_KERNEL": "jax"}, False),
    "jax-mixed": ("mixed", {"JAXDEM_PAIR_KERNEL": "jax"}, False),
    "jax-float64": ("float64", {"JAXDEM_PAIR_KERNEL": "jax"}, False),
    "kernel-float64-2threads": ("float64", {"JAXDEM_THREADS": "2"}, False),
    "kernel-mixed-1thread": ("mixed", {"JAXDEM_THREADS": "1"}, False),
    "kernel-mixed-2threads": ("mixed", {"JAXDEM_THREADS": "2"}, False),
    "kernel-mixed-2threads-random-order": ("mixed", {"JAXDEM_THREADS": "2"}, True),
    "kernel-float32-2threads": ("float32", {"JAXDEM_THREADS": "2"}, False),
}

_CHILD = r"""
import json, sys
import numpy as np
import jax
dtype, steps, shuffle = sys.argv[1], int(sys.argv[2]), sys.argv[3] == "1"
if dtype != "float32":
    jax.config.update("jax_enable_x64", True)
from jaxdem import bench
x, r = bench.shipped_column()
if shuffle:
    p = np.random.default_rng(0).permutation(len(r))
    x, r = x[p], r[p]
state, config, params = bench.column_state(x, r, dtype=dtype)
_, res = bench.time_state(state, config, params, steps)
print(json.dumps(res))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--only", default="", help="comma-separated configuration names (default: all)")
    a = ap.parse_args()
    names = [n for n in a.only.split(",") if n] or list(CONFIGS)
    unknown = sorted(set(names) - set(CONFIGS))
    if unknown:
        raise SystemExit(f"unknown configuration(s) {unknown}; known: {list(CONFIGS)}")
    rows = []
    for name in names:
        dtype, env, shuffle = CONFIGS[name]
        sys.stderr.write(f"[bench_levers] {name}\n")
        out = subprocess.run([sys.executable, "-c", _CHILD, dtype, str(a.steps), "1" if shuffle else "0"],
                             env={**os.environ, **env}, capture_output=True, text=True)
        if out.returncode != 0:
            raise SystemExit(f"{name} failed:\n{out.stderr[-3000:]}")
        res = json.loads(out.stdout.strip().splitlines()[-1])
        res["configuration"] = name
        print(json.dumps(res), flush=True)
        rows.append(res)
    base = rows[0]["particle_steps_per_s"]
    print(f"\n{'configuration':38s} {'particle-steps/s':>16s} {'vs first':>9s} {'contacts/grain end':>19s} {'load':>5s}")
    for res in rows:
        print(f"{res['configuration']:38s} {res['particle_steps_per_s']:16.3g} {res['particle_steps_per_s'] / base:9.2f} "
              f"{res['end']['contacts_per_grain']:19.3f} {res['load_average_1min_before']:5.2f}")


if __name__ == "__main__":
    main()
