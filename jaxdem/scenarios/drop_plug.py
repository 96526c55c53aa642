"""The drop test's specimens (Flores-Johnson et al. 2016, section 2.3): the plug settled dry in its
ring on the plate (`prepare_plug`, cached), its porosity and coordination for eqs. (14)-(15)
(`specimen_stats`), and the ring and bare-plate set-ups the phases of `jaxdem.scenarios.drop`
run in.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from .. import checkpoint, measure, packing
from ..experiment import cache_path, cached
from ..simulate import kinetic_energy, resolve_params, run
from ..state import make_state
from ..walls import make_walls

_PLUG_KEYS = ("specimen_diameter", "specimen_height", "dry_density", "size_scale", "n_particles", "prep_time")
_WET_FIELDS = ("VOL", "contact_angle", "surface_tension")


def ring_top(x, r) -> float:
    """Length of the ring and height of its domain [m]: four radii above the highest grain."""
    return float(x[:, 2].max()) + 4 * float(r.max())


def in_ring(sv, dtype, x, r, top=None, **kw):
    """State and config of grains at `x` [m] (n, 3), radii `r` [m] (n,), in the ring on the plate
    (ring length and domain height `top` [m], default `ring_top`)."""
    R, top = 0.5 * sv["specimen_diameter"], ring_top(x, r) if top is None else top
    walls = make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, 1))],
                       cylinders=[dict(base=(0, 0, 0), axis=(0, 0, 1), radius=R, length=top)])
    m = 1.1 * R
    return make_state(x, r, walls=walls, box_lo=(-m, -m, -2 * float(r.max())), box_hi=(m, m, top), dtype=dtype, **kw)


def on_plate(sv, dtype, x, r, top, **kw):
    """State and config of grains at `x` [m] above the bare plate (no ring), domain up to `top` [m]."""
    half = 0.5 * sv["plate_size"]
    walls = make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, 1))])
    return make_state(x, r, walls=walls, box_lo=(-half, -half, -2 * float(r.max())), box_hi=(half, half, top),
                      dtype=dtype, **kw)


def prepare_plug(sv, params, dtype="float32", seed=0, progress=True, cache=True, runner=None, members=1):
    """The plug settled dry in the ring on the plate: a `State`-like namespace (position [m],
    radius [m], pairs.i/j, pair_history, info), cached in $JAXDEM_CACHE by every input it depends
    on (specimen fields, dry physics, seed, dtype; not S, theta or h).

    Dry first: the paper prepares its specimens at a controlled dry density before wetting them;
    poured with bridges on, grains stick at first touch and the plug stays far looser. `runner`: a
    `Run` whose memory check the grain count must pass (for `members` cases)."""
    key = {**{k: sv[k] for k in _PLUG_KEYS}, "seed": seed, "dtype": dtype, "version": 1,
           "params": {k: v for k, v in params.to_dict().items() if k not in _WET_FIELDS}}
    # The settling is long at the paper's E (about 10^6 steps): with the cache on, its state is
    # kept beside the entry after every chunk, and a preparation cut short continues from there.
    partial = cache_path("drop-plug", key)[:-len(".npz")] + ".partial.npz" if cache else None

    def compute():
        R, H = 0.5 * sv["specimen_diameter"], sv["specimen_height"]
        mean_mass = packing.mean_volume("river_sand", sv["size_scale"]) * float(params.density)
        n = sv["n_particles"] or int(round(sv["dry_density"] * math.pi * R * R * H / mean_mass))
        if runner is not None:
            runner.check_memory(n, members)
        x, r = packing.loose_column(n, R, "river_sand", seed=seed, scale=sv["size_scale"])
        top = ring_top(x, r)
        state, config = in_ring(sv, dtype, x, r, top=top)
        p = resolve_params(params, r)
        steps = int(math.ceil(sv["prep_time"] / float(p.dt))) if sv["prep_time"] > 0 else 0
        done = 0
        if partial is not None and os.path.exists(partial):  # named by the key's hash, like the entry
            saved, meta = checkpoint.load(partial)
            state, config = checkpoint.restore_state(state, saved[0], config)
            done = int(meta["steps_done"])
        t0 = time.perf_counter()

        def keep(s):
            os.makedirs(os.path.dirname(partial), exist_ok=True)
            checkpoint.save(partial, [s], {"steps_done": int(s.step)})

        if steps > done:
            state, config, _ = run(state, p, config, steps - done, chunk=5000, progress=progress,
                                   label="drop: plug prep" + (f" (from step {done})" if done else ""),
                                   on_chunk=keep if partial is not None else None)
        info = {"prep_steps": steps, "prep_wall_time_s": time.perf_counter() - t0, "prep_time_step_s": float(p.dt),
                "prep_resumed_from_step": done, "kinetic_energy_after_prep_J": float(kinetic_energy(state, p))}
        return {"position": np.asarray(state.position), "radius": np.asarray(state.radius),
                "pair_i": np.asarray(state.pairs.i), "pair_j": np.asarray(state.pairs.j),
                **{f"hist_{k}": np.asarray(v) for k, v in state.pair_history.items()}}, info

    a, info = cached("drop-plug", key, compute, cache)
    if partial is not None and os.path.exists(partial):
        os.remove(partial)  # the entry holds the settled plug now
    return _plug(a["position"], a["radius"], a["pair_i"], a["pair_j"],
                 {k[5:]: v for k, v in a.items() if k.startswith("hist_")}, info)


def _plug(x, r, i, j, hist, info):
    import types

    return types.SimpleNamespace(position=x, radius=r, n=len(r), pairs=types.SimpleNamespace(i=i, j=j),
                                 pair_history=hist, info=info)


def specimen_stats(plug, sv):
    """The plug's height [mm], porosity, void ratio, coordination (given or measured), mean radius
    [m], volume [m^3], grain count and dry mass [g], for eqs. (14)-(15)."""
    x, r = np.asarray(plug.position, float), np.asarray(plug.radius, float)
    R = 0.5 * sv["specimen_diameter"]
    height = measure.column_height(x, r)
    vol_solid = float(np.sum(4.0 / 3.0 * np.pi * r**3))
    vol_total = math.pi * R * R * height
    porosity = 1.0 - vol_solid / vol_total
    nc_measured = measure.coordination_number(x, r, plug.pairs.i, plug.pairs.j)
    nc = sv["coordination"] or nc_measured
    if nc <= 0:
        raise ValueError("The prepared plug has no contacts (coordination 0): set 'coordination' or a longer 'prep_time'")
    return {"plug_height_mm": height * 1e3, "porosity": porosity, "void_ratio": porosity / (1.0 - porosity),
            "coordination_number": nc, "coordination_number_measured": nc_measured,
            "mean_radius_m": float(r.mean()), "specimen_volume_m3": vol_total, "particle_count": len(r),
            "dry_mass_g": vol_solid * 2650.0 * 1e3}
