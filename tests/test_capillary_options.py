"""Optional capillary features: Rabinovich law, formation on contact, sphere-plane bridges."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem import simulate
from jaxdem.contact import capillary as cap
from jaxdem.forces import compute_forces
from jaxdem.params import make_params
from jaxdem.state import Config, make_state
from jaxdem.walls import make_walls

G, TH, R0 = 0.072, math.radians(40.0), 0.18e-3
BOX = dict(box_lo=(-2e-3,) * 3, box_hi=(2e-3,) * 3)


def _rabinovich(ds, r1, r2, vol, theta):
    """Rabinovich et al. 2005 written out from its textbook form (eq. 12 unsafe at ds = 0)."""
    return _rab_rv(ds, 2 * r1 * r2 / (r1 + r2), 4 / 3 * math.pi * (r1**3 + r2**3) * vol / 10, theta)


def _rab_rv(ds, R, V, theta):
    if ds > (1 + theta / 2) * V ** (1 / 3):
        return 0.0
    ds = max(ds, 0.0)
    dsp = math.sqrt(V / (2 * math.pi * R)) if ds == 0 else ds / 2 * (-1 + math.sqrt(1 + 2 * V / (math.pi * R * ds * ds)))
    alpha = math.sqrt(2 * dsp / R)
    return 2 * math.pi * R * G * (math.cos(theta) / (1 + ds / (2 * dsp)) + math.sin(alpha) * math.sin(theta + alpha))


# ---------------------------------------------------------------- 1. Rabinovich law

def test_rabinovich_hand_values():
    # r = 0.18 mm, VOL = 0.16, theta = 40 deg: V = (4/3) pi 2 r^3 0.016 = 7.8173e-13 m^3, R = r.
    # ds = 0: dsp = sqrt(V / (2 pi R)) = 2.6291e-5 m, alpha = sqrt(2 dsp / R) = 0.54048 rad,
    # F = 2 pi R gamma (cos 40deg + sin(0.54048) sin(0.69813 + 0.54048)) = 8.1430e-5 * (0.76604 + 0.48642)
    #   = 1.0199e-4 N (the LS-DYNA form gives F0 = 6.2379e-5 N).
    # ds = 5 um: dsp = 2.3909e-5 m, alpha = 0.51542, F = 8.1430e-5 * (0.69353 + 0.46178) = 9.4077e-5 N.
    # ds = 30 um: dsp = 1.5269e-5 m, alpha = 0.41189, F = 8.1430e-5 * (0.38642 + 0.35859) = 6.0666e-5 N.
    f = lambda ds: float(cap.capillary_force_rabinovich(jnp.float32(ds), R0, R0, surface_tension=G,
                                                        contact_angle=TH, vol=0.16))
    assert f(0.0) == pytest.approx(1.0199e-4, rel=2e-4)
    assert f(5e-6) == pytest.approx(9.4077e-5, rel=2e-4)
    assert f(3e-5) == pytest.approx(6.0666e-5, rel=2e-4)
    assert f(-1e-6) == pytest.approx(f(0.0))  # overlap: the ds = 0 value
    assert f(1.3e-4) == 0.0  # beyond d_crit = 1.2428e-4 m


@pytest.mark.parametrize("r1,r2", [(0.13e-3, 0.13e-3), (0.13e-3, 0.23e-3)])
@pytest.mark.parametrize("vol", [0.02, 0.16, 1.0])
@pytest.mark.parametrize("theta", [0.0, TH, math.radians(80)])
def test_rabinovich_matches_textbook_form(r1, r2, vol, theta):
    for ds in (0.0, 1e-7, 3e-6, 1e-5, 3e-5):
        got = float(cap.capillary_force_rabinovich(jnp.float32(ds), r1, r2, surface_tension=G,
                                                   contact_angle=theta, vol=vol))
        assert got == pytest.approx(_rabinovich(ds, r1, r2, vol, theta), rel=3e-4, abs=1e-12)
        # The first term alone is the LS-DYNA law (eq. 11): the contact-line term is >= 0.
        lsd = float(cap.capillary_force(jnp.float32(ds), r1, r2, surface_tension=G, contact_angle=theta, vol=vol))
        assert got >= lsd * (1 - 1e-6)


def test_immersion_distance_is_eq12():
    V = float(cap.bridge_volume(R0, R0, 0.16))
    for ds in (1e-7, 5e-6, 3e-5):
        want = ds / 2 * (-1 + math.sqrt(1 + 2 * V / (math.pi * R0 * ds * ds)))
        assert float(cap.immersion_distance(jnp.float32(ds), R0, V)) == pytest.approx(want, rel=1e-5)
    assert float(cap.immersion_distance(0.0, R0, V)) == pytest.approx(math.sqrt(V / (2 * math.pi * R0)), rel=1e-6)


def test_rabinovich_ruptures_at_dcrit_and_gradients_are_finite():
    with jax.enable_x64(True):
        V = float(cap.bridge_volume(jnp.float64(R0), R0, 0.16))
        dc = float(cap.rupture_distance(jnp.float64(V), TH))
        f = lambda d: cap.capillary_force_rabinovich(d, R0, R0, surface_tension=G, contact_angle=TH, vol=0.16)
        assert float(f(jnp.float64(dc * (1 - 1e-9)))) > 0 and float(f(jnp.float64(dc * (1 + 1e-9)))) == 0.0
    fw = lambda d, r: cap.capillary_force_wall(d, r, surface_tension=G, contact_angle=TH, vol=0.16, law="rabinovich")
    f32 = lambda d, r: cap.capillary_force_rabinovich(d, r, r, surface_tension=G, contact_angle=TH, vol=0.16)
    for fn in (f32, fw):
        for ds in (0.0, -1e-6, -2 * R0, 1.2427e-4, 1.2429e-4, 1e-3):
            v, g = jax.value_and_grad(fn, argnums=(0, 1))(jnp.float32(ds), jnp.float32(R0))
            assert np.isfinite(float(v)) and all(np.isfinite(float(x)) for x in g), (ds, v, g)
        # Slope at ds = 0 from the right is finite and negative (the force weakens with the gap).
        assert float(jax.grad(fn)(jnp.float32(1e-9), jnp.float32(R0))) < 0


def _two(gap, *, law="lsdyna", on_contact=False, extra=(), velocity=None, dtype="float32", **pkw):
    p = make_params(gravity=(0.0, 0.0, 0.0), VOL=0.16, **pkw)
    x = [[-R0 - gap / 2, 0, 0], [R0 + gap / 2, 0, 0]] + list(extra)
    s, c = make_state(x, [R0] * len(x), velocity=velocity, capillary=True, params=p, capillary_law=law,
                      capillary_on_contact=on_contact, dtype=dtype, **BOX)
    return s, c, simulate.resolve_params(p, s.radius)


def test_rabinovich_in_the_force_loop_and_padded_slots_grad():
    gap = 3e-5
    s, c, p = _two(gap, law="rabinovich", extra=[[1.5e-3, 1.5e-3, 1.5e-3]])
    assert c.capillary_law == "rabinovich"
    assert int(s.pairs.count) < s.pairs.i.shape[0]  # padded slots present
    fr = compute_forces(s, p, c, p.dt)
    assert float(fr.force[0, 0]) == pytest.approx(_rabinovich(gap, R0, R0, 0.16, float(p.contact_angle)), rel=2e-3)

    def total(x):
        return jnp.sum(compute_forces(s.replace(position=x), p, c, p.dt).force[:, 0])

    g = jax.grad(total)(s.position)
    assert np.all(np.isfinite(np.asarray(g)))


# ---------------------------------------------------------------- 2. formation on contact

def _dcrit():
    return cap.capillary_range(R0, 0.16, TH)


def test_on_contact_approach_feels_nothing_until_touching():
    dc = _dcrit()
    v = np.zeros((2, 3))
    v[0, 0], v[1, 0] = 0.1, -0.1  # closing at 0.2 m/s from gap 0.3 d_crit = 37 um (touch after ~1370 steps)
    s, c, p = _two(0.3 * dc, on_contact=True, velocity=v)
    sd, cd, _ = _two(0.3 * dc, velocity=v)
    before = simulate.rollout(s, p, c, 1000)
    gap = float(before.position[1, 0] - before.position[0, 0]) - 2 * R0
    assert gap > 0
    np.testing.assert_array_equal(np.asarray(before.velocity), np.asarray(s.velocity))  # no force at all
    assert float(jnp.max(before.pair_history["bridge"])) == 0.0
    # The distance-only default (LS-DYNA) pulls them over the same path.
    assert float(simulate.rollout(sd, p, cd, 1000).velocity[0, 0]) > 0.1
    after = simulate.rollout(before, p, c, 800)  # they have touched: the bridge exists
    k = int(np.argmax((np.asarray(after.pairs.i) == 0) & (np.asarray(after.pairs.j) == 1)))
    assert float(after.pair_history["bridge"][k]) == 1.0
    assert float(after.velocity[0, 0]) < 0.1


def test_on_contact_bridge_persists_until_dcrit_then_breaks_for_good():
    dc = _dcrit()
    s, c, p = _two(-1e-7, on_contact=True)  # touching: the bridge forms
    fr = compute_forces(s, p, c, p.dt)
    k = int(np.argmax((np.asarray(s.pairs.i) == 0) & (np.asarray(s.pairs.j) == 1)))
    assert float(fr.pair_history["bridge"][k]) == 1.0
    hist = fr.pair_history
    seen = []
    for frac in (0.2, 0.5, 0.9, 0.99, 1.01, 1.5, 0.5, 0.2):
        gap = frac * dc
        x = s.position.at[0, 0].set(-R0 - gap / 2).at[1, 0].set(R0 + gap / 2)
        fr = compute_forces(s.replace(position=x, pair_history=hist), p, c, p.dt)
        hist = fr.pair_history
        want = float(cap.capillary_force(jnp.float32(gap), R0, R0, surface_tension=G, contact_angle=TH, vol=0.16))
        seen.append((frac, float(fr.force[0, 0]), want, float(hist["bridge"][k])))
    for frac, got, want, flag in seen[:4]:  # separating, bridge intact: attraction as eq. (11)
        assert got == pytest.approx(want, rel=1e-4) and want > 0 and flag == 1.0
    for frac, got, want, flag in seen[4:]:  # ruptured: zero, and no re-forming without contact
        assert got == 0.0 and flag == 0.0
    # The distance-only law would pull again at 0.5 d_crit.
    assert seen[6][2] > 0


def test_on_contact_flag_survives_forced_rebuild_mid_bridge():
    dc = _dcrit()
    gap = 0.5 * dc
    # Spectators 0, 1 far apart; the bridged pair (2, 3) at 0.5 d_crit. The spectators are then
    # moved next to each other, so the rebuild inserts the pair (0, 1) before (2, 3) and shifts
    # its slot: the flag must follow the pair key, not the slot.
    x = [[1.5e-3, 1.5e-3, 1.5e-3], [-1.5e-3, -1.5e-3, 1.5e-3], [-R0 - gap / 2, 0, 0], [R0 + gap / 2, 0, 0]]
    p = make_params(gravity=(0.0, 0.0, 0.0), VOL=0.16)
    s, c = make_state(x, [R0] * 4, capillary=True, params=p, capillary_on_contact=True, **BOX)
    p = simulate.resolve_params(p, s.radius)

    def slot(st):
        return int(np.argmax((np.asarray(st.pairs.i) == 2) & (np.asarray(st.pairs.j) == 3)))

    k = slot(s)
    assert k == 0 and int(s.pairs.count) == 1
    s = s.replace(pair_history={**s.pair_history, "bridge": s.pair_history["bridge"].at[k].set(1.0)})
    ref = simulate.step(s, p, c)
    assert float(ref.velocity[2, 0]) > 0  # the bridge pulls
    dt_ = s.position.dtype
    moved = s.position.at[0].set(jnp.array([-1.0e-3, 1.0e-3, 0.0], dt_)).at[1].set(jnp.array([-1.0e-3, 1.0e-3 + 2.1 * R0, 0.0], dt_))
    moved = s.replace(position=moved)
    reb = simulate.step(moved, p, c, force_rebuild=jnp.asarray(True))
    assert int(reb.pairs.rebuilds) == int(s.pairs.rebuilds) + 1
    k2 = slot(reb)
    assert k2 == 1 and int(reb.pairs.count) == 2  # the slot moved
    assert float(reb.pair_history["bridge"][k2]) == 1.0 and float(reb.pair_history["bridge"][0]) == 0.0
    np.testing.assert_allclose(np.asarray(reb.velocity[2:]), np.asarray(ref.velocity[2:]), rtol=1e-6, atol=1e-12)
    # ... and through simulate.rebuild_state too.
    rs = simulate.rebuild_state(moved, c)
    assert float(rs.pair_history["bridge"][slot(rs)]) == 1.0
    # The flag matters: without it there is no force at that gap.
    wiped = s.replace(pair_history=jax.tree_util.tree_map(jnp.zeros_like, s.pair_history))
    assert float(simulate.step(wiped, p, c).velocity[2, 0]) == 0.0


# ---------------------------------------------------------------- 3. sphere-plane bridges

def _hanging(gap, g_acc, *, walls_on=True, law="lsdyna", on_contact=False):
    """A grain under a horizontal plate at z = 0 (normal -z, grain below), gravity g_acc [m/s^2] down."""
    p = make_params(gravity=(0.0, 0.0, -g_acc), VOL=0.16)
    walls = make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, -1))])
    s, c = make_state([[0, 0, -R0 - gap]], [R0], walls=walls, capillary=True, params=p, capillary_walls=walls_on,
                      capillary_law=law, capillary_on_contact=on_contact, box_lo=(-2e-3,) * 3, box_hi=(2e-3, 2e-3, 1e-3))
    return s, c, simulate.resolve_params(p, s.radius)


def _mass():
    return 2650.0 * 4 / 3 * math.pi * R0**3


def _f0_wall():
    return 4 * math.pi * R0 * G * math.cos(TH)  # 2 pi (2 r) gamma cos(theta) = 1.2476e-4 N


def test_wall_force_hand_values_and_zero_beyond_dcrit():
    V = 4 / 3 * math.pi * R0**3 * 0.16 / 10
    dcw = (1 + TH / 2) * V ** (1 / 3)  # 9.864e-5 m, below the pair range 1.2428e-4 m
    assert float(cap.wall_rupture_distance(R0, 0.16, TH)) == pytest.approx(dcw, rel=1e-6)
    assert _f0_wall() == pytest.approx(1.2476e-4, rel=1e-4)
    for frac in (0.0, 0.3, 0.99, 1.01):
        gap = frac * dcw
        s, c, p = _hanging(gap, 0.0)
        assert int(s.pairs.wall_count) == 1  # the wall candidate list reaches d_crit
        fz = float(compute_forces(s, p, c, p.dt).force[0, 2])
        want = 0.0 if frac > 1 else _f0_wall() * (1 - gap / math.sqrt(gap * gap + 2 * V / (math.pi * 2 * R0)))
        assert fz == pytest.approx(want, rel=1e-4, abs=0.0)  # +z: towards the plate
        fr = float(cap.capillary_force_wall(jnp.float32(gap), R0, surface_tension=G, contact_angle=TH, vol=0.16,
                                            law="rabinovich"))
        assert fr == pytest.approx(_rab_rv(gap, 2 * R0, V, TH) if frac <= 1 else 0.0, rel=3e-4)
    s, c, p = _hanging(0.3 * dcw, 0.0, walls_on=False)
    assert float(compute_forces(s, p, c, p.dt).force[0, 2]) == 0.0  # default: no wall bridges


@pytest.mark.parametrize("ratio,held", [(0.5, True), (2.0, False)])
def test_grain_hanging_under_plate(ratio, held):
    g_acc = ratio * _f0_wall() / _mass()  # m g = ratio * F0_wall
    s, c, p = _hanging(0.0, g_acc)
    out = simulate.rollout(s, p, c, 3000)
    gap = -float(out.position[0, 2]) - R0
    dcw = float(cap.wall_rupture_distance(R0, 0.16, TH))
    if held:
        assert abs(gap) < 1e-3 * R0 and abs(float(out.velocity[0, 2])) < 1e-3
    else:
        assert gap > dcw
        fz = float(compute_forces(out, p, c, p.dt).force[0, 2])
        assert fz == 0.0  # beyond d_crit: free fall


def test_real_grain_held_by_plate_but_falls_without_wall_bridges():
    s, c, p = _hanging(0.0, 9.81)
    assert float(simulate.rollout(s, p, c, 2000).position[0, 2]) == pytest.approx(-R0, abs=1e-3 * R0)
    s, c, p = _hanging(0.0, 9.81, walls_on=False)
    assert float(simulate.rollout(s, p, c, 2000).velocity[0, 2]) < 0


def test_wall_bridge_on_contact():
    dcw = float(cap.wall_rupture_distance(R0, 0.16, TH))
    s, c, p = _hanging(0.5 * dcw, 0.0, on_contact=True)
    fr = compute_forces(s, p, c, p.dt)
    assert float(fr.force[0, 2]) == 0.0  # never touched the plate
    t, _, _ = _hanging(-1e-7, 0.0, on_contact=True)
    fr = compute_forces(t, p, c, p.dt)
    assert float(fr.wall_history["bridge"][0]) == 1.0
    fr2 = compute_forces(s.replace(wall_history=fr.wall_history), p, c, p.dt)
    assert float(fr2.force[0, 2]) > 0 and float(fr2.wall_history["bridge"][0]) == 1.0


# ---------------------------------------------------------------- switches and errors

def test_defaults_keep_lsdyna_distance_only_no_walls():
    spec = make_state([[0, 0, 0]], [R0])[1].neighbors
    c = Config(neighbors=spec)
    assert (c.capillary_law, c.capillary_on_contact, c.capillary_walls) == ("lsdyna", False, False)


@pytest.mark.parametrize("kw,field", [(dict(capillary_law="rabinovich"), "capillary_law"),
                                      (dict(capillary_on_contact=True), "capillary_on_contact"),
                                      (dict(capillary_walls=True), "capillary_walls")])
def test_options_need_capillary(kw, field):
    with pytest.raises(ValueError, match=field):
        make_state([[0, 0, 0]], [R0], **kw)


def test_unknown_law_refused():
    with pytest.raises(ValueError, match="capillary_law"):
        make_state([[0, 0, 0]], [R0], capillary=True, capillary_law="washino")
    with pytest.raises(ValueError, match="capillary_law"):
        cap.capillary_force_wall(0.0, R0, surface_tension=G, contact_angle=TH, vol=0.16, law="willett")
