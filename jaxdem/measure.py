"""Measurements on particle positions (pure numpy functions, testable on synthetic piles).

docs/physics.md §9: pile height at the centre, the radial surface profile (highest particle
top per radial bin, all azimuths) and the angle of repose as a flank fit of that profile.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["surface_tops", "pile_height", "radial_profile", "angle_of_repose", "equal_volume_cone_angle",
           "footprint_radius", "soft_footprint_radius", "profile_exponent",
           "coordination_number",
           "capillary_binding_energy",
           "packing_fraction_cylinder", "column_height"]


def surface_tops(position, radius, active=None):
    """Top of every grain z + r [m] and its radial distance from the z axis [m]."""
    x = np.asarray(position, float)
    r = np.asarray(radius, float)
    keep = np.ones(len(r), bool) if active is None else np.asarray(active, bool)
    return np.hypot(x[keep, 0], x[keep, 1]), x[keep, 2] + r[keep]


def pile_height(position, radius, active=None, centre_radius: float = 1.0e-3, top_k: int = 5) -> float:
    """Pile height at the centre [m]: mean of the `top_k` highest grain tops within `centre_radius` [m]."""
    rho, top = surface_tops(position, radius, active)
    sel = np.sort(top[rho <= centre_radius])[::-1]
    if sel.size == 0:
        return 0.0
    return float(np.mean(sel[: max(1, top_k)]))


def contiguous_height(position, radius, active=None, centre_radius: float = 1.0e-3, gap: float | None = None) -> float:
    """Top [m] of the stack of grains within `centre_radius` [m] of the z axis that reaches down to
    the plate z = 0 without a vertical gap wider than `gap` [m] (default: the smallest grain
    diameter). Grains above such a gap (a cluster in flight after an impact) do not count, so
    this is the pile height while material is still airborne. A pile at rest usually gives the
    highest top at the centre, but a bonded dome over a cavity gives 0 (measured: the wet reduced
    plug dropped from 5 cm rests with its centre 0.3-0.8 mm above the plate): at rest, use
    `pile_height`.
    """
    x = np.asarray(position, float)
    r = np.asarray(radius, float)
    act = np.ones(len(r), bool) if active is None else np.asarray(active, bool)
    sel = act & (np.hypot(x[:, 0], x[:, 1]) <= centre_radius)
    if not np.any(sel):
        return 0.0
    bottom, top = x[sel, 2] - r[sel], x[sel, 2] + r[sel]
    g = 2.0 * float(r[act].min()) if gap is None else float(gap)
    order = np.argsort(bottom)
    b, t = bottom[order], top[order]
    reach = np.maximum.accumulate(t)  # highest top of the grains below and including each one
    below = np.concatenate([[0.0], reach[:-1]])
    gaps = np.nonzero(b > below + g)[0]
    k = gaps[0] if gaps.size else len(b)
    return float(reach[k - 1]) if k > 0 else 0.0


def radial_profile(position, radius, active=None, bin_width: float = 0.5e-3, r_max: float | None = None):
    """Highest grain top per radial bin [m]. Returns (bin centres [m], heights [m]; NaN = empty bin)."""
    rho, top = surface_tops(position, radius, active)
    if r_max is None:
        r_max = float(rho.max()) + bin_width if rho.size else bin_width
    edges = np.arange(0.0, r_max + bin_width, bin_width)
    idx = np.digitize(rho, edges) - 1
    h = np.full(len(edges) - 1, np.nan)
    ok = (idx >= 0) & (idx < len(h))
    np.fmax.at(h, idx[ok], top[ok])
    return 0.5 * (edges[1:] + edges[:-1]), h


def angle_of_repose(centres, heights, lo: float = 0.2, hi: float = 0.8, min_height: float = 0.0):
    """Flank slope of a radial profile [deg] and the window used.

    The flank is the part of the profile between `lo` and `hi` times the top height (excluding
    the flat top and the toe, docs/physics.md §9) and at least `min_height` [m] high; a least-squares
    line through those bins gives the slope. `min_height` of about a grain diameter drops the
    monolayer apron a spread pile leaves (one grain thick, so no slope: on a low pile 0.2 of the
    top is below one grain and that apron would flatten the fit). Returns (angle [deg],
    (r_from [m], r_to [m])).
    """
    c = np.asarray(centres, float)
    h = np.asarray(heights, float)
    ok = np.isfinite(h)
    c, h = c[ok], h[ok]
    if c.size < 2:
        return float("nan"), (float("nan"), float("nan"))
    top = float(h.max())
    # The flank starts where the profile last leaves the top band, outward of the peak.
    peak = int(np.argmax(h))
    sel = np.zeros_like(h, bool)
    sel[peak:] = (h[peak:] <= hi * top) & (h[peak:] >= max(lo * top, min_height))
    if sel.sum() < 2:
        return float("nan"), (float("nan"), float("nan"))
    slope, _ = np.polyfit(c[sel], h[sel], 1)
    return float(math.degrees(math.atan(-slope))), (float(c[sel].min()), float(c[sel].max()))


def equal_volume_cone_angle(height, volume):
    """Flank angle [deg] of the cone of height `height` [m] that holds `volume` [m3]:
    tan(a) = sqrt(pi H^3 / (3 V)), from V = pi H^3 / (3 tan^2 a). Array-friendly.

    A slump pile is a mass balance: with the tube's fill volume (bulk) and a conical shape, H
    fixes the angle, so (H, angle) then carry one number, not two. docs/physics.md §9: the paper's
    7.0 mm over the 14 x 8 mm tube's 1231.5 mm3 is a 28.4 deg cone, not 21.3 deg.
    """
    h = np.asarray(height, float)
    v = np.asarray(volume, float)
    if np.any(h < 0) or np.any(v <= 0):
        raise ValueError(f"equal_volume_cone_angle: height {height} [m] must be >= 0 and volume {volume} [m3] > 0")
    out = np.degrees(np.arctan(np.sqrt(np.pi * h**3 / (3.0 * v))))
    return float(out) if out.ndim == 0 else out


def footprint_radius(position, radius, active=None, fraction: float = 0.99) -> float:
    """Radius [m] about the z axis of the smallest circle that holds `fraction` [-] of the grains'
    volume, each grain counted at its outer edge (radial distance of the centre + radius [m]).

    The base of a pile without the few grains that bounce far (a fraction below 1). With the
    pile height H it gives the base angle atan(H / R), the angle a photograph gives when the angle
    of repose is read from the pile's height and its base: the reading the slump calibration compares
    (docs/physics.md §9 says why; the scenarios' angle of repose is the flank fit).
    """
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"footprint_radius: 'fraction' = {fraction} [-] must be in (0, 1]")
    x = np.asarray(position, float)
    r = np.asarray(radius, float)
    keep = np.ones(len(r), bool) if active is None else np.asarray(active, bool)
    if not np.any(keep):
        return 0.0
    edge = np.hypot(x[keep, 0], x[keep, 1]) + r[keep]
    order = np.argsort(edge)
    w = np.cumsum(r[keep][order] ** 3)
    k = int(np.searchsorted(w, fraction * w[-1] * (1.0 - 1e-12)))
    return float(edge[order][min(k, len(edge) - 1)])


def profile_exponent(height, footprint, volume):
    """Exponent n [-] of the axisymmetric profile h(r) = H (1 - r / R)^n of height `height` [m] and
    base radius `footprint` [m] that holds `volume` [m3]: from V = 2 pi H R^2 / ((n + 1)(n + 2)),
    n = (sqrt(1 + 4 k) - 3) / 2 with k = 2 pi H R^2 / V. Array-friendly.

    n = 1 is the cone, n > 1 a concave pile (steep core, long thin apron), n < 1 a convex or
    flat-topped one (n = 0: a cylinder). With the tube's fill volume it says which shape a pile
    of given H and base needs: the paper's 7.0 mm read as atan(H / R) = 21.3 deg (R = 17.95 mm)
    needs n = 1.93 from the 14 x 8 mm tube's 1231.5 mm3.
    """
    h = np.asarray(height, float)
    rr = np.asarray(footprint, float)
    v = np.asarray(volume, float)
    if np.any(h < 0) or np.any(rr < 0) or np.any(v <= 0):
        raise ValueError(f"profile_exponent: height {height} [m] and footprint {footprint} [m] must be >= 0, "
                         f"volume {volume} [m3] > 0")
    k = 2.0 * np.pi * h * rr**2 / v
    out = 0.5 * (np.sqrt(1.0 + 4.0 * k) - 3.0)
    return float(out) if out.ndim == 0 else out


def _listed_pairs(position, radius, pairs_i, pairs_j, active=None):
    """(positions, radii, i, j) as float64 / index arrays, padding (index >= N) and, with `active`,
    pairs with an inactive grain dropped."""
    x = np.asarray(position, float)
    r = np.asarray(radius, float)
    i = np.asarray(pairs_i)
    j = np.asarray(pairs_j)
    n = len(r)
    ok = (i < n) & (j < n)
    if active is not None:
        act = np.asarray(active, bool)
        ok[ok] = act[i[ok]] & act[j[ok]]
    return x, r, i[ok], j[ok]


def coordination_number(position, radius, pairs_i, pairs_j, active=None) -> float:
    """Mean number of touching neighbours per grain (overlap > 0), from a pair list."""
    x, r, i, j = _listed_pairs(position, radius, pairs_i, pairs_j)
    n = len(r)
    touching = np.linalg.norm(x[i] - x[j], axis=1) < r[i] + r[j]
    counts = np.bincount(np.concatenate([i[touching], j[touching]]), minlength=n)
    keep = np.ones(n, bool) if active is None else np.asarray(active, bool)
    return float(counts[keep].mean()) if keep.any() else 0.0


def max_overlap_ratio(position, radius, pairs_i, pairs_j, active=None) -> float:
    """Largest grain-grain overlap over the smaller radius [-] (0 if nothing touches), from a pair
    list (padding >= N ignored; a state's list holds every touching pair unless it overflowed).
    Args: positions [m] (N, 3), radii [m] (N,), pair indices, optional active mask."""
    x, r, i, j = _listed_pairs(position, radius, pairs_i, pairs_j, active)
    d = r[i] + r[j] - np.linalg.norm(x[i] - x[j], axis=1)
    return float(np.max(d / np.minimum(r[i], r[j]), initial=0.0))


def capillary_binding_energy(position, radius, pairs_i, pairs_j, *, surface_tension, contact_angle, vol,
                             active=None) -> float:
    """Total work [J] to pull every grain-grain capillary bridge of a packing to rupture.

    The sum of `contact.capillary_work` (eq. 11 integrated from each pair's gap to d_crit) over a
    pair list that covers the rupture distance (a wet state's list does: the neighbour range
    includes d_crit); pairs beyond d_crit add nothing. Grain-plate bridges are not counted.
    Divided by a kinetic energy it says whether eqs. (11)-(13) can hold the packing together
    (results/capillary_range). Args: positions [m] (N, 3), radii [m] (N,), pair indices (padding
    >= N ignored), surface tension [N/m], contact angle [rad], VOL [-], optional active mask.
    """
    from .contact.capillary import capillary_work

    x, r, i, j = _listed_pairs(position, radius, pairs_i, pairs_j, active)
    gap = np.linalg.norm(x[i] - x[j], axis=1) - r[i] - r[j]
    w = capillary_work(gap, r[i], r[j], surface_tension=float(surface_tension), contact_angle=float(contact_angle),
                       vol=float(vol))
    return float(np.sum(np.asarray(w, float)))


def column_height(position, radius, active=None, top_fraction: float = 0.02) -> float:
    """Height of a column's free surface [m]: mean top of the highest `top_fraction` of grains."""
    _, top = surface_tops(position, radius, active)
    k = max(1, int(round(top_fraction * top.size)))
    return float(np.mean(np.sort(top)[-k:]))


def packing_fraction_cylinder(position, radius, cyl_radius: float, z_lo: float, z_hi: float, active=None) -> float:
    """Solid fraction of grains whose centres lie in a cylinder slab (radius [m], z range [m])."""
    x = np.asarray(position, float)
    r = np.asarray(radius, float)
    keep = np.ones(len(r), bool) if active is None else np.asarray(active, bool)
    sel = keep & (x[:, 2] >= z_lo) & (x[:, 2] <= z_hi) & (np.hypot(x[:, 0], x[:, 1]) <= cyl_radius)
    vol = np.sum(4.0 / 3.0 * np.pi * r[sel] ** 3)
    return float(vol / (np.pi * cyl_radius**2 * (z_hi - z_lo)))


def soft_radial_profile(position, radius, bin_width: float, n_bins: int, temperature: float, edge_softness: float):
    """Differentiable radial surface profile [m] (jax): per bin a soft maximum of grain tops.

    h_b = T log sum_i m_ib exp(top_i / T), with soft bin memberships m_ib (sigmoids of width
    `edge_softness` [m] at the bin edges). `temperature` T [m] sets how close the soft maximum is
    to the hard one (h_b is at most T log(count) above it). Keep `edge_softness` below T /
    tan(steepest slope): a neighbour bin's higher grains must not leak in. Returns (bin centres,
    heights, membership mass per bin; a bin with mass < 1 is treated as empty by the fit).
    """
    import jax
    import jax.numpy as jnp

    x = jnp.asarray(position)
    rho = jnp.sqrt(x[:, 0] ** 2 + x[:, 1] ** 2 + 1e-30)
    top = x[:, 2] + jnp.asarray(radius)
    edges = jnp.arange(n_bins + 1) * bin_width
    # Membership sigma(a) sigma(-b) kept in log space: any floor eps would lift an empty bin to
    # max(top) + T log(eps), and in float32 exp underflows long before top/T stops mattering.
    ls = jax.nn.log_sigmoid
    logm = ls((rho[:, None] - edges[None, :-1]) / edge_softness) + ls(-(rho[:, None] - edges[None, 1:]) / edge_softness)
    h = temperature * jax.scipy.special.logsumexp(top[:, None] / temperature + logm, axis=0)
    mass = jnp.sum(jnp.exp(logm), axis=0)
    h = jnp.where(mass > 1e-3, h, 0.0)
    return 0.5 * (edges[1:] + edges[:-1]), h, mass


def soft_angle_of_repose(centres, heights, mass, lo: float = 0.2, hi: float = 0.8, softness: float = 0.02,
                         min_height: float = 0.0, min_softness: float = 0.005):
    """Differentiable flank angle [deg] (jax): weighted least squares over occupied bins whose
    height lies softly between `lo` and `hi` times the top (`softness`: fraction of the top) and
    above `min_height` [m] (sigmoid width `min_softness` times `min_height`); see
    `angle_of_repose`. The apron has many bins just below `min_height` (its soft heights sit
    T log(count) above its tops), so that cut is sharper than the others: at width 0.02 their
    sigmoid tails alone flattened a test cone from 21 to 5 deg; 0.005 with `min_height` a quarter
    grain above the apron's tops recovers it (tested)."""
    import jax
    import jax.numpy as jnp

    c = jnp.asarray(centres)
    occupied = jax.nn.sigmoid((jnp.asarray(mass) - 1.0) / 0.25)
    h = jnp.asarray(heights) * occupied
    top = jnp.max(h)
    s = softness * top
    w = occupied * jax.nn.sigmoid((hi * top - h) / s) * jax.nn.sigmoid((h - lo * top) / s)
    if min_height > 0:
        # Scaled on min_height, not on the top: the apron lies just below it and has many bins.
        w = w * jax.nn.sigmoid((h - min_height) / (min_softness * min_height))
    wsum = jnp.sum(w)
    cm = jnp.sum(w * c) / wsum
    hm = jnp.sum(w * h) / wsum
    slope = jnp.sum(w * (c - cm) * (h - hm)) / jnp.sum(w * (c - cm) ** 2)
    return jnp.degrees(jnp.arctan(-slope))


def soft_footprint_radius(position, radius, active, fraction: float = 0.99):
    """Differentiable footprint radius [m] (jax): the `fraction` [-] quantile of the grains' outer
    radial edges (centre distance from the z axis + radius [m]) weighted by grain volume, as
    `footprint_radius`, but interpolated linearly between neighbouring edges so that it moves
    continuously with the positions. Inactive grains get no weight. Args: positions [m] (N, 3),
    radii [m] (N,), active (N,)."""
    import jax.numpy as jnp

    x = jnp.asarray(position)
    r = jnp.asarray(radius)
    edge = jnp.sqrt(x[:, 0] ** 2 + x[:, 1] ** 2 + 1e-30) + r
    w = jnp.where(jnp.asarray(active), r**3, 0.0)
    # Inactive grains are moved past every real edge, so they sit at the end of the order with zero weight.
    edge = jnp.where(jnp.asarray(active), edge, jnp.max(edge) + 1.0)
    order = jnp.argsort(edge)
    e, cw = edge[order], jnp.cumsum(w[order])
    # Midpoint rule: grain k's volume is centred on its edge, so the quantile interpolates between edges.
    mid = (cw - 0.5 * w[order]) / cw[-1]
    return jnp.interp(fraction, mid, e)


def soft_pile_height(position, radius, active, centre_radius: float, temperature: float, edge_softness: float):
    """Differentiable pile height [m] (jax): a softmax-weighted mean of the grain tops in a soft
    central disc, weights m_i exp(top_i / T) with m_i = sigmoid((centre_radius - rho_i) / edge).

    With T about a grain radius it averages the few highest central tops, like `pile_height`
    (mean of the top 5). Inactive grains get no weight. Args: positions [m] (N, 3), radii [m]
    (N,), active (N,), `centre_radius` [m], `temperature` [m], `edge_softness` [m]."""
    import jax
    import jax.numpy as jnp

    x = jnp.asarray(position)
    rho = jnp.sqrt(x[:, 0] ** 2 + x[:, 1] ** 2 + 1e-30)
    top = x[:, 2] + jnp.asarray(radius)
    logm = jax.nn.log_sigmoid((centre_radius - rho) / edge_softness) + jnp.where(active, 0.0, -1e4)
    w = jax.nn.softmax(logm + top / temperature)
    return jnp.sum(w * top)


def monolayer_height(radius) -> float:
    """Lowest surface height [m] that is more than one grain thick: 1.25 x the largest grain
    diameter (a monolayer's tops lie at most one diameter up; a quarter grain of margin). Used as
    `angle_of_repose(min_height=...)` to fit the flank above a spread pile's apron."""
    return 1.25 * 2.0 * float(np.max(np.asarray(radius)))


def pile_shape(position, radius, active, height: float, fill_volume: float) -> dict:
    """Shape measures of a pile beside its flank angle: the radius holding 99 % of the grain
    volume (`footprint_radius`) [mm], the angle atan(H / R_base) [deg], and the exponent n of the
    profile H (1 - r/R)^n holding `fill_volume` [m^3] (`profile_exponent`; 1: a cone, > 1: concave).
    `height` [m]: the pile height H."""
    R_foot = footprint_radius(position, radius, active, fraction=0.99)
    return {"footprint_radius_mm": R_foot * 1e3,
            "base_angle_deg": math.degrees(math.atan2(height, R_foot)) if R_foot > 0 else float("nan"),
            "profile_exponent": float(profile_exponent(height, R_foot, fill_volume))}


def splash(position, radius, active) -> dict:
    """A drop test's pile and splash: height at the centre [mm] (top of the 1 mm disc; also the
    contiguous height, which excludes material in flight above a gap), the grain-volume fraction
    by radial band [mm], the grains beyond 10/20/40 mm and the lost grains."""
    x, r, act = np.asarray(position, float), np.asarray(radius, float), np.asarray(active, bool)
    rho = np.hypot(x[:, 0], x[:, 1])
    mass = r**3
    edges_mm = np.array([0, 5, 10, 20, 30, 40, 60, 1e9])
    frac = []
    for lo, hi in zip(edges_mm[:-1], edges_mm[1:]):
        sel = act & (rho * 1e3 >= lo) & (rho * 1e3 < hi)
        frac.append(float(mass[sel].sum() / mass.sum()))
    return {
        "pile_height_mm": pile_height(x, r, act, centre_radius=1.0e-3) * 1e3,
        "pile_height_contiguous_mm": contiguous_height(x, r, act, centre_radius=1.0e-3) * 1e3,
        "ejecta_mass_fraction_by_radius_mm": {f"{int(lo)}-{'inf' if hi > 1e8 else int(hi)}": f for lo, hi, f in
                                              zip(edges_mm[:-1], edges_mm[1:], frac)},
        "grains_beyond_10mm": int(np.sum(act & (rho > 0.01))),
        "grains_beyond_20mm": int(np.sum(act & (rho > 0.02))),
        "grains_beyond_40mm": int(np.sum(act & (rho > 0.04))),
        "lost_particles": int(np.sum(~act)),
    }


def capillary_binding(state, params, impact_speed: float) -> dict:
    """Grain-grain capillary binding of a packing [J] (`capillary_binding_energy` with the bridges
    of `params`) and its ratio to the grains' kinetic energy at `impact_speed` [m/s]."""
    from .contact.mixing import sphere_mass

    act = np.asarray(state.active, bool)
    r = np.asarray(state.radius, float)
    e = capillary_binding_energy(state.position, r, state.pairs.i, state.pairs.j, surface_tension=params.surface_tension,
                                 contact_angle=params.contact_angle, vol=params.VOL, active=act)
    ke = 0.5 * float(np.sum(np.asarray(sphere_mass(r[act], params.density), float))) * impact_speed**2
    return {"capillary_binding_energy_J": e, "capillary_binding_over_impact_kinetic_energy": e / ke}
