"""Derivatives of a rollout with respect to Params against central finite differences (float64)."""


import jax
import jax.numpy as jnp
import pytest

from jaxdem import simulate
from jaxdem.params import make_params
from jaxdem.state import make_state

from helpers import BOX, incline


# The paper-text reading of the paper's wall: stick up to frics, slide at fricd, roll at fricr.
EARLIER = dict(rolling_wall="same", wall_sliding="static_dynamic")


@pytest.mark.parametrize("name,value,laws", [("fricd", 0.3, EARLIER), ("frics", 0.5, None), ("NDAMP", 0.5, None)])
def test_forward_derivative_matches_central_differences(name, value, laws):
    with jax.enable_x64(True):
        walls, n = incline(30.0)
        R = 2e-4
        x0 = n * R * 0.99999
        # A sphere hits a 30 deg incline obliquely and slides down it (rotation locked).
        state, config = make_state([x0 + n * 2e-6], [R], velocity=[[0.02, 0.0, -0.05]], walls=walls,
                                   rotation=False, dtype="float64", laws=laws, **BOX)
        p = simulate.resolve_params(make_params(jnp.float64, frics=0.5, fricd=0.3, NDAMP=0.5), state.radius)

        def f(v):
            s = simulate.rollout(state, p.replace(**{name: v}), config, 600)
            return s.position[0, 0] + s.velocity[0, 0] * 1e-3

        val, der = jax.jvp(f, (jnp.float64(value),), (jnp.float64(1.0),))
        h = 1e-4 * max(abs(value), 1.0)
        fd = (f(value + h) - f(value - h)) / (2 * h)
        assert abs(float(der)) > 0
        assert float(der) == pytest.approx(float(fd), rel=1e-3, abs=1e-12)


@pytest.mark.parametrize("law,name,wall", [("spring", "fricr", "same"), ("constant", "fricr", "same"),
                                           ("spring", "fricd", "fricd")])
def test_forward_derivative_wrt_the_rolling_coefficient_rolling_sphere(law, name, wall):
    # The wall's rolling coefficient: fricr under rolling_wall "same", fricd under the default.
    with jax.enable_x64(True):
        walls, n = incline(10.0)
        R = 2e-4
        state, config = make_state([n * R * 0.99999], [R], walls=walls, dtype="float64",
                                   laws=dict(rolling=law, rolling_wall=wall), **BOX)
        p = simulate.resolve_params(make_params(jnp.float64, frics=0.9, fricd=0.9 if wall == "same" else 0.1),
                                    state.radius)

        def f(v):
            s = simulate.rollout(state, p.replace(**{name: v}), config, 1500)
            return s.position[0, 0]

        val, der = jax.jvp(f, (jnp.float64(0.1),), (jnp.float64(1.0),))
        fd = (f(0.1 + 1e-4) - f(0.1 - 1e-4)) / 2e-4
        assert float(der) < 0  # more rolling resistance, less travel
        assert float(der) == pytest.approx(float(fd), rel=1e-3)


def test_forward_derivative_wrt_fric_grain_pair():
    with jax.enable_x64(True):
        r = 2e-4
        # Oblique collision of two grains: the Coulomb cap sets the spin they leave with.
        state, config = make_state([[-r * 1.01, 0, 0], [r * 1.01, 1.2e-4, 0]], [r, r],
                                   velocity=[[0.2, 0, 0], [-0.2, 0, 0]], dtype="float64", **BOX)
        p = simulate.resolve_params(make_params(jnp.float64, gravity=(0, 0, 0)), state.radius)

        def f(v):
            s = simulate.rollout(state, p.replace(fric=v), config, 1500)
            return s.angular_velocity[0, 2]

        # fric small enough that the contact slides (a sticking contact does not depend on fric).
        val, der = jax.jvp(f, (jnp.float64(0.05),), (jnp.float64(1.0),))
        fd = (f(0.05 + 1e-5) - f(0.05 - 1e-5)) / 2e-5
        assert abs(float(der)) > 0
        assert float(der) == pytest.approx(float(fd), rel=1e-3)
