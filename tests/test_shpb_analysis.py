"""SHPB signal analysis on closed-form synthetic signals (docs/physics.md §8)."""

import math
import warnings

import numpy as np
import pytest

from jaxdem import shpb_analysis as sa

E, RHO = 200.0e9, 7850.0  # steel bars [Pa], [kg/m^3]
C0 = math.sqrt(E / RHO)
A_B = math.pi * 0.019**2 / 4.0
L_S = 9.3e-3
A_S = A_B
DUR = 500e-6  # paper pulse: 100 + 300 + 100 us
BARS = dict(bar_youngs_modulus=E, bar_density=RHO, bar_area=A_B, specimen_length=L_S, specimen_area=A_S)


def incident_strain(tau):
    """Paper pulse as bar strain [-] (100 MPa / E = 5e-4), starting at tau = 0."""
    return sa.trapezoid_pulse(tau) / E


def test_bar_wave_speed():
    assert sa.bar_wave_speed(E, RHO) == pytest.approx(5047.5, rel=1e-4)
    with pytest.raises(ValueError, match=r"rho = -1.0 \[kg/m\^3\]"):
        sa.bar_wave_speed(E, -1.0)


def test_trapezoid_values():
    start = 10e-6
    t = start + np.array([-5e-6, 0.0, 50e-6, 100e-6, 250e-6, 400e-6, 450e-6, 500e-6, 600e-6])
    s = sa.trapezoid_pulse(t, start=start)
    np.testing.assert_allclose(s, [0, 0, 50e6, 100e6, 100e6, 100e6, 50e6, 0, 0], atol=1e-3)
    assert isinstance(s, np.ndarray)
    # custom shape: asymmetric trapezoid
    assert sa.trapezoid_pulse(1.5, peak=2.0, rise=1.0, plateau=0.0, fall=4.0) == pytest.approx(1.75)
    with pytest.raises(ValueError, match=r"rise = 0.0 \[s\]"):
        sa.trapezoid_pulse(t, rise=0.0)


def test_trapezoid_under_jit():
    import jax
    import jax.numpy as jnp

    start = 10e-6
    t = np.linspace(0.0, 700e-6, 301)
    f = jax.jit(lambda tt: sa.trapezoid_pulse(tt, start=start))
    out = f(jnp.asarray(t, jnp.float32))
    assert isinstance(out, jax.Array)
    np.testing.assert_allclose(np.asarray(out), sa.trapezoid_pulse(t, start=start), rtol=1e-5, atol=1e-3 * 1e6)
    # the slope on the rise is peak / rise (gradient flows through the clip)
    g = jax.grad(lambda tt: sa.trapezoid_pulse(tt, start=start) / 1e6)(jnp.float32(start + 50e-6))
    assert float(g) == pytest.approx(100.0 / 100e-6, rel=1e-4)


def synthetic(k_back=1.0, n=1001):
    """Constant strain-rate specimen: eps_R = -c throughout, eps_T = k (eps_I + eps_R)."""
    t = np.linspace(0.0, DUR, n)
    c = 1.0e-4
    e_i = incident_strain(t) + 2.0 * c  # keep the specimen loaded from t = 0
    e_r = np.full_like(t, -c)
    e_t = k_back * (e_i + e_r)
    return t, e_i, e_r, e_t, c


def test_analyse_equilibrium_constant_rate():
    t, e_i, e_r, e_t, c = synthetic()
    r = sa.analyse(t, e_i, e_r, e_t, **BARS)
    rate = 2.0 * C0 * c / L_S  # ~108.6 1/s
    np.testing.assert_allclose(r["strain_rate_1wave"], rate, rtol=1e-12)
    np.testing.assert_allclose(r["strain_rate_3wave"], rate, rtol=1e-9)
    np.testing.assert_allclose(r["strain_1wave"], rate * t, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(r["strain_3wave"], rate * t, rtol=1e-9, atol=1e-15)
    expected = E * A_B / A_S * (e_i - c)
    for key in ("stress_1wave", "stress_2wave", "stress_3wave"):
        np.testing.assert_allclose(r[key], expected, rtol=1e-12)
    np.testing.assert_allclose(r["force_front"], E * A_B * (e_i - c), rtol=1e-12)
    np.testing.assert_allclose(r["equilibrium"], 0.0, atol=1e-12)
    # peak: plateau stress 100 MPa + E c, first reached at the end of the rise (t = 100 us)
    s_pk, e_pk = sa.peak(r["stress_3wave"], r["strain_3wave"])
    assert s_pk == pytest.approx(100e6 + E * c, rel=1e-9)
    assert e_pk == pytest.approx(rate * 100e-6, abs=rate * (t[1] - t[0]) * 1.01)  # within one sample


def test_analyse_unbalanced():
    k = 0.8
    t, e_i, e_r, e_t, _ = synthetic(k_back=k)
    r = sa.analyse(t, e_i, e_r, e_t, **BARS)
    np.testing.assert_allclose(r["equilibrium"], 2.0 * (1 - k) / (1 + k), rtol=1e-9)  # 0.2222
    np.testing.assert_allclose(r["stress_1wave"], k * r["stress_2wave"], rtol=1e-12)
    np.testing.assert_allclose(r["stress_3wave"], 0.5 * (1 + k) * r["stress_2wave"], rtol=1e-12)
    # 3-wave rate now sees the missing transmitted strain: (c0/L)(eps_I - eps_R - eps_T)
    np.testing.assert_allclose(r["strain_rate_3wave"], C0 / L_S * (e_i - e_r - e_t), rtol=1e-12)
    curves = sa.stress_strain_curves(r)
    assert set(curves) == {"1-wave", "2-wave", "3-wave"}
    assert curves["2-wave"][0] is r["strain_1wave"] and curves["3-wave"][1] is r["stress_3wave"]


def test_equilibrium_ratio_and_stress_from_force():
    front = np.array([0.0, 1.0, 2.0, 3.0])
    back = np.array([0.0, 1.0, 1.0, 1.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ratio = sa.equilibrium_ratio(front, back)
    assert np.isnan(ratio[0])
    np.testing.assert_allclose(ratio[1:], [0.0, 2 / 3, 1.0])
    assert np.all(np.isnan(sa.equilibrium_ratio(np.zeros(3), np.zeros(3))))
    np.testing.assert_allclose(sa.stress_from_force([2.0, 4.0], 2.0e-4), [1e4, 2e4])
    with pytest.raises(ValueError, match=r"area = 0.0 \[m\^2\]"):
        sa.stress_from_force([1.0], 0.0)
    with pytest.raises(ValueError, match=r"force_back \[N\] has shape"):
        sa.equilibrium_ratio(front, back[:2])


# --------------------------------------------------------------------------- wave separation

D_I, D_T = 1.6, 0.5  # gauge distances [m]: 2 d_I / c0 = 634 us >= 500 us


def reflected_shape(tau):
    """A smooth tensile reflection [-] lasting the pulse duration."""
    x = np.clip(tau / DUR, 0.0, 1.0)
    return -2.0e-4 * np.sin(np.pi * x) ** 2


def transmitted_shape(tau):
    """A smooth compressive transmission [-], delayed by a 20 us specimen transit."""
    x = np.clip((tau - 20e-6) / DUR, 0.0, 1.0)
    return 3.0e-4 * np.sin(np.pi * x) ** 2


def gauges(t1, dt=0.5e-6, t_end=2.0e-3):
    t = np.arange(0.0, t_end, dt)
    t_front = t1 + D_I / C0
    g_i = incident_strain(t - t1) + reflected_shape(t - t1 - 2.0 * D_I / C0)
    g_t = transmitted_shape(t - t_front - D_T / C0)
    return t, g_i, g_t, t_front


KW = dict(c0=C0, incident_gauge_distance=D_I, transmitted_gauge_distance=D_T, pulse_duration=DUR)


def test_separate_waves_recovers_face_pulses():
    t1 = 73.3e-6  # off-grid on purpose
    t, g_i, g_t, t_front = gauges(t1)
    w = sa.separate_waves(t, g_i, g_t, incident_arrival=t1, window=700e-6, **KW)
    tau = w["t"]
    assert tau[0] == 0.0 and tau[-1] == pytest.approx(700e-6)
    assert w["t_front"] == pytest.approx(t_front, rel=1e-12)
    tol = 1e-2 * 5e-4  # 1 % of the incident peak (kinks of the trapezoid, linear interpolation)
    np.testing.assert_allclose(w["eps_I"], incident_strain(tau), atol=tol)
    np.testing.assert_allclose(w["eps_R"], reflected_shape(tau), atol=tol)
    np.testing.assert_allclose(w["eps_T"], transmitted_shape(tau), atol=tol)
    # past 2 d_I / c0 (634 us) the incident gauge sees the reflection: eps_I is masked to zero there
    assert np.all(w["eps_I"][tau >= 2.0 * D_I / C0] == 0.0)
    assert np.any(tau >= 2.0 * D_I / C0)


def test_separate_waves_detects_arrival():
    t1 = 120e-6
    t, g_i, g_t, t_front = gauges(t1)
    w = sa.separate_waves(t, g_i, g_t, **KW)  # window defaults to the pulse duration
    assert w["t"][-1] == pytest.approx(DUR)
    # 1 % threshold on a 100 us rise: at most 1 us + one sample early/late
    assert abs(w["t_front"] - t_front) <= 1.5e-6
    tol = 3e-2 * 5e-4
    np.testing.assert_allclose(w["eps_I"], incident_strain(w["t"]), atol=tol)
    np.testing.assert_allclose(w["eps_R"], reflected_shape(w["t"]), atol=tol)


def test_separate_waves_pipeline_into_analyse():
    t1 = 50e-6
    t, g_i, g_t, _ = gauges(t1)
    w = sa.separate_waves(t, g_i, g_t, incident_arrival=t1, **KW)
    r = sa.analyse(w["t"], w["eps_I"], w["eps_R"], w["eps_T"], **BARS)
    # 1-wave strain = -(2 c0 / L) * integral eps_R; integral of sin^2 over the pulse = DUR / 2
    assert r["strain_1wave"][-1] == pytest.approx(2 * C0 / L_S * 2.0e-4 * DUR / 2, rel=1e-3)


def test_separate_waves_overlap_and_bad_inputs():
    t, g_i, g_t, _ = gauges(50e-6)
    with pytest.raises(ValueError, match=r"incident_gauge_distance = 1.0 \[m\].*overlap"):
        sa.separate_waves(t, g_i, g_t, **{**KW, "incident_gauge_distance": 1.0})
    with pytest.raises(ValueError, match=r"gauge_transmitted \[-\] has shape"):
        sa.separate_waves(t, g_i, g_t[:-3], **KW)
    with pytest.raises(ValueError, match=r"pulse_duration = -1.0 \[s\]"):
        sa.separate_waves(t, g_i, g_t, **{**KW, "pulse_duration": -1.0})
    short = t < 0.7e-3  # record ends before the reflected window
    with pytest.raises(ValueError, match=r"^t \[s\] covers"):
        sa.separate_waves(t[short], g_i[short], g_t[short], incident_arrival=50e-6, **KW)
    with pytest.raises(ValueError, match=r"t \[s\] must be finite and strictly increasing"):
        sa.separate_waves(t[::-1], g_i, g_t, **KW)


def test_analyse_and_peak_bad_inputs():
    t, e_i, e_r, e_t, _ = synthetic(n=11)
    with pytest.raises(ValueError, match=r"specimen_length = -0.0093 \[m\]"):
        sa.analyse(t, e_i, e_r, e_t, **{**BARS, "specimen_length": -L_S})
    with pytest.raises(ValueError, match=r"bar_area = 0.0 \[m\^2\]"):
        sa.analyse(t, e_i, e_r, e_t, **{**BARS, "bar_area": 0.0})
    with pytest.raises(ValueError, match=r"eps_R \[-\] has shape \(10,\), expected \(11,\)"):
        sa.analyse(t, e_i, e_r[:-1], e_t, **BARS)
    with pytest.raises(ValueError, match=r"strain \[-\] has shape"):
        sa.peak(np.ones(4), np.ones(3))
    with pytest.raises(ValueError, match=r"stress \[Pa\] must be 1-D"):
        sa.peak(np.ones((2, 2)), np.ones((2, 2)))


def test_peak_known_curve():
    strain = np.linspace(0.0, 0.1, 1001)
    stress = 5e6 * np.sin(np.pi * strain / 0.08)  # max at strain 0.04
    stress[3] = np.nan
    s, e = sa.peak(stress, strain)
    assert s == pytest.approx(5e6, rel=1e-9)
    assert e == pytest.approx(0.04, abs=1e-12)


def test_pngs(tmp_path):
    t, e_i, e_r, e_t, _ = synthetic(n=101)
    r = sa.analyse(t, e_i, e_r, e_t, **BARS)
    p1 = sa.stress_strain_png(str(tmp_path / "ss.png"), sa.stress_strain_curves(r), title="synthetic")
    p2 = sa.gauge_png(str(tmp_path / "g.png"), t, {"incident": e_i, "reflected": e_r, "transmitted": e_t})
    for p in (p1, p2):
        data = open(p, "rb").read()
        assert len(data) > 1000 and data[:8] == b"\x89PNG\r\n\x1a\n"


def test_specimen_peak_skips_the_first_contact_spike():
    """A curve with a spike at 0.15 % strain (the bar faces meeting the specimen) and the sand's
    peak at 12 %: `peak` finds the spike, `specimen_peak` the sand and reports the spike apart."""
    from jaxdem.shpb_analysis import TRANSIENT_STRAIN, specimen_peak

    e = np.linspace(0.0, 0.2, 2001)
    s = 4.5e6 * np.exp(-(((e - 0.0015) / 0.0004) ** 2)) + 2.4e6 * np.exp(-(((e - 0.12) / 0.05) ** 2))
    assert sa.peak(s, e)[1] == pytest.approx(0.0015, abs=1e-4)
    p = specimen_peak(s, e)
    assert p["strain"] == pytest.approx(0.12, abs=1e-4) and p["stress"] == pytest.approx(2.4e6, rel=1e-3)
    assert p["transient_stress"] == pytest.approx(4.5e6, rel=1e-2) and TRANSIENT_STRAIN == 0.005
    with pytest.raises(ValueError, match="strain >= 0.5"):
        specimen_peak(s[:10], e[:10], min_strain=0.5)
    with pytest.raises(ValueError, match="min_strain"):
        specimen_peak(s, e, min_strain=-1.0)
