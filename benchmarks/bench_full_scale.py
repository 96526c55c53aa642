"""Measured step rates of the full-scale experiments' phases, and the wall time they imply.

    python benchmarks/bench_full_scale.py [--steps 3000] [--precision mixed]

Short runs, each on a state of the paper's size and stiffness (E = 70 GPa, jaxdem's default
time step):
  - settled: the shipped 32,000-grain column at rest (the dense phases: the end of the filling,
    the relaxation, the pile coming to rest);
  - pour: the full-scale column scenario's start, ~37,000 grains falling into the 14 mm tube
    (the slump's filling);
  - impact: the drop plug, the shipped column cut at 1.74 g (the paper's plug: 14 mm x ~8 mm),
    wet (S = 10 %, VOL from eqs. 14-15 with the measured coordination, contact angle 40 deg),
    hitting the steel plate at sqrt(2 g h), h = 25 cm, in the 120 mm plate's domain.
Prints one JSON line per state and one with the extrapolated wall time of a full-scale slump
at the paper's E (0.08 s filling, 0.02 s relaxation, 0.3 s lift and settling: the slump
scenario's full-scale defaults) and of one full-scale drop case (0.08 s plug preparation,
5 ms bonding, 0.3 s after the impact), with the simulated time each needs. Rates measured in
a short window are extrapolated: the impact's rate falls as the plug spreads (rebuilds), the
pour's rises as it settles; the figures are estimates, not runs.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import numpy as np


def _rate(state, config, params, steps):
    from jaxdem.simulate import run

    state, config, _ = run(state, params, config, steps, chunk=steps, progress=False)  # compile + warm
    t0 = time.perf_counter()
    state, config, info = run(state, params, config, steps, chunk=steps, progress=False)
    el = time.perf_counter() - t0
    return state, {"particle_steps_per_s": state.n * steps / el, "seconds": el, "steps": steps,
                   "particles": int(state.n), "time_step_s": float(params.dt), "regrows": info["regrows"],
                   "rebuilds": int(state.pairs.rebuilds), "load_average_1min": os.getloadavg()[0]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--precision", default="mixed", choices=("float32", "mixed", "float64"))
    a = ap.parse_args()
    import jaxdem

    if a.precision != "float32":
        jaxdem.enable_float64()
    import jax.numpy as jnp

    from jaxdem import bench
    from jaxdem.contact.capillary import vol_from_saturation
    from jaxdem.params import make_params
    from jaxdem.scenarios import column
    from jaxdem.simulate import resolve_params
    from jaxdem.state import make_state
    from jaxdem.walls import make_walls

    out = {}
    # settled
    x, r = bench.shipped_column()
    state, config, params = bench.column_state(x, r, dtype=a.precision)
    _, out["settled"] = _rate(state, config, params, a.steps)
    print(json.dumps({"state": "settled column", **out["settled"]}), flush=True)
    # pour
    state, config, params, _ = column.build("full", dtype=a.precision)
    _, out["pour"] = _rate(state, config, params, a.steps)
    print(json.dumps({"state": "pour (full-scale column start)", **out["pour"]}), flush=True)
    # impact
    m = 4.0 / 3.0 * math.pi * r**3 * 2650.0
    order = np.argsort(x[:, 2] + r, kind="stable")
    n_plug = int(np.searchsorted(np.cumsum(m[order]), 1.74e-3))
    keep = np.sort(order[:n_plug])
    xp, rp = x[keep].copy(), r[keep]
    height = float(np.max(xp[:, 2] + rp))
    porosity = 1.0 - float(np.sum(4.0 / 3.0 * math.pi * rp**3)) / (math.pi * bench.TUBE_RADIUS**2 * height)
    vol = vol_from_saturation(0.10, porosity, 3.5, float(np.mean(rp)), math.pi * bench.TUBE_RADIUS**2 * height, n_plug)
    xp[:, 2] += 0.2e-3  # just above the plate
    speed = math.sqrt(2 * 9.81 * 0.25)
    v = np.zeros_like(xp)
    v[:, 2] = -speed
    P = jnp.float32 if a.precision == "float32" else jnp.float64
    params = resolve_params(make_params(dtype=P, VOL=vol, contact_angle=math.radians(40.0)), rp)
    half = 0.06
    walls = make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, 1))], dtype=P)
    state, config = make_state(xp, rp, velocity=v, walls=walls, box_lo=(-half, -half, -1e-3),
                               box_hi=(half, half, height + 5e-3), dtype=a.precision, capillary=True, params=params)
    _, out["impact"] = _rate(state, config, params, a.steps)
    out["impact"].update({"VOL": vol, "plug_grains": n_plug, "impact_speed_m_per_s": speed})
    print(json.dumps({"state": "impact (wet 1.74 g plug, S 10 %, h 25 cm)", **out["impact"]}), flush=True)

    dt = out["settled"]["time_step_s"]
    n_pour = out["pour"]["particles"]
    slump = {"filling_s": 0.08, "relax_s": 0.02, "lift_s": 0.3}
    # Filling: half the time at the pour's rate, half at the settled rate (it ends dense).
    fill_steps = slump["filling_s"] / dt
    t_fill = 0.5 * fill_steps * n_pour / out["pour"]["particle_steps_per_s"] + \
        0.5 * fill_steps * n_pour / out["settled"]["particle_steps_per_s"]
    n_pile = 28200  # grains left after levelling at 8 mm (the slump scenario's full scale)
    t_relax = slump["relax_s"] / dt * n_pile / out["settled"]["particle_steps_per_s"]
    t_lift = slump["lift_s"] / dt * n_pile / out["settled"]["particle_steps_per_s"]
    drop = {"preparation_s": 0.08, "bond_s": 0.005, "after_impact_s": 0.3}
    t_prep = (drop["preparation_s"] + drop["bond_s"]) / dt * n_plug / out["settled"]["particle_steps_per_s"]
    t_impact = drop["after_impact_s"] / dt * n_plug / out["impact"]["particle_steps_per_s"]
    print(json.dumps({"estimate": "full-scale wall time from the measured rates",
                      "slump_paper_E": {"simulated_s": slump, "steps": round((slump["filling_s"] + slump["relax_s"]
                                                                                + slump["lift_s"]) / dt),
                                        "wall_h": (t_fill + t_relax + t_lift) / 3600,
                                        "wall_h_by_phase": {"filling": t_fill / 3600, "relax": t_relax / 3600,
                                                            "lift": t_lift / 3600}},
                      "drop_case": {"simulated_s": drop, "wall_h": (t_prep + t_impact) / 3600,
                                    "wall_h_by_phase": {"preparation": t_prep / 3600, "impact": t_impact / 3600},
                                    "note": "impact rate from its first steps; it falls as the splash spreads"},
                      "precision": a.precision}), flush=True)


if __name__ == "__main__":
    main()
