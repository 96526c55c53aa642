"""The law table (`jaxdem.contact.laws`): entries, the keyword conveniences, the Params check,
the kernel's reading of it, and a new entry added by registration."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem import pair_kernel as K
from jaxdem.contact import laws as L
from jaxdem.contact.geometry import sphere_sphere
from jaxdem.contact.mixing import mix_particle_particle
from jaxdem.contact.model import evaluate, zero_history
from jaxdem.params import make_params
from jaxdem.state import Config, make_state
from jaxdem.walls import make_walls

R = 1e-4
ONE = ([[0.0, 0.0, 0.0]], [R])


def _spec():
    return make_state(*ONE)[1].neighbors


def test_default_table_and_registries():
    t = L.Laws()
    assert t.slots() == dict(normal="linear", tangential="coulomb", rolling="spring", rolling_wall="fricd",
                             wall_sliding="frics", capillary="none", capillary_wall="none")
    assert set(L.REGISTRIES) == set(t.slots())
    for slot, reg in L.REGISTRIES.items():
        assert t.slots()[slot] in reg
    assert hash(t) == hash(L.Laws()) and t == L.as_laws({})
    # Which Params field feeds which slot.
    f = t.fields()
    assert f["rolling"] == ("fricr", "rdamp") and f["rolling_wall"] == ("fricd",) and f["capillary"] == ()
    assert f["wall_sliding"] == ("frics",) and f["tangential"] == ("SHEARK", "TDAMP", "fric")
    assert L.Laws(rolling_wall="same").fields()["rolling_wall"] == ()
    assert L.Laws(rolling="none").fields()["rolling_wall"] == ()  # no rolling: no wall coefficient read
    assert L.Laws(rolling_wall="same", wall_sliding="static_dynamic").fields()["wall_sliding"] == ("frics", "fricd")
    assert L.Laws(rolling="spring_lever", rolling_wall="own").fields()["rolling"] == ("rolling_lever", "rdamp")
    assert L.Laws(rolling_wall="own").fields()["rolling_wall"] == ("fricr_wall",)


def test_unknown_entries_refused():
    with pytest.raises(ValueError, match="rolling"):
        L.Laws(rolling="viscous")
    with pytest.raises(ValueError, match="slot"):
        L.as_laws({"twisting": "spring"})
    with pytest.raises(ValueError, match="capillary_wall"):
        L.Laws(capillary_wall="sphere_plane")  # wall bridges need a pair capillary law
    with pytest.raises(ValueError, match="fricd as both"):
        L.Laws(wall_sliding="static_dynamic")  # fricd cannot roll and slide at once


@pytest.mark.parametrize("kw,slots", [
    (dict(rolling_law="constant"), dict(rolling="constant")),
    (dict(rolling=False), dict(rolling="none")),
    (dict(capillary=True), dict(capillary="lsdyna")),
    (dict(capillary=True, capillary_law="rabinovich"), dict(capillary="rabinovich")),
    (dict(capillary=True, capillary_on_contact=True), dict(capillary="lsdyna_on_contact")),
    (dict(capillary=True, capillary_law="rabinovich", capillary_on_contact=True, capillary_walls=True),
     dict(capillary="rabinovich_on_contact", capillary_wall="sphere_plane")),
])
def test_keywords_build_the_entries(kw, slots):
    want = L.Laws(**slots)
    assert make_state(*ONE, **kw)[1].laws == want
    assert Config(neighbors=_spec(), **kw).laws == want
    c = make_state(*ONE, laws=slots)[1]
    assert c.laws == want
    # The keyword view reads the table back.
    for k, v in kw.items():
        assert {"rolling": c.rolling, "capillary": c.capillary, "rolling_law": c.rolling_law,
                "capillary_law": c.capillary_law, "capillary_on_contact": c.capillary_on_contact,
                "capillary_walls": c.capillary_walls}[k] == v


def test_replace_keeps_the_table_and_changes_one_entry():
    c = Config(neighbors=_spec(), laws=dict(rolling="spring_lever", rolling_wall="own", capillary="rabinovich"))
    same = dataclasses.replace(c, neighbors=c.neighbors)
    assert same == c and hash(same) == hash(c)
    # rolling_law picks the other torque law with the same lever convention.
    assert dataclasses.replace(c, rolling_law="constant").laws.rolling == "constant_lever"
    assert dataclasses.replace(c, capillary=False).laws.capillary == "none"
    assert dataclasses.replace(c, laws=L.Laws()).laws == L.Laws()


def test_keywords_contradicting_laws_refused():
    with pytest.raises(ValueError, match="contradict"):
        make_state(*ONE, laws=dict(rolling="spring"), rolling_law="constant")
    # Repeating the table is fine.
    assert make_state(*ONE, laws=dict(capillary="lsdyna"), capillary=True)[1].laws.capillary == "lsdyna"


def test_params_are_plain_numbers():
    d = make_params().to_dict()
    assert all(v is not None for k, v in d.items() if k != "dt")
    p = make_params(rolling_lever=None, fricr_wall=float("nan"))  # "not set": the defaults
    assert float(p.rolling_lever) == 0.0 and float(p.fricr_wall) == pytest.approx(0.1)
    # With the run's table, fields it does not read are written as None.
    d = make_params().to_dict(L.Laws())
    assert d["rolling_lever"] is None and d["fricr_wall"] is None and d["fricr"] == pytest.approx(0.1)
    d = make_params(rolling_lever=1e-4).to_dict(L.Laws(rolling="spring_lever"))
    assert d["rolling_lever"] == pytest.approx(1e-4) and d["fricr_wall"] is None


def test_a_field_the_table_does_not_read_is_refused():
    with pytest.raises(ValueError, match="rolling_lever.*spring_lever"):
        make_state(*ONE, params=make_params(rolling_lever=1e-4))
    with pytest.raises(ValueError, match="fricr_wall.*own"):
        make_state(*ONE, params=make_params(fricr_wall=0.3))
    with pytest.raises(ValueError, match="fricd"):
        make_state(*ONE, params=make_params(fricd=0.5), laws=dict(rolling_wall="same"))
    with pytest.raises(ValueError, match="fricd"):
        make_state(*ONE, params=make_params(fricd=0.5), laws=dict(rolling="none"))
    make_state(*ONE, params=make_params(fricd=0.5))
    make_state(*ONE, params=make_params(fricd=0.5), laws=dict(rolling_wall="same", wall_sliding="static_dynamic"))
    make_state(*ONE, params=make_params(rolling_lever=1e-4), laws=dict(rolling="spring_lever"))
    make_state(*ONE, params=make_params(rolling_lever=1e-4), laws=dict(rolling="constant_lever"))
    s, c = make_state(*ONE, params=make_params(fricr_wall=0.3), laws=dict(rolling_wall="own"))
    c.check_params(make_params(fricr_wall=0.3))
    with pytest.raises(ValueError, match="fricr_wall"):
        Config(neighbors=c.neighbors).check_params(make_params(fricr_wall=0.3))
    # float32 defaults pass (the default compared in the field's dtype).
    c.check_params(make_params(jnp.float32))


def test_kernel_reads_the_table():
    spec = _spec()
    walls = make_walls(planes=[dict(point=(0, 0, -1), normal=(0, 0, 1))])
    tri = make_walls(triangles=[[[0, 0, -1], [1, 0, -1], [0, 1, -1]]])
    if not K.available():
        pytest.skip(K.unavailable_reason())
    for slots, pair, wall in [({}, True, True), (dict(rolling="spring_lever"), True, True),
                              (dict(rolling_wall="own"), True, True), (dict(rolling_wall="same"), True, True),
                              (dict(rolling_wall="same", wall_sliding="static_dynamic"), True, True),
                              (dict(capillary="lsdyna"), True, True),
                              (dict(rolling="constant"), False, False), (dict(rolling="none"), False, False),
                              (dict(rolling="spring_particle_radius"), False, False),
                              (dict(capillary="rabinovich"), False, False),
                              (dict(capillary="lsdyna_on_contact"), False, False),
                              (dict(capillary="lsdyna", capillary_wall="sphere_plane"), True, False)]:
        c = Config(neighbors=spec, laws=slots)
        assert K.supported(c) is pair, slots
        assert K.supported_walls(c, walls) is wall, slots
        assert not K.supported_walls(c, tri)
    assert not K.supported(Config(neighbors=spec, rotation=False))


def _pair(r1, r2, laws, fricr=0.1, w=50.0, **prm):
    """Two touching spheres, body 1 rolling about y; one evaluate: (mix, torque on 1 [N m], FN [N])."""
    with jax.enable_x64(True):
        f64 = jnp.float64
        p = make_params(f64, fricr=fricr, dt=1e-7, **prm)
        r1a, r2a = jnp.asarray([r1], f64), jnp.asarray([r2], f64)
        d = 0.999 * (r1 + r2)
        g = sphere_sphere(jnp.asarray([[d, 0, 0]], f64), jnp.zeros((1, 3), f64), jnp.asarray([[0, w, 0]], f64), r1a,
                          jnp.zeros((1, 3), f64), jnp.zeros((1, 3), f64), jnp.zeros((1, 3), f64), r2a)
        m = lambda r: 4 / 3 * math.pi * r**3 * 2650.0
        mix = mix_particle_particle(r1a, jnp.asarray([m(r1)], f64), r2a, jnp.asarray([m(r2)], f64), p, laws)
        hist = zero_history((1,), f64)
        # A stored rolling rotation far beyond the cap: the torque is the cap.
        hist["rolling"] = jnp.asarray([[0.0, 1.0, 0.0]], f64)
        res = evaluate(g, mix, hist, p.dt, laws=laws)
        # The rolling torque alone: the friction force's torque about the centre (lever arm1 to the
        # contact point) removed.
        arm = jnp.asarray([1.0, 0.0, 0.0], f64) * g.arm1[0]
        return mix, np.asarray(res.torque1[0] + jnp.cross(arm, res.force[0])), float(res.fn[0])


def test_particle_radius_entry_against_closed_form():
    """"spring_particle_radius": R_roll = min(r1, r2) (Yade) instead of r1 r2 / (r1 + r2); the
    mobilised cap is fricr min(r1, r2) FN, and k_r = 2.25 Kn fricr^2 min(r1, r2)^2."""
    r1, r2 = 1.0e-4, 1.5e-4
    lt = L.Laws(rolling="spring_particle_radius")
    mix, t, fn = _pair(r1, r2, lt)
    assert float(mix.r_roll[0]) == pytest.approx(r1, rel=1e-15)
    assert float(mix.kr[0]) == pytest.approx(2.25 * float(mix.kn[0]) * 0.1**2 * r1**2, rel=1e-12)
    assert np.linalg.norm(t) == pytest.approx(0.1 * r1 * fn, rel=1e-10)
    mix0, t0, fn0 = _pair(r1, r2, L.Laws())
    assert float(mix0.r_roll[0]) == pytest.approx(r1 * r2 / (r1 + r2), rel=1e-15)
    assert np.linalg.norm(t0) == pytest.approx(0.1 * r1 * r2 / (r1 + r2) * fn0, rel=1e-10)


def test_a_registered_entry_is_one_law_function(monkeypatch):
    """A new rolling option is its law function plus one entry of `ROLLING`: here a viscous
    torque M = -c w with c = mu_r R_roll^2 FN / (1 m/s) written for the test."""
    def viscous(spring, geom, mix, fn, dt, in_contact):
        c = mix.rolling_coefficient * mix.r_roll**2 * fn
        return jnp.where(in_contact[..., None], -c[..., None] * geom.w_roll, 0.0), jnp.zeros_like(spring)

    monkeypatch.setitem(L.ROLLING, "viscous", L.RollingLaw(viscous, "fricr", kind="viscous", fields=("fricr",)))
    lt = L.Laws(rolling="viscous")
    c = Config(neighbors=_spec(), laws=lt)
    assert not K.supported(c)  # the kernel runs only the entries it lists
    r1 = r2 = 1e-4
    mix, t, fn = _pair(r1, r2, lt, w=30.0)
    rr = r1 * r2 / (r1 + r2)
    np.testing.assert_allclose(t, [0.0, -0.1 * rr**2 * fn * 30.0, 0.0], rtol=1e-10, atol=1e-30)


def test_dashpot_outside_the_caps_against_closed_forms():
    """"coulomb_dashpot_outside" / "spring_dashpot_outside" (LIGGGHTS' forms): below the cap both
    laws give spring + dashpot; when only spring + dashpot exceeds the cap, the default caps the sum
    and the LIGGGHTS form keeps it (the dashpot on top of a sticking spring); at a capped spring
    the force is the limit and the spring stores it exactly (the default stores limit + dashpot)."""
    from jaxdem.contact.rolling import rolling_torque, rolling_torque_dashpot_outside
    from jaxdem.contact.tangential import tangential_force, tangential_force_dashpot_outside

    with jax.enable_x64(True):
        f64 = jnp.float64
        n = jnp.asarray([[0.0, 0.0, 1.0]], f64)
        kt, meff, tdamp, mu, fn, dt = 100.0, 1e-6, 0.7, 0.5, 1.0, 1e-6
        dtc = 2 * tdamp * np.sqrt(meff * kt)
        on = jnp.asarray([True])
        args = lambda xi, v: (jnp.asarray([[xi, 0.0, 0.0]], f64), jnp.asarray([[v, 0.0, 0.0]], f64), n,
                              jnp.asarray([fn], f64), kt, meff, tdamp, mu, mu, jnp.zeros(1, f64), dt, on)
        # Below the cap: identical.
        a, b = tangential_force(*args(1e-3, 1e-3)), tangential_force_dashpot_outside(*args(1e-3, 1e-3))
        np.testing.assert_allclose(a[0], b[0], rtol=1e-14)
        # Spring under the cap, spring + dashpot over it: LIGGGHTS carries the sum.
        v = 1.5 * mu * fn / dtc
        xi = 0.2 * mu * fn / kt - v * dt
        fl, xil, _ = tangential_force_dashpot_outside(*args(xi, v))
        fd, _, _ = tangential_force(*args(xi, v))
        assert float(fl[0, 0]) == pytest.approx(-kt * (xi + v * dt) - dtc * v, rel=1e-12)
        assert abs(float(fl[0, 0])) > mu * fn and abs(float(fd[0, 0])) == pytest.approx(mu * fn, rel=1e-12)
        # A capped spring: the force is the limit, the spring stores it.
        fl, xil, slid = tangential_force_dashpot_outside(*args(2 * mu * fn / kt, v))
        assert abs(float(fl[0, 0])) == pytest.approx(mu * fn, rel=1e-12) and float(slid[0]) == 1.0
        assert float(xil[0, 0]) == pytest.approx(mu * fn / kt, rel=1e-12)
        fd, xid, _ = tangential_force(*args(2 * mu * fn / kt, v))
        assert float(xid[0, 0]) == pytest.approx((mu * fn - dtc * v) / kt, rel=1e-12)
        # Rolling: the same structure with kr, the rolling damper and the cap fricr R_roll FN.
        kr, inertia, rdamp, fr, rr = 1e-6, 1e-12, 0.3, 0.1, 1e-4
        cr = 2 * rdamp * np.sqrt(inertia * kr)
        rargs = lambda th, w: (jnp.asarray([[th, 0.0, 0.0]], f64), jnp.asarray([[w, 0.0, 0.0]], f64), n,
                               jnp.asarray([fn], f64), kr, inertia, rdamp, fr, rr, dt, on)
        mmax = fr * rr * fn
        w = 1.5 * mmax / cr
        th = 0.2 * mmax / kr - w * dt
        ml, _ = rolling_torque_dashpot_outside(*rargs(th, w))
        md, _ = rolling_torque(*rargs(th, w))
        assert float(ml[0, 0]) == pytest.approx(-kr * (th + w * dt) - cr * w, rel=1e-12)
        assert abs(float(md[0, 0])) == pytest.approx(mmax, rel=1e-12)
        ml, thl = rolling_torque_dashpot_outside(*rargs(2 * mmax / kr, w))
        assert abs(float(ml[0, 0])) == pytest.approx(mmax, rel=1e-12) and float(thl[0, 0]) == pytest.approx(mmax / kr)
    lt = L.Laws(tangential="coulomb_dashpot_outside", rolling="spring_dashpot_outside")
    assert not K.supported(Config(neighbors=_spec(), laws=lt))  # pure JAX: the kernel lists its entries
