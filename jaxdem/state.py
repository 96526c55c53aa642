"""Simulation `State` (traced, changes every step) and `Config` (static, hashable).

`Params` (traced physical values) lives in `jaxdem.params`. The three are never mixed: the step
function is `step(state, params, config)` with `config` static.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import neighbors as _nb
from .contact.laws import Laws, as_laws, check_params
from .contact.model import zero_history
from .walls import Walls, cast_walls, make_walls

__all__ = ["State", "Config", "Status", "make_state", "DTYPES"]


class Status:
    """Status bits set inside jit and checked on the host after each chunk."""

    NEIGHBOR_OVERFLOW = 1
    NONFINITE = 2
    EXCESSIVE_OVERLAP = 4

    @staticmethod
    def describe(bits: int) -> list[str]:
        out = []
        if bits & Status.NEIGHBOR_OVERFLOW:
            out.append("neighbour list overflow")
        if bits & Status.NONFINITE:
            out.append("non-finite position/velocity")
        if bits & Status.EXCESSIVE_OVERLAP:
            out.append("overlap above 20% of a radius (time step too large or contact too soft)")
        return out


@dataclasses.dataclass(frozen=True)
class Config:
    """Static configuration: capacities, the law table, precision (hashable; a change recompiles).

    Attributes:
      neighbors: `jaxdem.neighbors.NeighborSpec` (domain [m], cutoffs [m], capacities).
      rotation: Integrate rotations (False locks them: clean sliding tests).
      dtype: 'float32', 'float64' or 'mixed': float64 positions, velocities and spins (the
        overlap of a resting contact, ~1e-11 m, is below float32's resolution of a coordinate
        of a few mm, 2.4e-10 m) with the contact laws and per-contact history in float32
        (`jaxdem.forces.law_dtype`); 'float64' and 'mixed' need `jaxdem.enable_float64()`.
      laws: The law of every contact slot, `jaxdem.contact.laws.Laws` (the constructor also takes
        a mapping slot -> entry name): normal, tangential, rolling (with its lever convention),
        rolling_wall, capillary, capillary_wall. Default: the paper's laws, no capillary bridges.

    Keyword conveniences of the constructor (and so of `dataclasses.replace`), each building the
    table's entry on top of `laws` (`Laws.with_options`; None keeps it): rolling (bool, the
    rolling slot on/off), rolling_law ("spring" or "constant", the lever convention kept),
    capillary (bool), capillary_law ("lsdyna" or "rabinovich"), capillary_on_contact (bool:
    bridges form on contact and last until rupture), capillary_walls (bool: sphere-plane
    bridges). The read-only properties of the same names give the table's value.
    """

    neighbors: _nb.NeighborSpec
    rotation: bool = True
    dtype: str = "float32"
    laws: Laws = Laws()

    @property
    def rolling(self) -> bool:
        """The rolling slot is on (`Laws.rolling` not 'none')."""
        return self.laws.rolling_on

    @property
    def capillary(self) -> bool:
        """The capillary slot is on (`Laws.capillary` not 'none')."""
        return self.laws.capillary_on

    @property
    def rolling_law(self) -> str:
        """'spring' or 'constant' (`Laws.rolling_law`)."""
        return self.laws.rolling_law

    @property
    def capillary_law(self) -> str:
        """'lsdyna' or 'rabinovich' (`Laws.capillary_law`)."""
        return self.laws.capillary_law

    @property
    def capillary_on_contact(self) -> bool:
        """Bridges form only on contact (`laws.CapillaryLaw.on_contact`)."""
        return self.laws.capillary_on_contact

    @property
    def capillary_walls(self) -> bool:
        """Sphere-plane bridges to walls (`Laws.capillary_wall` 'sphere_plane')."""
        return self.laws.capillary_walls

    def check_params(self, params) -> None:
        """Raise ValueError where `params` and the law table disagree (`contact.laws.check_params`)."""
        check_params(self.laws, params)


_config_fields_init = Config.__init__


def _config_init(self, neighbors, rolling=None, rotation=True, capillary=None, dtype="float32", capillary_law=None,
                 capillary_on_contact=None, capillary_walls=None, rolling_law=None, laws=Laws()):
    table = as_laws(laws).with_options(rolling=rolling, rolling_law=rolling_law, capillary=capillary,
                                       capillary_law=capillary_law, capillary_on_contact=capillary_on_contact,
                                       capillary_walls=capillary_walls)
    _config_fields_init(self, neighbors, rotation, dtype, table)


_config_init.__doc__ = Config.__doc__
Config.__init__ = _config_init


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class State:
    """Everything that changes during a run (all traced).

    Attributes:
      position: Particle centres [m], shape (N, 3).
      velocity: Velocities [m/s], shape (N, 3).
      angular_velocity: Angular velocities [rad/s], shape (N, 3).
      radius: Radii [m], shape (N,).
      active: False for grains that left the domain (frozen, no contacts), shape (N,).
      walls: `Walls` (positions move with their velocities).
      pairs: `PairList` of candidate contacts.
      pair_history: Per-pair history dict, leading shape (capacity,).
      wall_history: Per-(particle, wall) history dict, leading shape (wall capacity,), keyed by
        the entries (pairs.wall_p, pairs.wall_w).
      wall_force: Force of the particles on each wall [N], shape (W, 3) (last step).
      time: Simulated time [s]. step: Step counter. status: `Status` bits.
      external_force: Applied force on each particle [N], (N, 3) (default zero; loads, pulls).
    """

    position: jax.Array
    velocity: jax.Array
    angular_velocity: jax.Array
    radius: jax.Array
    active: jax.Array
    walls: Walls
    pairs: _nb.PairList
    pair_history: dict
    wall_history: dict
    wall_force: jax.Array
    time: jax.Array
    step: jax.Array
    status: jax.Array
    external_force: jax.Array

    @property
    def n(self) -> int:
        return self.position.shape[0]

    def replace(self, **kw: Any) -> "State":
        return dataclasses.replace(self, **kw)


#: Values of `Config.dtype`.
DTYPES = ("float32", "mixed", "float64")


def _dtype(name: str):
    """(state dtype, law and history dtype) of the precision mode `name`."""
    if name not in DTYPES:
        raise ValueError(f"Config field 'dtype' = {name!r} must be one of {DTYPES}")
    if name != "float32" and not jax.config.jax_enable_x64:
        raise ValueError(f"Config field 'dtype' = {name!r} needs jax_enable_x64: call jaxdem.enable_float64() first")
    return (jnp.float32, jnp.float32) if name == "float32" else (jnp.float64, jnp.float32 if name == "mixed" else jnp.float64)


#: Default Verlet skin in units of the largest radius (`make_state`).
SKIN_FACTOR = 0.25


def make_state(position, radius, *, velocity=None, angular_velocity=None, walls: Walls | None = None,
               box_lo=None, box_hi=None, skin: float | None = None, interaction_range: float = 0.0,
               rolling: bool | None = None, rotation: bool = True, capillary: bool | None = None,
               dtype: str = "float32", wall_overlap_tolerance: float = 0.05, params=None,
               capillary_law: str | None = None, capillary_on_contact: bool | None = None,
               capillary_walls: bool | None = None, rolling_law: str | None = None,
               laws=None, wall_skin: float | None = None) -> tuple[State, Config]:
    """Validate inputs eagerly and build the initial `State` and its `Config`.

    Args:
      position: Particle centres [m], (N, 3). radius: radii [m], (N,).
      velocity: [m/s] (N, 3), default 0. angular_velocity: [rad/s] (N, 3), default 0.
      walls: `Walls` (default none).
      box_lo, box_hi: Domain corners [m] (default: the particles' bounding box, padded).
      skin: Verlet skin [m] (default 0.25 r_max).
      wall_skin: Verlet skin of the particle-wall entries [m], >= skin (default: skin); the list
        is rebuilt when a wall moved more than wall_skin/2 (`NeighborSpec.wall_skin`).
      interaction_range: Largest gap at which a law acts [m] (capillary rupture distance).
      laws: The law table, `jaxdem.contact.laws.Laws` or a mapping slot -> entry name (e.g.
        `laws=dict(rolling="spring_lever", capillary="lsdyna")`); default `Laws()`.
      rolling, capillary, rolling_law, capillary_law, capillary_on_contact, capillary_walls:
        keyword conveniences that build the table's entries (`Config`, `Laws.with_options`);
        None keeps the entry of `laws`. With `laws` given they may only repeat it (a
        contradiction raises ValueError). capillary_law, capillary_on_contact and
        capillary_walls need the capillary slot on.
      rotation: Integrate rotations (see `Config`).
      dtype: 'float32' (default), 'mixed' or 'float64' (see `Config`).
      wall_overlap_tolerance: Largest initial particle-wall overlap allowed, as a fraction of the
        particle radius [-].
      params: Optional `Params`: checked against the law table (`contact.laws.check_params`:
        rolling_lever or fricr_wall set under a table that does not read them raises); with a
        capillary entry the interaction range is raised to the largest rupture distance d_crit
        they give (the capillary law declares its range). The pair range also covers the
        sphere-plane bridges (whose volume, of the grain alone, is smaller), and the wall
        candidates reach that range.

    Raises:
      ValueError naming the field, for negative radius, non-finite values, wrong shapes,
      particles starting inside a wall, or an invalid domain.
    """
    dt, law_dt = _dtype(dtype)
    x = np.asarray(position, dtype=float)
    r = np.asarray(radius, dtype=float)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"Field 'position' [m] must have shape (N, 3), got {x.shape}")
    N = x.shape[0]
    if N < 1:
        raise ValueError("Field 'position' [m] must hold at least one particle")
    if r.shape != (N,):
        raise ValueError(f"Field 'radius' [m] must have shape ({N},), got {r.shape}")
    if not np.all(np.isfinite(x)):
        bad = int(np.argwhere(~np.isfinite(x))[0, 0])
        raise ValueError(f"Field 'position' [m] has a non-finite value at particle {bad}: {x[bad].tolist()}")
    if not np.all(np.isfinite(r)) or np.any(r <= 0):
        bad = int(np.argwhere(~(np.isfinite(r) & (r > 0)))[0, 0])
        raise ValueError(f"Field 'radius' [m] must be finite and > 0; particle {bad} has {r[bad]}")
    v = np.zeros_like(x) if velocity is None else np.asarray(velocity, float)
    w = np.zeros_like(x) if angular_velocity is None else np.asarray(angular_velocity, float)
    for name, a in (("velocity", v), ("angular_velocity", w)):
        unit = "m/s" if name == "velocity" else "rad/s"
        if a.shape != (N, 3):
            raise ValueError(f"Field '{name}' [{unit}] must have shape ({N}, 3), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"Field '{name}' [{unit}] has non-finite values")
    if walls is None:
        walls = make_walls(dtype=dt)
    walls = cast_walls(walls, dt)
    rmax = float(r.max())
    if box_lo is None:
        box_lo = tuple((x.min(0) - 4 * rmax).tolist())
    if box_hi is None:
        box_hi = tuple((x.max(0) + 4 * rmax).tolist())
    box_lo = tuple(float(b) for b in box_lo)
    box_hi = tuple(float(b) for b in box_hi)
    if len(box_lo) != 3 or len(box_hi) != 3 or not all(h > l for l, h in zip(box_lo, box_hi)):
        raise ValueError(f"Fields 'box_lo'/'box_hi' [m] must be 3-vectors with hi > lo, got {box_lo}, {box_hi}")
    outside = np.any((x < np.asarray(box_lo)) | (x > np.asarray(box_hi)), axis=1)
    if outside.any():
        k = int(np.argmax(outside))
        raise ValueError(f"Field 'position' [m]: particle {k} at {x[k].tolist()} is outside the domain {box_lo}..{box_hi}")
    if skin is None:
        skin = SKIN_FACTOR * rmax
    if not skin > 0:
        raise ValueError(f"Field 'skin' = {skin} [m] must be > 0")
    if wall_skin is not None and not wall_skin >= skin:
        raise ValueError(f"Field 'wall_skin' = {wall_skin} [m] must be >= skin = {skin} [m]")
    table = as_laws(laws).with_options(rolling=rolling, rolling_law=rolling_law, capillary=capillary,
                                       capillary_law=capillary_law, capillary_on_contact=capillary_on_contact,
                                       capillary_walls=capillary_walls, strict=laws is not None)
    if params is not None:
        check_params(table, params)
    volume_scaled = False
    if table.capillary_on and params is not None:
        from .contact.capillary import capillary_range
        cap = capillary_range(rmax, float(params.VOL), float(params.contact_angle))
        volume_scaled = cap >= float(interaction_range)
        interaction_range = max(float(interaction_range), cap)
    if interaction_range < 0:
        raise ValueError(f"Field 'interaction_range' = {interaction_range} [m] must be >= 0")

    xj = jnp.asarray(x, dt)
    rj = jnp.asarray(r, dt)
    vj = jnp.asarray(v, dt)
    wj = jnp.asarray(w, dt)
    active = jnp.ones((N,), bool)
    W = sum(walls.counts)
    spec = _nb.NeighborSpec(box_lo=box_lo, box_hi=box_hi, r_max=rmax, interaction_range=float(interaction_range),
                            skin=float(skin), pair_capacity=0, range_scales_with_volume=volume_scaled,
                            wall_skin=float(wall_skin or 0.0))
    pairs, spec = _nb.allocate(xj, rj, active, spec, walls=walls)
    if W:
        # Checked on the candidate entries: a dense (particle, wall) table would not fit for FEM surfaces.
        from .walls import wall_geometry_entries
        wp = np.asarray(pairs.wall_p)
        ok = wp < N
        if ok.any():
            pe, we = jnp.asarray(wp[ok]), pairs.wall_w[jnp.asarray(ok)]
            geom, valid, _ = wall_geometry_entries(xj[pe], vj[pe], wj[pe], rj[pe], walls, we)
            ov = np.where(np.asarray(valid), np.asarray(geom.overlap), -np.inf) / r[np.asarray(pe)]
            if np.max(ov) > wall_overlap_tolerance:
                k = int(np.argmax(ov))
                raise ValueError(
                    f"Field 'position' [m]: particle {int(pe[k])} overlaps wall {int(we[k])} by {ov[k]:.3g} of its "
                    f"radius (tolerance {wall_overlap_tolerance}); move it out of the wall before starting")
    config = Config(neighbors=spec, rotation=rotation, dtype=dtype, laws=table)
    state = State(
        position=xj, velocity=vj, angular_velocity=wj, radius=rj, active=active, walls=walls,
        pairs=pairs, pair_history=zero_history((spec.pair_capacity,), law_dt),
        wall_history=zero_history((spec.wall_capacity,), law_dt), wall_force=jnp.zeros((W, 3), dt),
        time=jnp.zeros((), dt), step=jnp.zeros((), jnp.int32), status=jnp.zeros((), jnp.int32),
        external_force=jnp.zeros((N, 3), dt),
    )
    return state, config
