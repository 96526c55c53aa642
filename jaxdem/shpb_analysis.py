"""Split Hopkinson pressure bar (SHPB) signal analysis (host-side numpy, pure functions).

docs/physics.md §8; paper section 4.3 (Flores-Johnson et al. 2016, after Kabir et al. 2010).
Standard one-dimensional bar-wave analysis: Gray 2000, "Classic split-Hopkinson pressure bar
testing" (ASM Handbook 8); Chen & Song 2011, "Split Hopkinson (Kolsky) bar", ch. 1-2.

Sign convention (everywhere in this module): compressive strain and stress are positive. The
incident eps_I and transmitted eps_T strains of a compression test are therefore positive; the
reflected strain eps_R is signed (a tensile reflection, i.e. a specimen softer than the bars, is
negative). Forces are compressive-positive axial forces [N]. Gauge signals handed in must follow
the same convention (negate a tension-positive gauge record first).

Only `trapezoid_pulse` also accepts jax arrays (it drives the FEM incident bar inside jit).
"""

from __future__ import annotations

import math
import sys

import numpy as np

__all__ = ["trapezoid_pulse", "bar_wave_speed", "separate_waves", "analyse", "analyse_record", "stress_strain_curves",
           "equilibrium_ratio", "stress_from_force", "peak", "specimen_peak", "TRANSIENT_STRAIN", "stress_strain_png",
           "gauge_png"]

# Paper section 4.3: trapezoidal incident stress pulse.
PAPER_PULSE = dict(peak=100.0e6, rise=100.0e-6, plateau=300.0e-6, fall=100.0e-6)


# ----------------------------------------------------------------------------- validation helpers

def _positive(name: str, value, unit: str) -> float:
    v = float(np.asarray(value, dtype=float))
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} = {v} [{unit}] is invalid: must be finite and > 0")
    return v


def _nonnegative(name: str, value, unit: str) -> float:
    v = float(np.asarray(value, dtype=float))
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"{name} = {v} [{unit}] is invalid: must be finite and >= 0")
    return v


def _time_axis(name: str, t) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"{name} [s] must be 1-D with at least 2 samples, got shape {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0.0):
        raise ValueError(f"{name} [s] must be finite and strictly increasing")
    return t


def _signal(name: str, x, shape: tuple, unit: str, ref: str = "t") -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.shape != shape:
        raise ValueError(f"{name} [{unit}] has shape {x.shape}, expected {shape} (same as {ref})")
    return x


# ----------------------------------------------------------------------------- load and bars

def _array_module(x):
    jax = sys.modules.get("jax")
    if jax is not None and isinstance(x, jax.Array):
        import jax.numpy as jnp

        return jnp
    return np


def trapezoid_pulse(t, peak: float = PAPER_PULSE["peak"], rise: float = PAPER_PULSE["rise"],
                    plateau: float = PAPER_PULSE["plateau"], fall: float = PAPER_PULSE["fall"],
                    start: float = 0.0):
    """Trapezoidal stress pulse [Pa] at times `t` [s] (numpy or jax array, any shape).

    Linear rise from 0 at `start` [s] to `peak` [Pa] over `rise` [s], constant for `plateau` [s],
    linear fall to 0 over `fall` [s], zero outside. Paper section 4.3 defaults: 100 MPa,
    100 us / 300 us / 100 us. A jax `t` gives a jax result (jit- and grad-safe in `t` and `peak`);
    the shape parameters are checked eagerly when they are concrete numbers.
    """
    xp = _array_module(t)
    for name, v in (("rise", rise), ("fall", fall)):
        if isinstance(v, (int, float)):
            _positive(name, v, "s")
    if isinstance(plateau, (int, float)):
        _nonnegative("plateau", plateau, "s")
    t = xp.asarray(t) if xp is not np else np.asarray(t, dtype=float)
    up = xp.clip((t - start) / rise, 0.0, 1.0)
    down = xp.clip((start + rise + plateau + fall - t) / fall, 0.0, 1.0)
    return peak * xp.minimum(up, down)


def bar_wave_speed(E: float, rho: float) -> float:
    """Longitudinal (1-D) bar wave speed c0 = sqrt(E / rho) [m/s]; E [Pa], rho [kg/m^3]."""
    return math.sqrt(_positive("E", E, "Pa") / _positive("rho", rho, "kg/m^3"))


# ----------------------------------------------------------------------------- wave separation

def _first_arrival(t: np.ndarray, g: np.ndarray, threshold: float) -> float:
    """Time [s] of the last sample before |g| first reaches `threshold` * max|g|."""
    a = np.abs(g)
    top = a.max()
    if not top > 0.0:
        raise ValueError("gauge_incident [-] is identically zero: no incident wave to detect")
    i = int(np.argmax(a >= threshold * top))
    return float(t[max(i - 1, 0)]) if i > 0 else float(t[0])


def separate_waves(t, gauge_incident, gauge_transmitted, *, c0: float, incident_gauge_distance: float,
                   transmitted_gauge_distance: float, pulse_duration: float, window: float | None = None,
                   incident_arrival: float | None = None, arrival_threshold: float = 0.01,
                   dt: float | None = None) -> dict:
    """Incident, reflected and transmitted strains [-] at the specimen faces, on one time axis.

    Inputs: `t` [s], shape (T,); `gauge_incident` [-], shape (T,), strain-gauge signal on the
    incident bar `incident_gauge_distance` d_I [m] before the specimen front face;
    `gauge_transmitted` [-], shape (T,), gauge on the transmitted bar `transmitted_gauge_distance`
    d_T [m] after the back face; `c0` [m/s] bar wave speed; `pulse_duration` [s] length of the
    incident pulse (rise + plateau + fall). Compression positive (module docstring).

    The incident front passes the incident gauge at t_a (`incident_arrival` [s]; if None, the
    sample before |gauge_incident| first reaches `arrival_threshold` times its maximum, so a late
    estimate by at most one sample) and reaches the front face at t_f = t_a + d_I / c0. On the
    output axis tau = t - t_f (tau = 0 .. `window` [s], default `pulse_duration`, spacing `dt` [s],
    default the median spacing of `t`) the face signals are (Gray 2000 section "Data reduction"):

        eps_I(tau) = g_I(t_f + tau - d_I/c0)   (incident shifted by +d_I/c0)
        eps_R(tau) = g_I(t_f + tau + d_I/c0)   (reflected shifted by -d_I/c0)
        eps_T(tau) = g_T(t_f + tau + d_T/c0)   (transmitted shifted by -d_T/c0)

    by linear interpolation (np.interp). Separation is by time windows: the incident gauge sees the
    pure incident wave during [t_a, t_a + 2 d_I/c0) and the reflected one afterwards, so
    eps_I is set to 0 for tau >= 2 d_I/c0 (the pulse is over by then). This requires
    2 d_I / c0 >= `pulse_duration`, else ValueError (naming `incident_gauge_distance`); the
    superposed case is not handled. The record must cover the reflected and transmitted windows,
    else ValueError (naming `t`). Later reflections from the bar ends are not detected: choose the
    bar lengths (or `window`) so that none reaches a gauge within the window.

    Returns dict: "t" tau [s] (N,), "eps_I", "eps_R", "eps_T" [-] (N,), "t_front" t_f [s].
    """
    t = _time_axis("t", t)
    g_i = _signal("gauge_incident", gauge_incident, t.shape, "-")
    g_t = _signal("gauge_transmitted", gauge_transmitted, t.shape, "-")
    c0 = _positive("c0", c0, "m/s")
    d_i = _positive("incident_gauge_distance", incident_gauge_distance, "m")
    d_t = _nonnegative("transmitted_gauge_distance", transmitted_gauge_distance, "m")
    dur = _positive("pulse_duration", pulse_duration, "s")
    win = dur if window is None else _positive("window", window, "s")
    step = float(np.median(np.diff(t))) if dt is None else _positive("dt", dt, "s")
    if 2.0 * d_i / c0 < dur:
        raise ValueError(
            f"incident_gauge_distance = {d_i} [m] is too short: incident and reflected waves overlap "
            f"at the gauge (2 d_I / c0 = {2.0 * d_i / c0:.6g} [s] < pulse_duration = {dur:.6g} [s]); "
            f"need d_I >= c0 * pulse_duration / 2 = {c0 * dur / 2.0:.6g} [m]")
    if incident_arrival is None:
        if not 0.0 < arrival_threshold < 1.0:
            raise ValueError(f"arrival_threshold = {arrival_threshold} [-] must lie in (0, 1)")
        t_a = _first_arrival(t, g_i, arrival_threshold)
    else:
        t_a = float(incident_arrival)
    t_f = t_a + d_i / c0
    tau = np.arange(0.0, win + 0.5 * step, step)
    need = max(t_f + win + d_i / c0, t_f + win + d_t / c0)
    if need > t[-1] * (1.0 + 1e-12) + 1e-15 or t_a < t[0]:
        raise ValueError(
            f"t [s] covers [{t[0]:.6g}, {t[-1]:.6g}] but the windows need [{t_a:.6g}, {need:.6g}] "
            f"(incident arrival {t_a:.6g} s, window = {win:.6g} s); record longer or shorten window")
    eps_i = np.interp(t_f + tau - d_i / c0, t, g_i)
    eps_i = np.where(tau < 2.0 * d_i / c0, eps_i, 0.0)
    eps_r = np.interp(t_f + tau + d_i / c0, t, g_i)
    eps_t = np.interp(t_f + tau + d_t / c0, t, g_t)
    return {"t": tau, "eps_I": eps_i, "eps_R": eps_r, "eps_T": eps_t, "t_front": t_f}


# ----------------------------------------------------------------------------- stress and strain

def _cumtrapz(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(x))
    return out


def equilibrium_ratio(force_front, force_back, rel_tol: float = 1e-3):
    """Force-balance indicator [-]: R = 2 (F_front - F_back) / (F_front + F_back) (docs/physics.md §8).

    `force_front`, `force_back` [N] (same shape) are the compressive axial forces on the
    specimen's front (incident) and back (transmitted) faces, e.g. read directly from the
    simulation's interfaces. R = 0 in equilibrium. Where |F_front + F_back| is below `rel_tol`
    times its maximum (no load) R is NaN, without warnings.
    """
    f = np.asarray(force_front, dtype=float)
    b = _signal("force_back", force_back, f.shape, "N", ref="force_front")
    s = f + b
    scale = float(np.max(np.abs(s))) if s.size else 0.0
    ok = np.abs(s) > rel_tol * scale if scale > 0.0 else np.zeros(s.shape, bool)
    return np.where(ok, 2.0 * (f - b) / np.where(ok, s, 1.0), np.nan)


def stress_from_force(force, area: float):
    """Engineering stress [Pa] = force [N] / area [m^2] (compression positive)."""
    return np.asarray(force, dtype=float) / _positive("area", area, "m^2")


def analyse(t, eps_I, eps_R, eps_T, *, bar_youngs_modulus: float, bar_density: float, bar_area: float,
            specimen_length: float, specimen_area: float) -> dict:
    """1-, 2- and 3-wave SHPB reduction of face strains (Gray 2000; Chen & Song 2011 ch. 2).

    Inputs: `t` [s] (T,); `eps_I`, `eps_R`, `eps_T` [-] (T,), face strains as returned by
    `separate_waves` (compression positive, eps_R signed); bar Young's modulus E [Pa], density
    [kg/m^3] (c0 = sqrt(E/rho)), bar cross-section A_b [m^2]; specimen length L_s [m] and
    cross-section A_s [m^2]. Returns a dict of arrays, shape (T,):

    - "t" [s]; "strain_rate_1wave" [1/s] = -2 c0 eps_R / L_s;
      "strain_rate_3wave" [1/s] = (c0 / L_s)(eps_I - eps_R - eps_T);
    - "strain_1wave", "strain_3wave" [-]: cumulative trapezoid integrals of those rates from 0;
    - "force_front" [N] = E A_b (eps_I + eps_R); "force_back" [N] = E A_b eps_T;
    - "stress_1wave" [Pa] = force_back / A_s (back face); "stress_2wave" [Pa] = force_front / A_s
      (front face); "stress_3wave" [Pa] = their mean;
    - "equilibrium" [-] = `equilibrium_ratio(force_front, force_back)` (NaN where unloaded).

    Curve pairing (`stress_strain_curves`): 1-wave = (strain_1wave, stress_1wave), the classic
    Kolsky reduction; 2-wave = (strain_1wave, stress_2wave); 3-wave = (strain_3wave,
    stress_3wave). All three agree only when the specimen is in equilibrium (R ~ 0).
    """
    t = _time_axis("t", t)
    e_i = _signal("eps_I", eps_I, t.shape, "-")
    e_r = _signal("eps_R", eps_R, t.shape, "-")
    e_t = _signal("eps_T", eps_T, t.shape, "-")
    E = _positive("bar_youngs_modulus", bar_youngs_modulus, "Pa")
    rho = _positive("bar_density", bar_density, "kg/m^3")
    a_b = _positive("bar_area", bar_area, "m^2")
    L = _positive("specimen_length", specimen_length, "m")
    a_s = _positive("specimen_area", specimen_area, "m^2")
    c0 = math.sqrt(E / rho)
    rate1 = -2.0 * c0 * e_r / L
    rate3 = (c0 / L) * (e_i - e_r - e_t)
    f_front = E * a_b * (e_i + e_r)
    f_back = E * a_b * e_t
    s1 = f_back / a_s
    s2 = f_front / a_s
    return {
        "t": t,
        "strain_rate_1wave": rate1, "strain_rate_3wave": rate3,
        "strain_1wave": _cumtrapz(rate1, t), "strain_3wave": _cumtrapz(rate3, t),
        "stress_1wave": s1, "stress_2wave": s2, "stress_3wave": 0.5 * (s1 + s2),
        "force_front": f_front, "force_back": f_back,
        "equilibrium": equilibrium_ratio(f_front, f_back),
    }


def stress_strain_curves(result: dict) -> dict:
    """{label: (strain [-], stress [Pa])} for the 1-, 2- and 3-wave curves of an `analyse` result."""
    return {"1-wave": (result["strain_1wave"], result["stress_1wave"]),
            "2-wave": (result["strain_1wave"], result["stress_2wave"]),
            "3-wave": (result["strain_3wave"], result["stress_3wave"])}


def peak(stress, strain) -> tuple[float, float]:
    """(peak stress [Pa], strain at the peak [-]) of a stress-strain curve; NaNs are ignored."""
    s = np.asarray(stress, dtype=float)
    if s.ndim != 1 or s.size == 0:
        raise ValueError(f"stress [Pa] must be 1-D and non-empty, got shape {s.shape}")
    e = _signal("strain", strain, s.shape, "-", ref="stress")
    if not np.any(np.isfinite(s)):
        raise ValueError("stress [Pa] has no finite value")
    i = int(np.nanargmax(s))
    return float(s[i]), float(e[i])


#: Strain [-] below which a stress-strain curve is the bar faces' first-contact transient, not the
#: specimen: the 2- and 3-wave estimates carry a spike there (at 0.13-0.16 % strain in every stored
#: case, the same for every friction and saturation), while the sand's peak lies at 10-20 %.
TRANSIENT_STRAIN = 0.005


def specimen_peak(stress, strain, min_strain: float = TRANSIENT_STRAIN) -> dict:
    """The specimen's peak of a stress-strain curve, not the first-contact spike.

    Args:
      stress: Stress [Pa], shape (T,). strain: Engineering strain [-], shape (T,).
      min_strain: Strain [-] from which the curve is the specimen's (default `TRANSIENT_STRAIN`).

    Returns:
      {"stress": peak stress [Pa] over strain >= min_strain, "strain": its strain [-],
       "transient_stress": the largest stress [Pa] below min_strain (NaN if none)}. Raises
      ValueError if no finite stress lies at strain >= min_strain.
    """
    s = np.asarray(stress, dtype=float)
    if s.ndim != 1 or s.size == 0:
        raise ValueError(f"stress [Pa] must be 1-D and non-empty, got shape {s.shape}")
    e = _signal("strain", strain, s.shape, "-", ref="stress")
    if not (math.isfinite(min_strain) and min_strain >= 0):
        raise ValueError(f"min_strain = {min_strain} [-] must be >= 0")
    late = np.isfinite(s) & np.isfinite(e) & (e >= min_strain)
    if not np.any(late):
        raise ValueError(f"no finite stress at strain >= {min_strain} [-] (largest strain {np.nanmax(e):.4g})")
    i = int(np.flatnonzero(late)[np.argmax(s[late])])
    early = np.isfinite(s) & np.isfinite(e) & (e < min_strain)
    return {"stress": float(s[i]), "strain": float(e[i]),
            "transient_stress": float(np.max(s[early])) if np.any(early) else float("nan")}


# ----------------------------------------------------------------------------- pictures

def _figure(**kwargs):
    """(figure, axes) drawn off screen: a `matplotlib.figure.Figure` that pyplot does not know (the
    global backend and a notebook's inline figures stay as they are)."""
    from matplotlib.figure import Figure

    fig = Figure(**kwargs)
    return fig, fig.subplots()


def stress_strain_png(path: str, curves: dict, title: str = "") -> str:
    """Stress-strain plot like paper Fig. 10 as PNG: `curves` maps label -> (strain [-],
    stress [Pa]); drawn as strain [%] vs stress [MPa]. Returns `path`."""
    fig, ax = _figure(figsize=(6, 4.5), dpi=120)
    for label, (strain, stress) in curves.items():
        ax.plot(100.0 * np.asarray(strain, float), 1e-6 * np.asarray(stress, float), label=str(label))
    ax.set_xlabel("strain [%]")
    ax.set_ylabel("stress [MPa]")
    ax.set_xlim(left=0.0)
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    if curves:
        ax.legend()
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    return path


def gauge_png(path: str, t, signals: dict, title: str = "") -> str:
    """Strain-gauge signals as PNG: `t` [s] (T,), `signals` maps label -> strain [-] (T,); drawn
    as time [us] vs microstrain (compression positive). Returns `path`."""
    t = _time_axis("t", t)
    fig, ax = _figure(figsize=(7, 4), dpi=120)
    for label, sig in signals.items():
        ax.plot(1e6 * t, 1e6 * _signal(f"signals[{label!r}]", sig, t.shape, "-"), label=str(label))
    ax.set_xlabel("time [us]")
    ax.set_ylabel("strain [1e-6] (compression +)")
    ax.grid(alpha=0.3)
    if signals:
        ax.legend()
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    return path


def analyse_record(t, signals: dict, *, c0: float, bar_youngs_modulus: float, bar_density: float,
                   incident_bar_length: float, incident_gauge_distance: float, transmitted_gauge_distance: float,
                   pulse_duration: float, specimen_length: float, specimen_radius: float,
                   min_strain: float = TRANSIENT_STRAIN) -> dict:
    """The whole analysis of one recorded test: waves separated at the gauges, the 1-, 2- and
    3-wave curves (`analyse`) and the direct one (bar-face forces and displacements), their
    peaks (overall, and the specimen's from `min_strain` [-] on, `specimen_peak`), and the mean
    |equilibrium ratio| while loaded (the faces' mean stress above 20 % of its peak).

    Args:
      t: Times [s], shape (n,). signals: gauge_incident, gauge_transmitted [-] (compression
        positive), force_front_N, force_back_N [N], u_front_m, u_back_m [m], each shape (n,).
      c0: Bar wave speed [m/s]. bar_youngs_modulus [Pa], bar_density [kg/m^3] of the bars.
      incident_bar_length, incident_gauge_distance, transmitted_gauge_distance,
      specimen_length, specimen_radius: [m] (bars and specimen of one diameter).
      pulse_duration: Incident pulse length [s].
    Returns {"curves": {name: (strain, stress [Pa])}, "peaks": {name: (stress [Pa], strain)},
      "specimen_peaks": {name: `specimen_peak` dict, NaN where the curve never reaches
      min_strain}, "equilibrium_mean_abs_loading": [-], "analysis": the `analyse` result}.
    """
    sep = separate_waves(t, signals["gauge_incident"], signals["gauge_transmitted"], c0=c0,
                         incident_gauge_distance=incident_gauge_distance,
                         transmitted_gauge_distance=transmitted_gauge_distance, pulse_duration=pulse_duration,
                         incident_arrival=(incident_bar_length - incident_gauge_distance) / c0)
    area = math.pi * specimen_radius * specimen_radius
    res = analyse(sep["t"], sep["eps_I"], sep["eps_R"], sep["eps_T"], bar_youngs_modulus=bar_youngs_modulus,
                  bar_density=bar_density, bar_area=area, specimen_length=specimen_length, specimen_area=area)
    curves = stress_strain_curves(res)
    front, back = signals["force_front_N"] / area, signals["force_back_N"] / area
    curves["direct (mean of faces)"] = ((signals["u_front_m"] - signals["u_back_m"]) / specimen_length,
                                        0.5 * (front + back))
    peaks = {k: peak(s_, e_) for k, (e_, s_) in curves.items()}
    specimen = {}
    for k, (e_, s_) in curves.items():
        try:
            specimen[k] = specimen_peak(s_, e_, min_strain)
        except ValueError:
            early = np.isfinite(s_)
            specimen[k] = {"stress": float("nan"), "strain": float("nan"),
                           "transient_stress": float(np.max(s_[early])) if early.any() else float("nan")}
    loading = (front + back) > 0.2 * max(1.0, float(np.nanmax(front + back)))
    eq = equilibrium_ratio(signals["force_front_N"], signals["force_back_N"])
    eq_mean = float(np.nanmean(np.abs(eq[loading]))) if loading.any() else float("nan")
    return {"curves": curves, "peaks": peaks, "specimen_peaks": specimen, "equilibrium_mean_abs_loading": eq_mean,
            "analysis": res}
