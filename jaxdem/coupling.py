"""DEM-FEM coupling: grains against the outer faces of linear-elastic FEM bodies (docs/physics.md §7).

The exterior quads of the FEM bodies are split into triangles that are the triangle walls of
the DEM state; every step their corners are placed at the current node positions and move with
the node velocities. A grain touches a face through the same wall laws as any wall (docs/physics.md §3); the reaction, minus the force on the grain, is handed to the face's nodes with the
barycentric weights of the contact point (weights sum to one, so momentum balances exactly), as
LS-DYNA's AUTOMATIC_NODES_TO_SURFACE does with the bilinear shape functions. For the flat or
faceted faces used here (bar ends, the inside of a sleeve) the two triangles of a quad are the
quad itself; a warped quad is approximated by its two triangles.

Grains and nodes advance in the same step with the same time step (central differences for
both), so one `lax.scan` / `lax.fori_loop` drives the coupled system.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from . import neighbors as _nb
from .forces import compute_forces
from .params import Params
from .simulate import grow_capacity, integrate_particles
from .state import Config, State

__all__ = ["FEMCoupling", "CoupledState", "make_coupling", "coupled_step", "coupled_advance", "coupled_rollout", "node_forces",
           "surface_triangles", "place_triangles", "face_inverse_mass", "grow_coupled", "total_momentum"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FEMCoupling:
    """The FEM side of a coupled run (traced; constant during a run).

    Attributes:
      model: `jaxdem.fem.FEMModel` (reference nodes, elements, fixed dofs).
      material: `jaxdem.fem.FEMMaterial` (per-material E [Pa], nu [-], rho [kg/m^3], hourglass).
      tri_nodes: Node indices of the corners of each contact triangle, (T, 3) int32; triangle k
        is wall triangle k of the DEM state.
      load_pattern: Nodal force at unit load amplitude [N], (Nn, 3).
      load_times: Times of the tabulated load amplitude [s], (K,), increasing.
      load_values: Load amplitude at those times [-], (K,) (zero outside the table).
    """

    model: object
    material: object
    tri_nodes: jax.Array
    load_pattern: jax.Array
    load_times: jax.Array
    load_values: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class CoupledState:
    """Grains and FEM nodes at one time (the DEM `State` and a `jaxdem.fem.FEMState`)."""

    dem: State
    fem: object

    # The host loop reads these like a plain DEM state.
    @property
    def status(self):
        return self.dem.status

    @property
    def active(self):
        return self.dem.active

    @property
    def time(self):
        return self.dem.time

    @property
    def step(self):
        return self.dem.step

    @property
    def n(self) -> int:
        return self.dem.n

    def replace(self, **kw) -> "CoupledState":
        return dataclasses.replace(self, **kw)


def surface_triangles(quads) -> np.ndarray:
    """Node indices (2Q, 3) of the two triangles of each quad (Q, 4) (corners 0-1-2 and 0-2-3)."""
    q = np.asarray(quads, np.int64)
    if q.ndim != 2 or q.shape[1] != 4:
        raise ValueError(f"Field 'quads' must have shape (Q, 4), got {q.shape}")
    # Interleaved so the two halves of one quad are neighbours in the wall list.
    return np.stack([q[:, [0, 1, 2]], q[:, [0, 2, 3]]], axis=1).reshape(-1, 3).astype(np.int32)


def face_inverse_mass(coupling: FEMCoupling, mass=None):
    """Inverse lumped mass [1/kg] of each contact triangle's corners, (T, 3); 0 where a node has a
    fixed degree of freedom (held: rigid for the contact). `mass`: the nodal masses if known."""
    from .fem import nodal_mass

    m = nodal_mass(coupling.model, coupling.material) if mass is None else mass
    free = ~jnp.any(coupling.model.fixed, axis=-1)
    inv = jnp.where(free, 1.0 / m, 0.0)
    return inv[coupling.tri_nodes]


def place_triangles(walls, coupling: FEMCoupling, fem_state, inverse_mass=None):
    """`walls` with the triangle corners at the current FEM node positions and velocities, and
    the corners' inverse masses (`inverse_mass`, default `face_inverse_mass(coupling)`)."""
    x = coupling.model.X + fem_state.displacement
    inv = face_inverse_mass(coupling) if inverse_mass is None else inverse_mass
    return dataclasses.replace(walls, tri_vertices=x[coupling.tri_nodes],
                               tri_velocity=fem_state.velocity[coupling.tri_nodes],
                               tri_inverse_mass=inv.astype(walls.tri_vertices.dtype))


def node_forces(fr, pairs: _nb.PairList, walls, coupling: FEMCoupling, n_nodes: int):
    """Reaction of the grains on the FEM nodes [N], (Nn, 3), from one step's wall entries.

    Each entry's force on its grain, reversed, goes to the three corners of its triangle with the
    contact point's barycentric weights (sum 1: the total equals minus the total on the grains).
    """
    P, C, T = walls.counts
    is_tri = pairs.wall_w >= P + C
    k = jnp.clip(pairs.wall_w - P - C, 0, T - 1)
    f = jnp.where(is_tri[:, None], -fr.wall_entry_force, 0.0)
    contrib = fr.wall_entry_weights[:, :, None] * f[:, None, :]  # (E, 3 corners, 3)
    nodes = coupling.tri_nodes[k]  # (E, 3)
    return jax.ops.segment_sum(contrib.reshape(-1, 3), nodes.reshape(-1), n_nodes)


def load_amplitude(coupling: FEMCoupling, t):
    """Tabulated load amplitude at time t [s] (linear between entries, zero outside)."""
    lt, lv = coupling.load_times, coupling.load_values
    inside = (t >= lt[0]) & (t <= lt[-1])
    return jnp.where(inside, jnp.interp(t, lt, lv), 0.0)


def coupled_step(cs: CoupledState, params: Params, coupling: FEMCoupling, config: Config,
                 dem_active: bool = True, mass=None) -> CoupledState:
    """One step of grains and FEM nodes (traceable; `config` static).

    The triangles sit at the node positions of time t; contact forces are evaluated there; grains
    and nodes then advance together by params.dt. With `dem_active=False` only the FEM advances
    (the grains are untouched): used while a stress wave travels along a bar towards the specimen.
    `mass` is the lumped nodal mass [kg] (Nn,) if precomputed (saves one scatter per step).
    """
    from .fem import fem_step, nodal_mass

    if mass is None:
        mass = nodal_mass(coupling.model, coupling.material)

    dt = params.dt
    fem = cs.fem
    n_nodes = coupling.model.X.shape[0]
    ext = coupling.load_pattern * load_amplitude(coupling, cs.dem.time)
    inv = face_inverse_mass(coupling, mass)
    if not dem_active:
        fem = fem_step(coupling.model, coupling.material, fem, ext, dt, mass=mass)
        dem = cs.dem.replace(walls=place_triangles(cs.dem.walls, coupling, fem, inv), time=cs.dem.time + dt,
                             step=cs.dem.step + 1)
        return CoupledState(dem=dem, fem=fem)
    dem = cs.dem.replace(walls=place_triangles(cs.dem.walls, coupling, fem, inv))
    spec = config.neighbors
    pairs, hist, whist = _nb.maybe_rebuild(dem.pairs, dem.pair_history, dem.wall_history, dem.position,
                                           dem.radius, dem.active, dem.walls, spec)
    dem = dem.replace(pairs=pairs, pair_history=hist, wall_history=whist)
    fr = compute_forces(dem, params, config, dt)
    f_nodes = node_forces(fr, dem.pairs, dem.walls, coupling, n_nodes)
    walls_t = dem.walls
    dem = integrate_particles(dem, fr, params, config)
    fem = fem_step(coupling.model, coupling.material, fem, ext + f_nodes, dt, mass=mass)
    dem = dem.replace(walls=place_triangles(walls_t, coupling, fem, inv))
    return CoupledState(dem=dem, fem=fem)


@functools.partial(jax.jit, static_argnames=("config", "dem_active"))
def coupled_advance(cs: CoupledState, params: Params, coupling: FEMCoupling, config: Config, n_steps,
                    dem_active: bool = True) -> CoupledState:
    """`n_steps` coupled steps in one `lax.fori_loop` (traced count; forward-mode differentiable)."""
    from .fem import nodal_mass

    mass = nodal_mass(coupling.model, coupling.material)
    return jax.lax.fori_loop(0, n_steps, lambda _, s: coupled_step(s, params, coupling, config, dem_active, mass), cs)


@functools.partial(jax.jit, static_argnames=("config", "n_steps", "dem_active"))
def coupled_rollout(cs: CoupledState, params: Params, coupling: FEMCoupling, config: Config, n_steps: int,
                    dem_active: bool = True) -> CoupledState:
    """`n_steps` coupled steps in one `lax.scan` (static length; reverse-mode differentiable)."""
    from .fem import nodal_mass

    mass = nodal_mass(coupling.model, coupling.material)

    def body(s, _):
        return coupled_step(s, params, coupling, config, dem_active, mass), None
    cs, _ = jax.lax.scan(body, cs, None, length=n_steps)
    return cs


def grow_coupled(cs: CoupledState, config: Config, factor: float = 1.6):
    """`simulate.grow_capacity` for the DEM part of a coupled state (host)."""
    dem, config = grow_capacity(cs.dem, config, factor)
    return cs.replace(dem=dem), config


def make_coupling(model, material, quads, *, load_pattern=None, load_times=(0.0, 1.0), load_values=(0.0, 0.0),
                  dtype=jnp.float32) -> tuple[FEMCoupling, np.ndarray]:
    """Build a `FEMCoupling` whose contact surface is `quads` (node indices (Q, 4)).

    Returns (coupling, triangle corner indices (2Q, 3)): pass the triangles at the reference
    positions, `model.X[tri]`, to `make_walls(triangles=...)` so that wall triangle k is
    coupling triangle k.
    """
    tri = surface_triangles(quads)
    n_nodes = int(np.asarray(model.X).shape[0])
    if tri.size and (tri.min() < 0 or tri.max() >= n_nodes):
        raise ValueError(f"Field 'quads' indexes a node outside 0..{n_nodes - 1}")
    lp = np.zeros((n_nodes, 3)) if load_pattern is None else np.asarray(load_pattern, float)
    if lp.shape != (n_nodes, 3):
        raise ValueError(f"Field 'load_pattern' [N] must have shape ({n_nodes}, 3), got {lp.shape}")
    lt = np.asarray(load_times, float)
    lv = np.asarray(load_values, float)
    if lt.ndim != 1 or lt.shape != lv.shape or lt.size < 2 or np.any(np.diff(lt) <= 0):
        raise ValueError(f"Fields 'load_times' [s] and 'load_values' [-] must be equal-length increasing tables, "
                         f"got shapes {lt.shape}, {lv.shape}")
    cp = FEMCoupling(model=model, material=material, tri_nodes=jnp.asarray(tri, jnp.int32),
                     load_pattern=jnp.asarray(lp, dtype), load_times=jnp.asarray(lt, dtype),
                     load_values=jnp.asarray(lv, dtype))
    return cp, tri


def total_momentum(cs: CoupledState, params: Params, coupling: FEMCoupling):
    """Linear momentum of grains plus FEM nodes [kg m/s], (3,)."""
    from .fem import nodal_mass
    from .forces import particle_mass_inertia

    m, _ = particle_mass_inertia(cs.dem.radius, params)
    pg = jnp.sum(jnp.where(cs.dem.active[:, None], m[:, None] * cs.dem.velocity, 0.0), axis=0)
    mn = nodal_mass(coupling.model, coupling.material)
    return pg + jnp.sum(mn[:, None] * cs.fem.velocity, axis=0)
