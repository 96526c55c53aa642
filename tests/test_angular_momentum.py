"""Angular momentum of an oblique frictional collision between two spinning grains is conserved
exactly: the friction force acts at one contact point for both grains (lever arms r - delta/2,
summing to the centre distance), so its torques cancel the moment of the force pair."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem
from jaxdem import simulate
from jaxdem.params import make_params
from jaxdem.state import make_state


def _angular_momentum(state, p):
    x, v, w = (np.asarray(a, float) for a in (state.position, state.velocity, state.angular_velocity))
    r = np.asarray(state.radius, float)
    m = 4.0 / 3.0 * math.pi * r**3 * float(p.density)
    return np.sum(np.cross(x, m[:, None] * v), axis=0) + np.sum(0.4 * (m * r**2)[:, None] * w, axis=0)


@pytest.mark.parametrize("dtype", ["float64", "mixed"])
def test_oblique_frictional_collision_conserves_angular_momentum(dtype):
    jaxdem.enable_float64()
    r = 1.0e-4
    x = np.array([[0.0, 0.0, 0.0], [2.2 * r, 0.9 * r, 0.2 * r]])
    v = np.array([[1.0, 0.0, 0.0], [-1.0, 0.1, 0.0]])
    w = np.array([[0.0, 0.0, 3e3], [1e3, -2e3, 0.0]])
    p = make_params(dtype=jnp.float64, gravity=(0.0, 0.0, 0.0), fric=0.5, fricr=0.2)
    state, config = make_state(x, np.array([r, 0.8 * r]), velocity=v, angular_velocity=w,
                               box_lo=(-1e-3,) * 3, box_hi=(1e-3,) * 3, dtype=dtype)
    p = simulate.resolve_params(p, state.radius)
    L0 = _angular_momentum(state, p)
    s, _, _ = simulate.run(state, p, config, 3000, chunk=3000, progress=False)
    d = np.asarray(s.position)[1] - np.asarray(s.position)[0]
    assert np.linalg.norm(d) > 1.8 * r  # apart again: free flight before and after
    assert np.linalg.norm(np.asarray(s.angular_velocity) - w) > 100.0  # friction really acted
    L1 = _angular_momentum(s, p)
    tol = 1e-12 if dtype == "float64" else 1e-6  # mixed: the laws (and their torques) in float32
    assert np.linalg.norm(L1 - L0) <= tol * np.linalg.norm(L0)
