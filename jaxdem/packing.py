"""Specimen generation: size distributions, loose lattice fill, settling under gravity, levelling.

Deterministic for a seed. Sizes follow Flores-Johnson et al. 2016, Table 4, with the fractions
read as number fractions (docs/scenarios.md, slump test).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["SIZE_DISTRIBUTIONS", "sample_radii", "fcc_in_cylinder", "estimate_count", "loose_column"]

# Diameters [m] and number fractions, paper Table 4.
SIZE_DISTRIBUTIONS = {
    "river_sand": (np.array([0.26, 0.36, 0.46]) * 1e-3, np.array([0.36, 0.49, 0.15])),
    "quikrete_1961": (np.array([0.24, 0.3, 0.4, 0.5, 0.6, 0.8]) * 1e-3,
                      np.array([0.07, 0.14, 0.22, 0.15, 0.27, 0.15])),
}


def _distribution(name_or_pair, scale: float = 1.0):
    if isinstance(name_or_pair, str):
        if name_or_pair not in SIZE_DISTRIBUTIONS:
            raise ValueError(f"Unknown size distribution {name_or_pair!r}; known: {sorted(SIZE_DISTRIBUTIONS)}")
        d, f = SIZE_DISTRIBUTIONS[name_or_pair]
    else:
        d, f = (np.asarray(a, float) for a in name_or_pair)
    if d.shape != f.shape or d.ndim != 1 or np.any(d <= 0) or np.any(f < 0) or f.sum() <= 0:
        raise ValueError(f"Size distribution needs positive diameters [m] and non-negative fractions of the same length, got {d}, {f}")
    if not scale > 0:
        raise ValueError(f"Field 'size_scale' = {scale} [-] must be > 0")
    return d * scale, f / f.sum()


def sample_radii(n: int, distribution="river_sand", seed: int = 0, scale: float = 1.0) -> np.ndarray:
    """Radii [m], shape (n,), drawn with the distribution's number fractions (exact counts, shuffled).

    Args:
      n: Number of grains. distribution: name in `SIZE_DISTRIBUTIONS` or (diameters [m], fractions).
      seed: RNG seed. scale: factor on every diameter (coarse-grained test specimens).
    """
    if n < 1:
        raise ValueError(f"Field 'n' = {n} must be >= 1")
    d, f = _distribution(distribution, scale)
    counts = np.floor(f * n).astype(int)
    counts[np.argmax(f)] += n - counts.sum()
    r = np.repeat(d / 2.0, counts)
    rng = np.random.default_rng(seed)
    rng.shuffle(r)
    return r


def mean_volume(distribution="river_sand", scale: float = 1.0) -> float:
    """Number-weighted mean grain volume [m^3]."""
    d, f = _distribution(distribution, scale)
    return float(np.sum(f * np.pi / 6.0 * d**3))


def estimate_count(volume: float, distribution="river_sand", packing_fraction: float = 0.6, scale: float = 1.0) -> int:
    """Grains needed to fill `volume` [m^3] at `packing_fraction` [-]."""
    return int(math.ceil(packing_fraction * volume / mean_volume(distribution, scale)))


def fcc_in_cylinder(n: int, cyl_radius: float, spacing: float, z0: float, margin: float, seed: int = 0,
                    jitter: float = 0.0) -> np.ndarray:
    """The n lowest points of an FCC lattice (nearest-neighbour distance `spacing` [m]) that fit in a
    vertical cylinder of radius `cyl_radius` - `margin` [m] about the z axis, starting at height z0 [m].
    """
    a = spacing * math.sqrt(2.0)  # cubic cell edge of FCC
    rin = cyl_radius - margin
    if rin <= 0:
        raise ValueError(f"Cylinder radius {cyl_radius} [m] is smaller than the grain margin {margin} [m]")
    per_layer = max(1.0, 4.0 * math.pi * rin * rin / a**3 * a)  # points per cubic-cell height
    n_cells_z = int(math.ceil(n / per_layer * 1.3)) + 2
    m = int(math.ceil(rin / a)) + 1
    g = np.arange(-m, m + 1)
    ix, iy, iz = np.meshgrid(g, g, np.arange(n_cells_z), indexing="ij")
    base = np.stack([ix.ravel(), iy.ravel(), iz.ravel()], axis=1).astype(float)
    offs = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    pts = (base[:, None, :] + offs[None]).reshape(-1, 3) * a
    inside = np.hypot(pts[:, 0], pts[:, 1]) <= rin
    pts = pts[inside]
    order = np.lexsort((pts[:, 1], pts[:, 0], pts[:, 2]))
    pts = pts[order]
    if pts.shape[0] < n:
        raise RuntimeError("lattice too small (internal)")
    pts = pts[:n].copy()
    pts[:, 2] += z0
    if jitter > 0:
        rng = np.random.default_rng(seed + 7919)
        pts += rng.uniform(-jitter, jitter, size=pts.shape)
    return pts


def loose_column(n: int, cyl_radius: float, distribution="river_sand", seed: int = 0, scale: float = 1.0,
                 gap: float = 0.02):
    """Initial loose specimen: n grains on an FCC lattice in a cylinder, resting on z = 0.

    Returns (positions [m] (n, 3), radii [m] (n,)). Every grain is clear of its neighbours and of
    the wall by a `gap` fraction of the largest diameter.
    """
    r = sample_radii(n, distribution, seed, scale)
    rmax = float(r.max())
    spacing = 2.0 * rmax * (1.0 + gap)
    x = fcc_in_cylinder(n, cyl_radius, spacing, z0=rmax * (1.0 + gap), margin=rmax * (1.0 + gap), seed=seed,
                        jitter=0.25 * gap * rmax)
    return x, r
