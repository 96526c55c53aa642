"""Sliding and rolling on an incline against the Coulomb and rolling-resistance closed forms."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem import simulate
from jaxdem.params import make_params
from jaxdem.state import make_state

from helpers import BOX, incline

R = 2e-4
# The paper-text reading of the paper's wall: stick up to frics, slide at fricd, roll at fricr.
EARLIER = dict(rolling_wall="same", wall_sliding="static_dynamic")


def _on_incline(beta_deg, steps, rotation, rolling_law="spring", laws=None, **params):
    # float64: the static overlap of a 0.2 mm grain, m g / Kn = 1e-11 m, is below the float32
    # resolution of its position (1.5e-11 m at 0.2 mm); in float32 the contact chatters and the
    # tangential history is lost at each micro-separation (see the engine issue's note).
    with jax.enable_x64(True):
        return _on_incline64(beta_deg, steps, rotation, rolling_law, laws, **params)


def _on_incline64(beta_deg, steps, rotation, rolling_law, laws, **params):
    walls, n = incline(beta_deg)
    p = make_params(jnp.float64, **params)
    m = 4 / 3 * math.pi * R**3 * float(p.density)
    kn = float(p.bulk_modulus()) * R * float(p.NORMK)
    # Start at the static overlap so the normal transient is small.
    d0 = m * 9.81 * math.cos(math.radians(beta_deg)) / kn
    x0 = n * (R - d0)
    law_kw = dict(rolling_law=rolling_law) if laws is None else dict(laws=laws)
    state, config = make_state([x0], [R], walls=walls, rotation=rotation, dtype="float64", **law_kw, **BOX)
    p = simulate.resolve_params(p, state.radius)
    s1 = simulate.rollout(state, p, config, steps // 2)
    s2 = simulate.rollout(s1, p, config, steps // 2)
    t_dir = np.array([math.cos(math.radians(beta_deg)), 0.0, -math.sin(math.radians(beta_deg))])  # down-slope
    v1 = float(np.asarray(s1.velocity[0]) @ t_dir)
    v2 = float(np.asarray(s2.velocity[0]) @ t_dir)
    dt = float(p.dt)
    return v1, v2, (v2 - v1) / (dt * (steps // 2)), s2


@pytest.mark.parametrize("beta", [15.0, 22.0])
def test_block_sticks_below_static_angle(beta):
    # frics = 0.5 -> atan = 26.57 deg; rotation locked so the sphere behaves as a block. Gravity
    # is switched on at t = 0, so the tangential spring overshoots the static load: 4.6 % for
    # TDAMP = 0.7 in continuous time, about 12 % at the default dt (the dashpot sees the
    # half-step velocity). Within that margin of the limit the overshoot starts a (correct) slip.
    v1, v2, a, _ = _on_incline(beta, 4000, False, laws=EARLIER, frics=0.5, fricd=0.3)
    assert abs(v2) < 1e-5 and abs(a) < 0.02, (v1, v2, a)


def test_block_slides_above_static_angle_with_dynamic_friction():
    beta = 30.0
    v1, v2, a, _ = _on_incline(beta, 6000, False, laws=EARLIER, frics=0.5, fricd=0.3)
    b = math.radians(beta)
    expected = 9.81 * (math.sin(b) - 0.3 * math.cos(b))
    assert a == pytest.approx(expected, rel=0.01), (a, expected)


def test_dynamic_friction_above_static_sticks_up_to_the_dynamic_limit():
    # fricd > frics (where the slump fits went): Coulomb needs static >= dynamic, so the contact
    # holds up to max(frics, fricd) (tan 22 deg = 0.40 < 0.5) and slides at fricd above it. Before,
    # slip at frics = 0.2 rescaled the force *up* to 0.5 FN and the block chattered.
    v1, v2, a, _ = _on_incline(22.0, 4000, False, laws=EARLIER, frics=0.2, fricd=0.5)
    assert abs(v2) < 1e-5 and abs(a) < 0.02, (v1, v2, a)
    beta = 35.0
    v1, v2, a, _ = _on_incline(beta, 6000, False, laws=EARLIER, frics=0.2, fricd=0.5)
    b = math.radians(beta)
    assert a == pytest.approx(9.81 * (math.sin(b) - 0.5 * math.cos(b)), rel=0.01)


@pytest.mark.parametrize("law", ["spring", "constant", "spring_particle_radius"])
def test_sphere_with_rolling_resistance_holds_below_atan_fricr(law):
    # fricr = 0.1 -> hold angle atan(0.1) = 5.71 deg; high sliding friction so it cannot slip.
    # Both lever conventions (reduced radius, Yade's particle radius) give R_roll = r_p on a wall,
    # so both hold here; between grains they differ (test_law_table's closed forms).
    # The constant law has no memory: it creeps at a steady speed of the order of one step of
    # gravity's torque (measured: 1.3e-3 rad/s, 2.6e-7 m/s at dt = 1.5e-7 s), without accelerating.
    v1, v2, a, s = _on_incline(4.0, 8000, True, laws=dict(EARLIER, rolling=law), fricr=0.1, frics=0.9, fricd=0.9)
    assert abs(v2) < 1e-5, (v1, v2)
    assert abs(v2 - v1) < 1e-9, (v1, v2)
    assert abs(float(s.angular_velocity[0, 1])) < 0.05  # no spin-up, no oscillation


@pytest.mark.parametrize("law", ["spring", "constant", "spring_particle_radius"])
def test_sphere_rolls_above_atan_fricr_with_analytic_acceleration(law):
    beta = 10.0
    v1, v2, a, s = _on_incline(beta, 8000, True, laws=dict(EARLIER, rolling=law), fricr=0.1, frics=0.9, fricd=0.9)
    b = math.radians(beta)
    expected = 5.0 / 7.0 * 9.81 * (math.sin(b) - 0.1 * math.cos(b))
    assert a == pytest.approx(expected, rel=0.02), (a, expected)
    # Rolling without slipping: v = w r.
    assert abs(float(s.angular_velocity[0, 1])) * R == pytest.approx(abs(v2), rel=0.02)


@pytest.mark.parametrize("beta", [22.0, 30.0])
def test_block_on_the_surface_coupling_wall_slides_at_frics_whatever_fricd(beta):
    # The default wall (LS-DYNA's surface coupling): Coulomb at frics = 0.5 (26.57 deg) for sticking
    # and sliding; fricd = 0.1 is the wall's rolling coefficient and a block (rotation locked) does
    # not feel it.
    v1, v2, a, _ = _on_incline(beta, 6000, False, frics=0.5, fricd=0.1)
    b = math.radians(beta)
    if math.tan(b) < 0.5:
        assert abs(v2) < 1e-5 and abs(a) < 0.02, (v1, v2, a)
    else:
        assert a == pytest.approx(9.81 * (math.sin(b) - 0.5 * math.cos(b)), rel=0.01), a


@pytest.mark.parametrize("law", ["spring", "constant"])
def test_sphere_on_the_surface_coupling_wall_rolls_with_fricd_not_fricr(law):
    # The default wall's rolling coefficient is fricd (Mr = fricd r FN): fricd = 0.1 holds below
    # atan(0.1) = 5.7 deg whatever fricr (0.5, 26.6 deg, would hold at 10 deg); above it
    # a = 5/7 g (sin b - fricd cos b).
    v1, v2, a, s = _on_incline(4.0, 8000, True, law, fricr=0.5, frics=0.9, fricd=0.1)
    assert abs(v2) < 1e-5 and abs(v2 - v1) < 1e-9, (v1, v2)
    beta = 10.0
    v1, v2, a, s = _on_incline(beta, 8000, True, law, fricr=0.5, frics=0.9, fricd=0.1)
    b = math.radians(beta)
    assert a == pytest.approx(5.0 / 7.0 * 9.81 * (math.sin(b) - 0.1 * math.cos(b)), rel=0.02), a


@pytest.mark.parametrize("law", ["spring_lever", "constant_lever"])
def test_rolling_lever_holds_below_atan_L_over_r_and_rolls_above(law):
    # rolling_lever L = 0.2 R on a plane (R_roll = r_p): Mr = L FN, hold angle atan(0.2) = 11.3
    # deg whatever fricr says (here 0.1, 5.7 deg: not read); above it a = 5/7 g (sin b - L/R cos b).
    L = 0.2 * R
    laws = dict(EARLIER, rolling=law)
    v1, v2, a, s = _on_incline(8.0, 8000, True, laws=laws, fricr=0.1, rolling_lever=L, frics=0.9, fricd=0.9)
    assert abs(v2) < 1e-5 and abs(v2 - v1) < 1e-9, (v1, v2)
    beta = 16.0
    v1, v2, a, s = _on_incline(beta, 8000, True, laws=laws, fricr=0.1, rolling_lever=L, frics=0.9, fricd=0.9)
    b = math.radians(beta)
    assert a == pytest.approx(5.0 / 7.0 * 9.81 * (math.sin(b) - 0.2 * math.cos(b)), rel=0.02), a


def _rolling_to_a_stop(law, steps):
    """A sphere launched rolling without slip on a level plate; its velocity [m/s] per chunk."""
    with jax.enable_x64(True):
        walls, n = incline(0.0)
        p = make_params(jnp.float64, fricr=0.9, frics=0.9, fricd=0.1)  # the wall rolls at fricd
        m = 4 / 3 * math.pi * R**3 * float(p.density)
        kn = float(p.bulk_modulus()) * R * float(p.NORMK)
        v0 = 0.002
        state, config = make_state([n * (R - m * 9.81 / kn)], [R], walls=walls, dtype="float64",
                                   velocity=[[v0, 0.0, 0.0]], angular_velocity=[[0.0, v0 / R, 0.0]],
                                   rolling_law=law, **BOX)
        p = simulate.resolve_params(p, state.radius)
        out = []
        for _ in range(40):
            state = simulate.rollout(state, p, config, steps // 40)
            out.append((float(state.velocity[0, 0]), float(state.angular_velocity[0, 1])))
        return v0, float(p.dt), np.array(out)


def test_constant_rolling_torque_stops_a_rolling_sphere_at_the_analytic_time_without_reversal():
    # Type A: M = fricd R FN (the wall's rolling coefficient) opposes the rolling, a = (5/7) fricd g, so a
    # sphere launched at v0 stops after v0 / a and, with the limiter, stays stopped: it neither
    # reverses nor oscillates (the elastic spring of type C, by contrast, gives a small spring-back).
    a = 5.0 / 7.0 * 0.1 * 9.81
    v0, dt, vw = _rolling_to_a_stop("constant", 32000)
    t_stop = v0 / a  # 2.85 ms, 18,900 steps
    t = dt * (32000 // 40) * np.arange(1, 41)
    rolling = t < 0.9 * t_stop
    assert np.allclose(vw[rolling, 0], v0 - a * t[rolling], rtol=0.02, atol=2e-5), (vw[rolling, 0], v0 - a * t[rolling])
    after = t > 1.1 * t_stop
    assert after.sum() >= 5
    assert np.all(vw[after, 0] >= -1e-7), vw[after, 0]  # no reversal
    assert np.max(np.abs(vw[after, 0])) < 1e-5, vw[after]


def test_constant_rolling_torque_limiter():
    from jaxdem import contact
    w = jnp.array([100.0, 0.0, 0.0])
    # Fully mobilised: |M| = fricr R FN, against w.
    m = contact.rolling_torque_constant(w, 2.0, 1.0, 0.1, 1e-3, 1e-4, True)
    np.testing.assert_allclose(np.asarray(m), [-2e-4, 0.0, 0.0], rtol=1e-6)
    # Slow rolling: capped at the torque that stops it in one step, I |w| / dt.
    m = contact.rolling_torque_constant(w * 1e-9, 2.0, 1e-3, 0.1, 1e-3, 1e-4, True)
    np.testing.assert_allclose(np.asarray(m), [-1e-3 * 1e-7 / 1e-4, 0.0, 0.0], rtol=1e-6)
    # At w = 0, and out of contact: zero, with a finite derivative.
    assert np.all(np.asarray(contact.rolling_torque_constant(jnp.zeros(3), 2.0, 1.0, 0.1, 1e-3, 1e-4, True)) == 0)
    assert np.all(np.asarray(contact.rolling_torque_constant(w, 2.0, 1.0, 0.1, 1e-3, 1e-4, False)) == 0)
    g = jax.jacfwd(lambda v: contact.rolling_torque_constant(v, 2.0, 1.0, 0.1, 1e-3, 1e-4, True))(jnp.zeros(3))
    assert np.all(np.isfinite(np.asarray(g)))


def test_rolling_law_is_checked_before_jit():
    with pytest.raises(ValueError, match="rolling_law"):
        make_state([[0.0, 0.0, 0.0]], [R], rolling_law="viscous", **BOX)
