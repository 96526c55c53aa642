"""The refused time step is the stability limit: bisection on a single grain resting on a plate
with a small sideways velocity (the tangential spring, with and without rotation) finds the
limit `simulate.critical_time_step` states, to 2 %."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem
from jaxdem import simulate
from jaxdem.params import make_params
from jaxdem.state import make_state
from jaxdem.walls import make_walls

R = 1.0e-4


def _grain_on_plate(rotation: bool):
    jaxdem.enable_float64()
    # Sticking friction (no slip at the cap: the linear regime whose limit is derived), no rolling
    # resistance (fricr 0 and the wall's fricd 0: the tangential mode alone).
    p = make_params(dtype=jnp.float64, frics=10.0, fricd=0.0, fric=10.0, fricr=0.0)
    m = 4.0 / 3.0 * math.pi * R**3 * float(p.density)
    kn = float(p.bulk_modulus()) * R * float(p.NORMK)
    press = 1e3 * m * 9.81  # pressed on the plate: the tangential spring stays under its cap
    z = R - (press + m * 9.81) / kn  # at its static overlap
    state, config = make_state(np.array([[0.0, 0.0, z]]), np.array([R]), velocity=np.array([[1e-4, 0.0, 0.0]]),
                               walls=make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, 1))]),
                               box_lo=(-1e-3, -1e-3, -1e-3), box_hi=(1e-3, 1e-3, 1e-3), dtype="float64",
                               rotation=rotation)
    state = state.replace(external_force=jnp.asarray([[0.0, 0.0, -press]]))
    return state, config, p, math.sqrt(m / kn)


def _unstable(state, config, p, dt) -> bool:
    s = simulate.advance(state, p.replace(dt=dt), config, jnp.asarray(4000, jnp.int32))
    v = np.asarray(s.velocity)[0, 0] - R * np.asarray(s.angular_velocity)[0, 1]  # contact-point slip
    return not np.isfinite(v) or abs(v) > 1e-4  # grew from its initial 1e-4 m/s (a stable one decays)


def test_bisected_tangential_limit_equals_the_refused_limit():
    """With rotation the tangential limit (0.676 sqrt(m/Kn) here) lies below the normal one
    (1.041): bisected between 0.3 and 1.0 sqrt(m/Kn), where the normal motion is stable."""
    rotation = True
    state, config, p, t = _grain_on_plate(rotation)
    lo, hi = 0.3 * t, 1.0 * t
    assert not _unstable(state, config, p, lo) and _unstable(state, config, p, hi)
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if not _unstable(state, config, p, mid) else (lo, mid)
    crit = simulate.critical_time_step(np.array([R]), p, rotation, config.laws)
    assert 0.5 * (lo + hi) == pytest.approx(crit, rel=0.02)
    # The refusal is at that limit.
    simulate.resolve_params(p.replace(dt=0.99 * crit), np.array([R]), rotation, config.laws)
    with pytest.raises(ValueError, match="'dt'"):
        simulate.resolve_params(p.replace(dt=1.01 * crit), np.array([R]), rotation, config.laws)


def test_without_rotation_the_normal_limit_binds():
    """Rotation locked: the slip mode has the pair's mass m*, its limit (1.95 sqrt(m*/Kn) at
    SHEARK = 2/7) lies above the normal one, which is then the refused limit."""
    from jaxdem.contact.laws import Laws

    p = make_params()
    r = np.array([R])
    t = math.sqrt(simulate._contact_scales(r, p)[0])
    assert simulate.critical_time_step(r, p, rotation=False) == pytest.approx(1.0413 * t, rel=1e-4)
    assert simulate.critical_time_step(r, p, True, Laws(rolling="none")) == pytest.approx(0.6763 * t, rel=1e-4)
    # The default wall rolls at fricd = 0.3 (coupled with the slip: 0.5525).
    assert simulate.critical_time_step(r, p, True, Laws()) == pytest.approx(0.5525 * t, rel=1e-3)


def test_bisected_wall_rolling_limit_equals_the_refused_limit():
    """The wall's rolling spring (kr = 2.25 Kn fricd^2 r^2) and the tangential spring share the
    grain's spin, so together they lower the limit (0.146 sqrt(m/Kn) at fricd = 3 against 0.676
    without rolling resistance; two separate oscillators would give 0.391): bisected on a grain
    pressed on a plate with a small spin, it equals the limit `critical_time_step` states with the
    run's law table, and the table-free reading is not above it."""
    jaxdem.enable_float64()
    p = make_params(dtype=jnp.float64, frics=10.0, fricd=3.0, fric=10.0, fricr=0.0)
    state, config, _, t = _grain_on_plate(True)
    state = state.replace(velocity=jnp.zeros((1, 3)), angular_velocity=jnp.asarray([[0.0, 1.0, 0.0]]))

    def unstable(dt):
        s = simulate.advance(state, p.replace(dt=dt), config, jnp.asarray(4000, jnp.int32))
        w = float(np.asarray(s.angular_velocity)[0, 1])
        return not math.isfinite(w) or abs(w) > 1.0

    crit = simulate.critical_time_step(np.array([R]), p, True, config.laws)
    assert crit < 0.9 * simulate.critical_time_step(np.array([R]), p.replace(fricd=0.0), True, config.laws)
    assert simulate.critical_time_step(np.array([R]), p, True) <= crit * (1 + 1e-12)
    lo, hi = 0.05 * t, 1.0 * t
    assert not unstable(lo) and unstable(hi)
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if not unstable(mid) else (lo, mid)
    assert 0.5 * (lo + hi) == pytest.approx(crit, rel=0.02)
    assert crit == pytest.approx(0.146 * t, rel=0.01)
