"""Where a wet impact step of the drop test spends its time (reduced plug by default).

The cached dry plug of the drop scenario (``~/.cache/jaxdem/drop-plug-*.npz``, written by
``jaxdem run drop`` / ``results/drop_reduced.py``; pass its path) is given capillary bridges (VOL,
40 deg, 0.072 N/m), an impact velocity of -2.2 m/s and the 120 x 120 mm plate, stepped 3000 steps
into the impact, then timed: the full step (neighbour check + forces + integration, ``advance``),
``compute_forces`` alone, and one forced neighbour rebuild (jax-md cell list + jaxdem's pair
compaction + history remap) with the plate's box and with smaller boxes (the cell grid spans the
box, so its cost grows with the plate's area, not with the grain count).
Prints one JSON line (times in ms, particle-steps/s, rebuilds counted in the timed steps, peak RSS).
Usage: python benchmarks/bench_drop_step.py PLUG.npz [--steps 500] [--vol 0.2035]
Measured on the project's 2-core CPU (eighth session, 1,367 grains, 10,562 pair slots, two runs):
step 1.51-1.57 ms (8.7-9.1e5 particle-steps/s), forces 1.12-1.33 ms, one rebuild 30-43 ms with the
120 mm plate's box, 10.5-15.7 ms at 40 mm, 8.9-12.2 ms at 12 mm; 5 rebuilds per 500 steps: about
a fifth of the step time, most of it from the cell grid over the plate.
"""

import argparse
import json
import resource
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.forces import compute_forces
from jaxdem.params import make_params
from jaxdem.simulate import advance, rebuild_state, resolve_params
from jaxdem.state import make_state
from jaxdem.walls import make_walls


def _timeit(f, *a, reps=20):
    out = f(*a)
    jax.block_until_ready(out)
    t = time.perf_counter()
    for _ in range(reps):
        out = f(*a)
    jax.block_until_ready(out)
    return (time.perf_counter() - t) / reps


def main(plug: str, steps: int, vol: float) -> dict:
    z = np.load(plug)
    x, r = z["position"], z["radius"]
    params = resolve_params(make_params(VOL=vol, dtype=jnp.float32), r)
    walls = make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, 1))])
    top = float(x[:, 2].max()) + 4 * float(r.max())

    def state_in(half):
        return make_state(x, r, velocity=np.tile([0.0, 0.0, -2.2], (len(r), 1)), walls=walls,
                          box_lo=(-half, -half, -2 * float(r.max())), box_hi=(half, half, top),
                          capillary=True, params=params, dtype="float32")

    st, cfg = state_in(0.06)
    st = advance(st, params, cfg, 3000)
    r0 = int(st.pairs.rebuilds)
    t_step = _timeit(lambda s: advance(s, params, cfg, steps).position, st, reps=3) / steps
    n_rebuilds = int(advance(st, params, cfg, steps).pairs.rebuilds) - r0
    forces = jax.jit(lambda s: compute_forces(s, params, cfg, params.dt).force)
    res = {"particles": int(st.n), "pair_capacity": cfg.neighbors.pair_capacity, "pairs": int(st.pairs.count),
           "time_step_s": float(params.dt), "step_ms": t_step * 1e3, "particle_steps_per_s": st.n / t_step,
           "forces_ms": _timeit(forces, st) * 1e3, "rebuilds_per_timed_steps": [n_rebuilds, steps]}
    for half in (0.06, 0.02, 0.006):
        s2, c2 = state_in(half)
        s2 = s2.replace(position=st.position, velocity=st.velocity)
        reb = jax.jit(lambda s, c=c2: rebuild_state(s, c).pairs.i)
        res[f"rebuild_ms_box_{2 * half * 1e3:.0f}mm"] = _timeit(reb, s2) * 1e3
    res["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    res["device"] = f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}"
    return res


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("plug")
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--vol", type=float, default=0.2035)
    a = ap.parse_args()
    print(json.dumps(main(a.plug, a.steps, a.vol)))
