"""Make the small settled column of the precision tests (tests/data/small_column.npz).

    python benchmarks/make_small_column.py [--out tests/data/small_column.npz]

About 1,000 river-sand grains of the paper's sizes (Table 4) and stiffness (E = 70 GPa, NORMK
0.01) poured into a 3.5 mm tube on a plate settle in float64 until the mean translational
kinetic energy per grain is below 1e-16 J (the column scenario's rule, `rest_ke_per_grain`).
Saves positions [m], radii [m] and the tube radius [m]; the tests start from it at rest
(velocities zero) and check that the precision modes keep it there.
"""

import argparse
import os

import numpy as np

import jaxdem

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "tests", "data", "small_column.npz"))
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    jaxdem.enable_float64()
    from jaxdem.scenarios import column
    from jaxdem.simulate import run, translational_kinetic_energy

    state, config, params, sv = column.build("full", seed=a.seed, dtype="float64", tube_diameter=3.5e-3,
                                             fill_height=2.5e-3, drop_velocity=0.1)
    n = state.n
    done = lambda s: float(translational_kinetic_energy(s, params)) < 1e-16 * n and float(s.time) > 0.01
    state, config, info = run(state, params, config, int(0.1 / float(params.dt)), chunk=5000, stop_when=done,
                              label="small column")
    keep = np.asarray(state.active)
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    np.savez_compressed(a.out, position=np.asarray(state.position)[keep], radius=np.asarray(state.radius)[keep],
                        tube_radius=0.5 * sv["tube_diameter"])
    print(f"{int(keep.sum())} grains at rest after {float(state.time) * 1e3:.1f} ms "
          f"(KE_trans {float(translational_kinetic_energy(state, params)):.3g} J) -> {a.out}")
