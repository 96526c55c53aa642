"""Precision modes: float32 and float64 agree on a dynamic run; the mixed mode holds a resting
column at rest, as float64 does, where float32 cannot.

tests/data/small_column.npz (made by benchmarks/make_small_column.py): 630 river-sand grains
of the paper's sizes and stiffness settled in a 3.5 mm tube, resting overlaps ~1e-11 m, below
float32's resolution of a coordinate of a few mm (2.4e-10 m at 2 mm).
"""

import os

import jax
import numpy as np
import pytest

import jaxdem
from jaxdem import simulate
from jaxdem.scenarios import column

DATA = os.path.join(os.path.dirname(__file__), "data", "small_column.npz")


@pytest.fixture(autouse=True, scope="module")
def _x64():
    jaxdem.enable_float64()


def _rest_history(dtype, chunks, chunk=5000):
    from jaxdem import bench
    from jaxdem.simulate import run

    z = np.load(DATA)
    state, config, params = bench.column_state(z["position"], z["radius"], dtype=dtype,
                                               tube_radius=float(z["tube_radius"]))
    out = [bench.rest_measures(state, params)]
    for _ in range(chunks):
        state, config, _ = run(state, params, config, chunk, chunk=chunk, progress=False)
        out.append(bench.rest_measures(state, params))
        assert int(state.status) == 0
    return out


def test_mixed_holds_the_column_at_rest_like_float64():
    mixed = _rest_history("mixed", 4)  # 20,000 steps
    f64 = _rest_history("float64", 4)
    start = mixed[0]["contacts_per_grain"]
    assert start > 3.4
    for m, d in zip(mixed, f64):
        assert abs(m["contacts_per_grain"] - start) < 0.02 * start
        assert abs(m["contacts_per_grain"] - d["contacts_per_grain"]) < 0.01
        assert m["kinetic_energy_over_Nmgd"] < 1e-6 and d["kinetic_energy_over_Nmgd"] < 1e-6
    # same motion to well within the rest threshold: the creep of the two modes is one curve
    assert abs(mixed[-1]["kinetic_energy_J"] - f64[-1]["kinetic_energy_J"]) < 0.2 * f64[-1]["kinetic_energy_J"]


def test_float32_positions_lose_the_resting_contacts():
    f32 = _rest_history("float32", 1)
    # rounding the positions to float32 alone opens contacts; stepping loses more and the
    # column moves (the reason for the mixed mode)
    assert f32[0]["contacts_per_grain"] < 3.2
    assert f32[-1]["contacts_per_grain"] < 2.5
    assert f32[-1]["kinetic_energy_over_Nmgd"] > 1e-5



def _run(dtype):
    state, config, p, _ = column.build("small", n_particles=120, dtype=dtype, drop_velocity=0.5)
    s, _, _ = simulate.run(state, p, config, 4000, chunk=2000, progress=False)
    return np.asarray(s.position, float), np.asarray(s.velocity, float)


@pytest.mark.slow  # keeps the default suite within its time budget
def test_float32_and_float64_agree_on_short_run():
    # 120 grains poured at 0.5 m/s onto the plate (collisions from the first steps).
    x32, v32 = _run("float32")
    with jax.enable_x64(True):
        x64, v64 = _run("float64")
    # Free flight in float32 drifts by ~1e-7 m over 4000 steps (x += v dt rounds to ulp(x)),
    # which shifts contact onsets by a step or two; individual grains then differ by a few um
    # and a few % in velocity, while the bulk state agrees closely.
    assert np.abs(x32 - x64).max() < 2e-5  # < 8 % of the smallest radius (0.26 mm)
    assert abs(x32[:, 2].mean() - x64[:, 2].mean()) < 1e-6
    ke32, ke64 = np.sum(v32**2), np.sum(v64**2)
    assert abs(ke32 - ke64) / ke64 < 0.01
