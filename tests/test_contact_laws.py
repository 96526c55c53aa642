"""Contact laws against closed forms (docs/physics.md §2-3)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem import contact, simulate
from jaxdem.params import make_params

from helpers import contact_time_scale, two_spheres


def test_restitution_closed_form_values():
    # docs/physics.md §2: zeta = 0.7 gives e = 0.210 with the clip; the unclipped form is smaller.
    assert float(contact.restitution_coefficient(0.7)) == pytest.approx(0.2103, abs=5e-4)
    assert float(contact.restitution_coefficient(0.0)) == pytest.approx(1.0)
    assert float(contact.restitution_coefficient(0.7, clipped=False)) == pytest.approx(math.exp(-math.pi * 0.7 / math.sqrt(1 - 0.49)), rel=1e-6)


def test_normal_stiffness_eq4_and_wall_limit():
    k, r1, r2 = 3.0e10, 1e-4, 3e-4
    kn = float(contact.normal_stiffness(k, r1, k, r2, 0.01))
    assert kn == pytest.approx(k * r1 * k * r2 / (k * r1 + k * r2) * 0.01, rel=1e-6)
    assert float(contact.normal_stiffness(k, r1, jnp.inf, jnp.inf, 0.01)) == pytest.approx(k * r1 * 0.01, rel=1e-6)


def test_normal_force_clipped_never_pulls():
    f = contact.normal_force(jnp.array([1e-6, 1e-6, -1e-6]), jnp.array([0.0, -10.0, -1.0]), 1e4, 1e-8, 0.7)
    assert float(f[0]) == pytest.approx(1e-2, rel=1e-5)
    assert float(f[1]) == 0.0 and float(f[2]) == 0.0


def _collide(ndamp, h):
    """Measured restitution of a head-on collision with dt = h sqrt(m*/Kn)."""
    r = 0.2e-3
    # float64: at these small time steps float32 position round-off (1e-4 of the overlap) is
    # larger than the discretisation error whose convergence is tested.
    with jax.enable_x64(True):
        state, config = two_spheres(r=r, gap=1e-3, speed=0.1, dtype="float64")
        p = make_params(jnp.float64, gravity=(0.0, 0.0, 0.0), NDAMP=ndamp, fric=0.0)
        t = contact_time_scale(r, p)
        p = p.replace(dt=h * t)
        n = int(math.ceil((0.004 * r / 0.1 + 6 * t) / (h * t)))
        s = simulate.rollout(state, p, config, n)
        v = np.asarray(s.velocity)
    return (v[1, 0] - v[0, 0]) / 0.2


@pytest.mark.parametrize("ndamp", [0.0, 0.3, 0.7, 0.9])
def test_restitution_vs_ndamp_converges(ndamp):
    e_exact = float(contact.restitution_coefficient(ndamp))
    e = [_collide(ndamp, h) for h in (0.04, 0.02, 0.01)]
    err = [abs(x - e_exact) for x in e]
    assert err[2] / e_exact < 0.01, (ndamp, e, e_exact)
    if ndamp > 0:
        # First-order scheme (damping sees the half-step velocity): the error shrinks with dt.
        # Below h ~ 0.01 the contact-onset phase within a step dominates, so compare coarser steps.
        assert err[1] < 0.75 * err[0] and err[2] < 0.5 * err[0], (e, e_exact)


def test_tangential_coulomb_cap_and_spring_rescale():
    n = jnp.array([0.0, 0.0, 1.0])
    f, xi, sl = contact.tangential_force(jnp.array([1e-6, 0.0, 0.0]), jnp.zeros(3), n, 1.0, 1e4, 1e-8, 0.0,
                                         0.3, 0.2, 0.0, 1e-7, True)
    # Trial 1e-2 N < 0.3 N: sticks, elastic.
    assert float(f[0]) == pytest.approx(-1e-2, rel=1e-5) and float(sl) == 0.0
    f, xi, sl = contact.tangential_force(jnp.array([1e-4, 0.0, 0.0]), jnp.zeros(3), n, 1.0, 1e4, 1e-8, 0.0,
                                         0.3, 0.2, 0.0, 1e-7, True)
    # Trial 1 N > 0.3 N (static): slides at the dynamic limit, spring stores exactly that force.
    assert float(f[0]) == pytest.approx(-0.2, rel=1e-5) and float(sl) == 1.0
    assert float(xi[0]) * 1e4 == pytest.approx(0.2, rel=1e-5)
    # Once sliding, the dynamic limit applies.
    f, xi, sl = contact.tangential_force(jnp.array([2.5e-5, 0.0, 0.0]), jnp.zeros(3), n, 1.0, 1e4, 1e-8, 0.0,
                                         0.3, 0.2, 1.0, 1e-7, True)
    assert float(f[0]) == pytest.approx(-0.2, rel=1e-5) and float(sl) == 1.0


def test_rotate_to_tangent_plane_keeps_length():
    s = jnp.array([1.0, 0.0, 1.0])
    out = contact.rotate_to_tangent_plane(s, jnp.array([0.0, 0.0, 1.0]))
    assert np.allclose(np.asarray(out), [math.sqrt(2), 0, 0], atol=1e-6)


def test_rolling_torque_cap():
    n = jnp.array([0.0, 0.0, 1.0])
    m, th = contact.rolling_torque(jnp.zeros(3), jnp.array([100.0, 0.0, 0.0]), n, 1.0, 1.0, 1e-12, 0.3, 0.1, 1e-4,
                                   1e-7, True)
    assert float(jnp.linalg.norm(m)) == pytest.approx(0.1 * 1e-4 * 1.0, rel=1e-5)
    assert float(m[0]) < 0  # opposes the rolling velocity


def test_rolling_lever_gives_a_fixed_arm_on_every_contact():
    """The entry rolling="spring_lever" (eq. (10) read literally): the cap mu_r * R_roll * FN is
    rolling_lever * FN for any pair of radii and on a wall (R_roll = r_p) under rolling_wall
    "same"; under "own" the wall takes fricr_wall, under the default "fricd" fricd; the default
    rolling entry reads fricr."""
    from jaxdem.contact import Laws
    from jaxdem.contact.mixing import mix_particle_particle, mix_particle_wall

    L = 1.0e-4
    lever = Laws(rolling="spring_lever", rolling_wall="same")
    r1, r2 = jnp.array([1e-4, 2e-4, 3e-4]), jnp.array([1e-4, 1e-4, 4e-4])
    m1, m2 = 1e-8 * jnp.ones(3), 2e-8 * jnp.ones(3)
    p = make_params(rolling_lever=L)
    pp = mix_particle_particle(r1, m1, r2, m2, p, lever)
    np.testing.assert_allclose(np.asarray(pp.rolling_coefficient * pp.r_roll), L, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(pp.r_roll), np.asarray(r1 * r2 / (r1 + r2)), rtol=1e-6)
    pw = mix_particle_wall(r1, m1, p, lever)
    np.testing.assert_allclose(np.asarray(pw.rolling_coefficient * pw.r_roll), L, rtol=1e-6)
    pw2 = mix_particle_wall(r1, m1, make_params(rolling_lever=L, fricr_wall=0.3), lever.replace(rolling_wall="own"))
    np.testing.assert_allclose(np.asarray(pw2.rolling_coefficient), 0.3, rtol=1e-6)
    # The default wall (LS-DYNA's surface coupling) rolls at fricd whatever the grain-grain lever.
    pw3 = mix_particle_wall(r1, m1, make_params(rolling_lever=L, fricd=0.25), Laws(rolling="spring_lever"))
    np.testing.assert_allclose(np.asarray(pw3.rolling_coefficient), 0.25, rtol=1e-6)
    off = mix_particle_particle(r1, m1, r2, m2, make_params(fricr=0.2))
    np.testing.assert_allclose(np.asarray(off.rolling_coefficient), 0.2, rtol=1e-6)
    with pytest.raises(ValueError, match="rolling_lever"):
        make_params(rolling_lever=-1e-4)
    g = jax.grad(lambda fr: jnp.sum(mix_particle_particle(r1, m1, r2, m2, make_params().replace(fricr=fr)).kr))(0.1)
    assert np.isfinite(float(g)) and float(g) > 0

