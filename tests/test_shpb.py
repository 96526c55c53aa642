"""SHPB scenario at a tiny size: contract outputs, the incident wave, forward-mode derivatives."""

import dataclasses
import json
import os
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.scenarios import shpb

# The prepared specimen is cached in the session's private cache (conftest): this module's tests
# and the SHPB notebook (the same tiny specimen) prepare it once.


TINY = dict(specimen_diameter=8e-3, specimen_length=4e-3, size_scale=3.0, incident_bar_length=0.3,
            transmitted_bar_length=0.2, bar_elements=6300, incident_gauge_distance=0.15,
            transmitted_gauge_distance=0.05, pulse_rise=10e-6, pulse_plateau=20e-6, pulse_fall=10e-6,
            tube_circ=24, tube_axial=6, prep_relax_time=0.05e-3, frame_interval=10e-6, prep_speed=8.0)


def test_tiny_shpb_runs_and_writes_contract(tmp_path):
    s = shpb.run_shpb(str(tmp_path), progress=False, **TINY)
    for name in ("summary.json", "trajectory.h5", "signals.csv", "stress_strain.png", "gauges.png",
                 "deformed_specimen.png"):
        assert os.path.getsize(tmp_path / name) > 100, name
    saved = json.load(open(tmp_path / "summary.json"))
    assert saved["peak_stress_MPa"] == pytest.approx(s["peak_stress_MPa"])
    assert s["particle_count"] > 20 and s["lost_particles"] == 0
    sig = np.loadtxt(tmp_path / "signals.csv", delimiter=",", skiprows=1)
    # The incident wave at the gauge: sigma / E = 100 MPa / 210 GPa (mesh dispersion: a few %).
    assert np.max(sig[:, 1]) == pytest.approx(100e6 / 210e9, rel=0.1)
    # The specimen was loaded: both bar faces carried compression, the transmitted bar strained.
    assert np.max(sig[:, 3]) > 0 and np.max(sig[:, 4]) > 0 and np.max(sig[:, 2]) > 0
    assert s["peak_stress_direct_MPa"] > 0


@pytest.mark.slow
def test_shpb_forward_derivatives_match_central_differences():
    """The peak bar-face force of a (tiny) SHPB run: forward mode = central FD, for fricr and steel E.

    Slow (minutes: a float64 specimen preparation and three coupled runs per parameter); the fast
    suite checks coupled forward derivatives on a grain and an FEM plate (tests/test_coupling.py).
    """
    with jax.enable_x64(True):
        su = shpb.setup(dtype="float64", progress=False, **TINY)
        n1 = int(su.t_dem / float(su.p_fem.dt))
        n2 = int(30e-6 / float(su.dt))

        def response(fricr, E_steel):
            p = su.params.replace(fricr=fricr)
            mat = su.coupling.material
            mat = dataclasses.replace(mat, youngs_modulus=mat.youngs_modulus.at[0].set(E_steel))
            su2 = types.SimpleNamespace(**{**vars(su), "coupling": dataclasses.replace(su.coupling, material=mat)})
            cs, _ = shpb.record(su2, su.cs, su.p_fem.replace(fricr=fricr), n1, dem_active=False)
            cs, rec = shpb.record(su2, cs, p, n2)
            return jnp.max(rec[:, 3])  # peak force on the incident bar face [N]

        f0 = float(su.params.fricr)
        E0 = 210e9
        val, d_fr = jax.jvp(lambda a: response(a, E0), (jnp.float64(f0),), (jnp.float64(1.0),))
        _, d_E = jax.jvp(lambda e: response(f0, e), (jnp.float64(E0),), (jnp.float64(1.0),))
        # fricr: central differences need h small enough that no rolling contact switches between
        # stick and roll inside +-h (at h = 1e-4 one does: FD 29.8 vs 30.9; at 1e-5 and 1e-6 both 30.907).
        h = 1e-6
        fd_fr = (response(f0 + h, E0) - response(f0 - h, E0)) / (2 * h)
        # Likewise for E: relative steps 1e-5 to 1e-7 give 3.55994e-10 N/Pa (= jvp), 1e-4 gives 3.4956e-10.
        hE = 1e-6 * E0
        fd_E = (response(f0, E0 + hE) - response(f0, E0 - hE)) / (2 * hE)
        assert float(val) > 0
        assert float(d_E) == pytest.approx(float(fd_E), rel=2e-3)
        assert float(d_fr) == pytest.approx(float(fd_fr), rel=2e-3, abs=1e-6 * float(val))
