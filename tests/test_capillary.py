"""Capillary bridge law, eqs. (11)-(15), against hand-computed values."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem import contact

G, TH = 0.072, math.radians(40.0)


def _eq11(ds, r1, r2, vol, theta):
    R = 2 * r1 * r2 / (r1 + r2)
    V = 4 / 3 * math.pi * (r1**3 + r2**3) * vol / 10
    dcrit = (1 + theta / 2) * V ** (1 / 3)
    if ds > dcrit:
        return 0.0
    if ds <= 0:
        return 2 * math.pi * R * G * math.cos(theta)
    dsp = ds / 2 * (-1 + math.sqrt(1 + 2 * V / (math.pi * R * ds * ds)))
    return 2 * math.pi * R * G * math.cos(theta) / (1 + ds / (2 * dsp))


@pytest.mark.parametrize("r1,r2", [(0.13e-3, 0.13e-3), (0.13e-3, 0.23e-3)])
@pytest.mark.parametrize("vol", [0.02, 0.16, 1.0])
@pytest.mark.parametrize("theta", [0.0, TH, math.radians(80)])
def test_force_matches_eq11(r1, r2, vol, theta):
    for ds in (0.0, 1e-7, 3e-6, 1e-5, 3e-5):
        got = float(contact.capillary_force(jnp.float32(ds), r1, r2, surface_tension=G, contact_angle=theta, vol=vol))
        assert got == pytest.approx(_eq11(ds, r1, r2, vol, theta), rel=2e-4, abs=1e-12)


def test_zero_gap_and_equal_sphere_radius():
    r = 0.18e-3
    f0 = float(contact.capillary_force(0.0, r, r, surface_tension=G, contact_angle=TH, vol=0.16))
    assert f0 == pytest.approx(2 * math.pi * r * G * math.cos(TH), rel=1e-6)  # R = r, not r/2
    assert float(contact.capillary_force(-1e-6, r, r, surface_tension=G, contact_angle=TH, vol=0.16)) == pytest.approx(f0)


def test_rupture_at_exactly_dcrit():
    r = 0.18e-3
    with jax.enable_x64(True):
        V = float(contact.bridge_volume(jnp.float64(r), r, 0.16))
        dc = float(contact.rupture_distance(jnp.float64(V), TH))
        assert dc == pytest.approx((1 + TH / 2) * V ** (1 / 3))
        at = contact.capillary_force(jnp.float64(dc * (1 - 1e-9)), r, r, surface_tension=G, contact_angle=TH, vol=0.16)
        past = contact.capillary_force(jnp.float64(dc * (1 + 1e-9)), r, r, surface_tension=G, contact_angle=TH, vol=0.16)
    assert float(at) > 0 and float(past) == 0.0
    assert contact.capillary_range(r, 0.16, TH) == pytest.approx(dc, rel=1e-6)


def test_nan_free_values_and_gradients():
    r = 0.18e-3
    f = lambda ds: contact.capillary_force(ds, r, r, surface_tension=G, contact_angle=TH, vol=0.16)
    for ds in (0.0, -1e-6, 1e-3):
        v, g = jax.value_and_grad(f)(jnp.float32(ds))
        assert np.isfinite(float(v)) and np.isfinite(float(g))
    dsp = jax.grad(lambda d: contact.immersion_distance(d, r, 1e-12))(jnp.float32(0.0))
    assert np.isfinite(float(dsp))


@pytest.mark.parametrize("r1,r2,vol,theta", [(0.18e-3, 0.18e-3, 0.16, TH), (0.13e-3, 0.23e-3, 0.6, math.radians(10))])
def test_bridge_work_is_the_integral_of_the_force_to_rupture(r1, r2, vol, theta):
    """`capillary_work` = integral of eq. (11) from the gap to d_crit (Simpson's rule on the
    force, 20,001 points, float64); F0 d-independent while overlapping, zero work at and beyond
    d_crit, and the gradient with respect to an open gap is -F (finite at gap 0, where the
    touching side's derivative, 0, is taken)."""
    kw = dict(surface_tension=G, contact_angle=theta, vol=vol)
    with jax.enable_x64(True):
        V = float(contact.bridge_volume(jnp.float64(r1), r2, vol))
        dc = float(contact.rupture_distance(jnp.float64(V), theta))
        for s0 in (0.0, 0.1 * dc, 0.7 * dc):
            s = np.linspace(s0, dc * (1 - 1e-12), 20001)
            f = np.asarray(contact.capillary_force(jnp.asarray(s), r1, r2, **kw))
            h = s[1] - s[0]
            simpson = h / 3 * (f[0] + f[-1] + 4 * f[1:-1:2].sum() + 2 * f[2:-1:2].sum())
            got = float(contact.capillary_work(jnp.float64(s0), r1, r2, **kw))
            assert got == pytest.approx(simpson, rel=1e-7)
        w0 = float(contact.capillary_work(jnp.float64(0.0), r1, r2, **kw))
        assert float(contact.capillary_work(jnp.float64(-1e-6), r1, r2, **kw)) == pytest.approx(w0, rel=1e-12)
        assert float(contact.capillary_work(jnp.float64(dc * (1 - 1e-12)), r1, r2, **kw)) == pytest.approx(0.0, abs=1e-12 * w0)
        assert float(contact.capillary_work(jnp.float64(1.01 * dc), r1, r2, **kw)) == 0.0
        dw = jax.grad(lambda d: contact.capillary_work(d, r1, r2, **kw))
        for s0 in (1e-3 * dc, 0.3 * dc):
            assert float(dw(jnp.float64(s0))) == pytest.approx(-float(contact.capillary_force(jnp.float64(s0), r1, r2, **kw)),
                                                               rel=1e-9)
        assert float(dw(jnp.float64(0.0))) == 0.0


def test_paper_worked_example_vol():
    # Section 3.2: S = 10 %, e = 0.88 -> VOL = 0.16 (with nc = 5.5, docs/physics.md §4).
    assert contact.vol_from_void_ratio(0.10, 0.88, 5.5) == pytest.approx(0.16, abs=0.001)
    # The general form reduces to it for one size.
    r, n = 0.18e-3, 1000
    phi = 0.88 / 1.88
    vs = n * 4 / 3 * math.pi * r**3
    v = contact.vol_from_saturation(0.10, phi, 5.5, r, vs / (1 - phi), n)
    assert v == pytest.approx(contact.vol_from_void_ratio(0.10, 0.88, 5.5), rel=1e-9)


@pytest.mark.parametrize("kw", [dict(saturation=0.0), dict(saturation=1.0), dict(porosity=1.2)])
def test_bad_saturation_inputs(kw):
    args = dict(saturation=0.1, porosity=0.4, coordination=5.0, mean_radius=1e-4, specimen_volume=1e-6, n_particles=100)
    args.update(kw)
    with pytest.raises(ValueError, match=list(kw)[0]):
        contact.vol_from_saturation(**args)


def _bridge_pair(gap, vol=0.16):
    from jaxdem import simulate
    from jaxdem.params import make_params
    from jaxdem.state import make_state

    r = 0.18e-3
    p = make_params(gravity=(0.0, 0.0, 0.0), VOL=vol)
    s, c = make_state([[-r - gap / 2, 0, 0], [r + gap / 2, 0, 0]], [r, r], capillary=True, params=p,
                      box_lo=(-2e-3,) * 3, box_hi=(2e-3,) * 3)
    return s, c, simulate.resolve_params(p, s.radius), r


def test_neighbour_range_covers_rupture_distance():
    from jaxdem import simulate
    s, c, p, r = _bridge_pair(5e-6)
    assert c.neighbors.interaction_range == pytest.approx(contact.capillary_range(r, 0.16, TH), rel=1e-6)
    with pytest.raises(ValueError, match="VOL"):
        simulate.run(s, p.replace(VOL=1.0), c, 10, progress=False)


def test_bridge_pulls_grains_together_and_ruptures_beyond_dcrit():
    from jaxdem import simulate
    s, c, p, r = _bridge_pair(5e-6)
    out = simulate.rollout(s, p, c, 50)
    assert float(out.velocity[0, 0]) > 0 and float(out.velocity[1, 0]) < 0  # attraction
    dc = contact.capillary_range(r, 0.16, TH)
    s, c, p, r = _bridge_pair(dc * 1.01)
    s = s.replace(pairs=s.pairs)  # outside d_crit: no force at all
    out = simulate.rollout(s, p, c, 50)
    assert float(out.velocity[0, 0]) == 0.0


def _pulled_pair(pull):
    from jaxdem import simulate
    from jaxdem.params import make_params
    from jaxdem.state import make_state

    with jax.enable_x64(True):
        r = 0.18e-3
        p = make_params(jnp.float64, gravity=(0.0, 0.0, 0.0), VOL=0.16, NDAMP=0.7)
        s, c = make_state([[-r, 0, 0], [r, 0, 0]], [r, r], capillary=True, params=p, dtype="float64",
                          box_lo=(-2e-3,) * 3, box_hi=(2e-3,) * 3)
        s = s.replace(external_force=jnp.array([[-pull, 0, 0], [pull, 0, 0]], jnp.float64))
        p = simulate.resolve_params(p, s.radius)
        out = simulate.rollout(s, p, c, 20000)
        gap = float(out.position[1, 0] - out.position[0, 0]) - 2 * r
        kn = float(p.bulk_modulus()) * r / 2 * float(p.NORMK)
        return gap, kn, r


def test_bridge_holds_against_pull_below_max_force():
    r = 0.18e-3
    f0 = 2 * math.pi * r * G * math.cos(TH)
    gap, kn, _ = _pulled_pair(0.5 * f0)
    # Stable state: still overlapping, contact repulsion Kn d balances F0 - pull (F = F0 in overlap).
    assert gap == pytest.approx(-(f0 - 0.5 * f0) / kn, rel=1e-3)


def test_pull_beyond_max_capillary_force_separates():
    r = 0.18e-3
    f0 = 2 * math.pi * r * G * math.cos(TH)
    gap, _, _ = _pulled_pair(1.2 * f0)
    assert gap > contact.capillary_range(r, 0.16, TH)  # ruptured and flying apart


def test_wet_pair_list_covers_every_bridge_with_per_pair_reach():
    from jaxdem.params import make_params
    from jaxdem.state import make_state

    rng = np.random.default_rng(3)
    x = rng.uniform(-1.2e-3, 1.2e-3, (300, 3))
    r = rng.choice([0.13e-3, 0.23e-3], 300)
    p = make_params(VOL=0.5, contact_angle=math.radians(80))
    s, c = make_state(x, r, capillary=True, params=p, box_lo=(-2e-3,) * 3, box_hi=(2e-3,) * 3)
    assert c.neighbors.range_scales_with_volume
    listed = {(int(i), int(j)) for i, j in zip(np.asarray(s.pairs.i), np.asarray(s.pairs.j)) if i < 300}
    d = np.linalg.norm(x[:, None] - x[None], axis=-1) - r[:, None] - r[None]
    V = 4 / 3 * math.pi * (r[:, None] ** 3 + r[None] ** 3) * 0.5 / 10
    dcrit = (1 + math.radians(80) / 2) * V ** (1 / 3)
    ii, jj = np.nonzero(np.triu(d <= dcrit, 1))
    bridged = set(zip(ii.tolist(), jj.tolist()))
    assert len(bridged) > 100 and bridged <= listed
    # ... and shorter than with the uniform (largest) range.
    uniform = np.triu(d <= c.neighbors.interaction_range + c.neighbors.skin, 1).sum()
    assert len(listed) < uniform
