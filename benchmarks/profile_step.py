"""Where the time of a step goes: XLA's profiler on the shipped settled column.

    python benchmarks/profile_step.py [--steps 50] [--precision mixed] > results/performance/profile.json

Runs `--steps` steps of the 32,000-grain column in one jitted loop under `jax.profiler`, reads
the trace and prints one JSON object: the wall time per step, the two FFI calls (the pair
kernel, the larger, and the wall kernel) per step, and the rest of XLA's operations per step
(the leapfrog update, status bits, the neighbour check, copies), with the ten largest of those.
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import tempfile
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--precision", default="mixed", choices=("float32", "mixed", "float64"))
    a = ap.parse_args()
    import jax

    if a.precision != "float32":
        jax.config.update("jax_enable_x64", True)
    from jaxdem import bench
    from jaxdem.simulate import step

    x, r = bench.shipped_column()
    state, config, params = bench.column_state(x, r, dtype=a.precision)
    n = a.steps
    loop = jax.jit(lambda s: jax.lax.fori_loop(0, n, lambda _, s: step(s, params, config), s))
    state = loop(state)
    jax.block_until_ready(state.position)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        with jax.profiler.trace(d, create_perfetto_trace=True):
            state = loop(state)
            jax.block_until_ready(state.position)
        wall = time.perf_counter() - t0
        path = glob.glob(os.path.join(d, "**", "perfetto_trace.json.gz"), recursive=True)[0]
        with gzip.open(path) as f:
            trace = json.load(f)
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    total = collections.Counter()
    for e in events:
        if e.get("ph") == "X":
            total[e["name"]] += e.get("dur", 0) / 1e3 / n  # ms per step
    ffi = sorted((v for k, v in total.items() if k.startswith("ffi_call")), reverse=True)
    skip = ("ThunkExecutor", "$", "PjitFunction", "while", "end:")
    ops = {k: v for k, v in total.items() if not k.startswith(skip) and not k.startswith("ffi_call")}
    print(json.dumps({
        "precision": a.precision, "particles": int(state.n), "steps": n,
        "wall_ms_per_step_under_profiler": wall / n * 1e3,
        "pair_kernel_ms_per_step": ffi[0] if ffi else None,
        "wall_kernel_ms_per_step": ffi[1] if len(ffi) > 1 else None,
        "other_xla_ms_per_step": sum(ops.values()),
        "copies_ms_per_step": sum(v for k, v in ops.items() if k.startswith("copy")),
        "largest_other": dict(sorted(ops.items(), key=lambda kv: -kv[1])[:10]),
        "pair_slots": config.neighbors.pair_capacity, "pair_list_entries": int(state.pairs.count),
        "touching_pairs": round(bench.rest_measures(state, params)["contacts_per_grain"] * state.n / 2),
        "load_average_1min": os.getloadavg()[0],
    }))


if __name__ == "__main__":
    main()
