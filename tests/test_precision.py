"""float32 (default) and float64 agree on a short run."""

import jax
import numpy as np
import pytest

from jaxdem import simulate
from jaxdem.scenarios import column


def _run(dtype):
    state, config, p, _ = column.build("small", n_particles=120, dtype=dtype, drop_velocity=0.5)
    s, _, _ = simulate.run(state, p, config, 4000, chunk=2000, progress=False)
    return np.asarray(s.position, float), np.asarray(s.velocity, float)


@pytest.mark.slow  # default-suite budget (CI 905 s of 900 at the fourth session)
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
