"""Time stepping: default and critical time steps, one step, jitted rollouts, and `run`.

`run` steps a state through `jaxdem.loop.run_chunks`, the host loop every kind of run shares
(overflow regrow, non-finite stop, output and progress after each chunk).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from . import neighbors as _nb
from .forces import compute_forces, particle_mass_inertia
from .integrate import leapfrog
from .loop import SimulationError, Stepper, run_chunks
from .params import Params, validate_params
from .state import Config, State, Status
from .walls import advance_walls

__all__ = ["SimulationError", "default_time_step", "critical_time_step", "resolve_params", "step", "rollout",
           "advance", "run", "kinetic_energy", "grow_capacity",
           "batched_step", "advance_batched", "dynamics_step", "integrate_particles", "rebuild_state"]


def _contact_scales(radius, params: Params):
    """(min m*/Kn over contact kinds [s^2], min m_light/Kn over particle pairs [s^2]) on the host.

    Contact kinds are every pair of distinct radii (few sizes in practice; with many sizes the
    extremes) and particle-wall. The second value is eq. (5)'s m/Kn with m the lighter particle.
    """
    r = np.unique(np.asarray(radius, float))
    rr = r if r.size <= 16 else np.array([r.min(), r.max()])
    rho = float(params.density)
    k = float(params.bulk_modulus())
    normk = float(params.NORMK)
    mm = 4.0 / 3.0 * math.pi * rr**3 * rho
    a, b = rr[:, None], rr[None, :]
    ma, mb = mm[:, None], mm[None, :]
    kn = k * a * k * b / (k * a + k * b) * normk
    pair = (ma * mb / (ma + mb) / kn).min()
    wall = (mm / (k * rr * normk)).min()
    eq5 = (np.minimum(ma, mb) / kn).min()
    return float(min(pair, wall)), float(eq5)


def default_time_step(radius, params: Params) -> float:
    """Default time step [s], Flores-Johnson et al. 2016 eq. (5): TSSFAC sqrt(m/Kn).

    m is the lighter particle's mass and Kn the stiffness of eq. (4), minimised over the
    particle pairs present. jaxdem's default TSSFAC = 0.1 gives 0.14 sqrt(m*/Kn); LS-DYNA's 0.9
    exceeds the damped stability limit at NDAMP = 0.7 and is refused (docs/physics.md §5).
    """
    return float(params.TSSFAC) * math.sqrt(_contact_scales(radius, params)[1])


def _damped_limit(omega: float, zeta: float) -> float:
    """Stability limit of a damped linear oscillator under central differences [s]:
    (2/omega)(sqrt(1 + zeta^2) - zeta) (Belytschko et al., Nonlinear Finite Elements, 6.3)."""
    return 2.0 / omega * (math.sqrt(1.0 + zeta * zeta) - zeta) if omega > 0 else math.inf


def _leapfrog_limit(inv_mass, K, C, upper) -> np.ndarray:
    """Largest time step [s] at which the leapfrog map of M q'' + C q' + K q = 0 is stable, per
    system: v' = v - dt M^-1 (K q + C v), q' = q + dt v' (the dashpot sees the half-step velocity,
    as in `jaxdem.integrate.leapfrog`); stable while the spectral radius of the one-step matrix is
    <= 1 (+1e-6: a free rigid-body mode is a double eigenvalue 1 that eigvals resolves only to
    ~1e-8). inv_mass, K, C: (S, n, n); upper: (S,) time steps [s] above the limit (scanned below
    them on 32 points, then bisected). Returns (S,) [s] (inf where none of the scan is unstable)."""
    S, n = K.shape[0], K.shape[-1]
    eye = np.eye(n)
    MK, MC = (inv_mass @ K)[:, None], (inv_mass @ C)[:, None]  # (S, 1, n, n), once for every dt

    def radius(dt):  # dt (S, G) -> spectral radius (S, G)
        d = dt[..., None, None]
        B = eye - d * MC
        A = np.concatenate([np.concatenate([eye - d * d * MK, d * B], -1), np.concatenate([-d * MK, B], -1)], -2)
        return np.max(np.abs(np.linalg.eigvals(A)), axis=-1)

    grid = upper[:, None] * np.linspace(1.0 / 32, 1.0, 32)[None, :]
    bad = radius(grid) > 1.0 + 1e-6
    first = np.where(bad.any(1), bad.argmax(1), -1)
    hi = np.where(first >= 0, grid[np.arange(S), np.maximum(first, 0)], np.inf)
    lo = np.where(first > 0, grid[np.arange(S), np.maximum(first - 1, 0)], 0.0)
    found = np.isfinite(hi)
    for _ in range(40):
        mid = 0.5 * (lo + np.where(found, hi, 0.0))
        unstable = radius(np.where(found, mid, 1.0)[:, None])[:, 0] > 1.0 + 1e-6
        hi = np.where(found & unstable, mid, hi)
        lo = np.where(found & ~unstable, mid, lo)
    return np.where(found, lo, np.inf)


def critical_time_step(radius, params: Params, rotation: bool = True, laws=None) -> float:
    """Damped stability limit of the stiffest contact under central differences [s]
    (docs/physics.md §5): the smallest of the normal and the tangential-rolling limits over the
    contact kinds present (every pair of distinct radii, and particle-wall).

    * Normal: omega = sqrt(Kn/m*), zeta = NDAMP (1.041 sqrt(m*/Kn) at zeta = 0.7).
    * Tangential and rolling, with rotation: one linear system per contact kind in the
      translations along the slip and the spins of the two bodies (a wall: one body), with the
      tangential spring Kt = SHEARK Kn and dashpot 2 TDAMP sqrt(m* Kt) on the contact-point slip
      x1 - x2 - r1 th1 - r2 th2, and the rolling spring kr = 2.25 Kn mu_r^2 R_roll^2 and damper
      2 rdamp sqrt(I_roll kr) on the relative rotation th1 - th2 (I_roll = i1 i2 / (i1 + i2),
      i = 2/5 m r^2 + m r^2; a wall: i1); its leapfrog limit by the spectral radius of the one-step
      map (`_leapfrog_limit`). The two springs share the spin, so the limit falls as mu_r grows:
      0.676 sqrt(m*/Kn) for a wall contact without rolling resistance (SHEARK 2/7, TDAMP 0.7; the
      slip mode has mass m*/3.5), 0.553 at mu_r = 0.3, 0.339 at 1, 0.257 at 1.5 (rdamp 0.3).
      With the run's law table `laws` (`jaxdem.contact.laws.Laws`), mu_r and R_roll are the
      table's (no rolling spring with the slot off); without it, the stiffest reading of the
      parameters: pairs mu_r = fricr and, if a rolling lever L is set, L / R_roll; walls also
      fricd and fricr_wall (the coefficients a wall entry may read).
    * Without rotation (`rotation` False): the slip moves the pair's mass m*, one oscillator of
      damping ratio TDAMP.
    """
    r = np.unique(np.asarray(radius, float))
    rr = r if r.size <= 16 else np.array([r.min(), r.max()])
    rho, k, normk = float(params.density), float(params.bulk_modulus()), float(params.NORMK)
    m = 4.0 / 3.0 * math.pi * rr**3 * rho
    inertia = 0.4 * m * rr**2
    a, b = rr[:, None], rr[None, :]
    ma, mb = m[:, None], m[None, :]
    # Kinds: every pair (i, j) of radii, then every wall contact.
    kn = np.concatenate([(k * a * k * b / (k * a + k * b) * normk).ravel(), k * rr * normk])
    mstar = np.concatenate([(ma * mb / (ma + mb)).ravel(), m])
    zn, zt, zr = float(params.NDAMP), float(params.TDAMP), float(params.rdamp)
    lim = min(_damped_limit(w, zn) for w in np.sqrt(kn / mstar))
    kt = float(params.SHEARK) * kn
    if not rotation:
        return float(min(lim, min(_damped_limit(w, zt) for w in np.sqrt(kt / mstar))))
    n_pair = a.size * b.size
    r1 = np.concatenate([np.broadcast_to(a, (rr.size, rr.size)).ravel(), rr])
    r2 = np.concatenate([np.broadcast_to(b, (rr.size, rr.size)).ravel(), np.zeros_like(rr)])
    m1 = np.concatenate([np.broadcast_to(ma, (rr.size, rr.size)).ravel(), m])
    m2 = np.concatenate([np.broadcast_to(mb, (rr.size, rr.size)).ravel(), np.ones_like(rr)])  # a wall: unused
    wall = np.arange(r1.size) >= n_pair
    # Rolling coefficient mu_r and R_roll per kind.
    rolling = laws is None or laws.rolling_on
    if laws is not None and rolling:
        from .contact.mixing import rolling_coefficient

        r_roll = np.concatenate([np.asarray(laws.entry("rolling").radius(a, b), float).ravel(), rr])
        mu = np.concatenate([np.broadcast_to(np.asarray(rolling_coefficient(params, r_roll[:n_pair], laws), float),
                                             (n_pair,)),
                             np.broadcast_to(np.asarray(rolling_coefficient(params, rr, laws, wall=True), float),
                                             rr.shape)])
    else:
        r_roll = np.concatenate([(a * b / (a + b)).ravel(), rr])
        lever = float(params.rolling_lever)
        mu = np.maximum(float(params.fricr), lever / r_roll if lever > 0 else 0.0) * np.ones_like(r_roll)
        mu[n_pair:] = np.maximum(mu[n_pair:], max(float(params.fricd), float(params.fricr_wall)))
        if not rolling:
            mu = np.zeros_like(mu)
    i1, i2 = 0.4 * m1 * r1**2, 0.4 * m2 * r2**2
    j1, j2 = i1 + m1 * r1**2, i2 + m2 * r2**2
    i_roll = np.where(wall, j1, j1 * j2 / np.where(wall, 1.0, j1 + j2))
    kr = 2.25 * kn * mu**2 * r_roll**2
    # DOFs (x1, th1, x2, th2); a wall's second body is fixed (zero inverse mass and inertia).
    g = np.stack([np.ones_like(r1), -r1, -np.ones_like(r1), -r2], -1)
    h = np.stack([np.zeros_like(r1), np.ones_like(r1), np.zeros_like(r1), -np.ones_like(r1)], -1)
    outer = lambda u: u[:, :, None] * u[:, None, :]
    K = kt[:, None, None] * outer(g) + kr[:, None, None] * outer(h)
    C = (2 * zt * np.sqrt(mstar * kt))[:, None, None] * outer(g) + (2 * zr * np.sqrt(i_roll * kr))[:, None, None] * outer(h)
    inv_mass = np.zeros_like(K)
    for d, v in enumerate((1.0 / m1, 1.0 / i1, np.where(wall, 0.0, 1.0 / m2),
                           np.where(wall, 0.0, 1.0 / np.where(wall, 1.0, i2)))):
        inv_mass[:, d, d] = v
    w_max = np.sqrt(np.max(np.real(np.linalg.eigvals(inv_mass @ K)), axis=-1))
    lim_t = _leapfrog_limit(inv_mass, K, C, 2.5 / w_max)
    return float(min(lim, np.min(lim_t)))


def resolve_params(params: Params, radius, rotation: bool = True, laws=None) -> Params:
    """Validate `params` and fill in the default time step; refuse an unstable user time step
    (`critical_time_step`; `rotation`: the run integrates rotations, the default; `laws`: the
    run's law table, else the stiffest reading of the rolling coefficients)."""
    validate_params(params)
    dt = float(params.dt)
    crit = critical_time_step(radius, params, rotation, laws)
    if math.isnan(dt):
        dt = default_time_step(radius, params)
    if dt > crit:
        raise ValueError(
            f"Parameter 'dt' = {dt:.4g} [s] exceeds the damped stability limit {crit:.4g} s of the stiffest "
            f"contact (docs/physics.md §5; default would be {default_time_step(radius, params):.4g} s with TSSFAC)")
    return params.replace(dt=dt)


def check_range(state: State, params: Params, config: Config) -> None:
    """Refuse parameters whose capillary rupture distance exceeds the neighbour range (host)."""
    if not config.capillary:
        return
    from .contact.capillary import capillary_range

    need = capillary_range(float(jnp.max(state.radius)), float(params.VOL), float(params.contact_angle))
    have = config.neighbors.interaction_range
    if need > have * (1 + 1e-6):
        raise ValueError(f"Parameters 'VOL'/'contact_angle' give a rupture distance {need:.4g} m beyond the "
                         f"neighbour interaction range {have:.4g} m; build the state with make_state(..., "
                         f"capillary=True, params=params) using the largest values of the run")


def translational_kinetic_energy(state: State, params: Params):
    """Translational kinetic energy of active grains [J]: the rest test of the slump. A grain
    spinning about its contact normal (no law here resists twisting) keeps its rotational energy
    indefinitely without moving the pile (measured: one grain at 337 rad/s about the vertical held
    a resting 3,295-grain slump's total at 1.5e-9 J); rolling grains also translate."""
    m, _ = particle_mass_inertia(state.radius, params)
    return 0.5 * jnp.sum(jnp.where(state.active, m * jnp.sum(state.velocity**2, -1), 0.0))


def kinetic_energy(state: State, params: Params):
    """Translational plus rotational kinetic energy of active grains [J]."""
    _, inertia = particle_mass_inertia(state.radius, params)
    er = 0.5 * jnp.sum(jnp.where(state.active, inertia * jnp.sum(state.angular_velocity**2, -1), 0.0))
    return translational_kinetic_energy(state, params) + er


def step(state: State, params: Params, config: Config, force_rebuild=None) -> State:
    """Advance one time step (traceable; `config` static): neighbour phase, then dynamics."""
    spec = config.neighbors
    pairs, hist, whist = _nb.maybe_rebuild(state.pairs, state.pair_history, state.wall_history, state.position,
                                           state.radius, state.active, state.walls, spec, force=force_rebuild)
    return dynamics_step(state.replace(pairs=pairs, pair_history=hist, wall_history=whist), params, config)


def rebuild_state(state: State, config: Config) -> State:
    """Rebuild the neighbour lists of `state` now and remap its histories (traceable)."""
    spec = config.neighbors
    new = _nb.rebuild(state.pairs, state.position, state.radius, state.active, state.walls, spec)
    hist = _nb.remap_history(state.pairs, new, state.pair_history, state.n)
    whist = _nb.remap_wall_history(state.pairs, new, state.wall_history, state.n, sum(state.walls.counts))
    return state.replace(pairs=new, pair_history=hist, wall_history=whist)


def batched_step(states: State, params: Params, config: Config) -> State:
    """One step of a batch of runs (leading axis on every leaf of `states` and `params`).

    Under `vmap` jax-md's conditional rebuild would become a rebuild every step (both branches
    of a batched `cond` run); here the batch shares one schedule: all members rebuild together
    when any member needs it, through an unbatched `cond`.
    """
    spec = config.neighbors
    need = jnp.any(jax.vmap(lambda s: _nb.needs_rebuild(s.pairs, s.position, spec, s.walls))(states))
    states = jax.lax.cond(need, lambda b: jax.vmap(lambda s: rebuild_state(s, config))(b), lambda b: b, states)
    return jax.vmap(lambda s, p: dynamics_step(s, p, config))(states, params)


@functools.partial(jax.jit, static_argnames=("config",))
def advance_batched(states: State, params: Params, config: Config, n_steps) -> State:
    """`n_steps` batched steps (see `batched_step`); one compilation for every batch of this size."""
    return jax.lax.fori_loop(0, n_steps, lambda _, s: batched_step(s, params, config), states)


def dynamics_step(state: State, params: Params, config: Config) -> State:
    """Forces, integration, lost-grain and status bookkeeping of one step (no neighbour update)."""
    fr = compute_forces(state, params, config, params.dt)
    return integrate_particles(state, fr, params, config)


def integrate_particles(state: State, fr, params: Params, config: Config) -> State:
    """Leapfrog update of the grains from the forces `fr` of this step, walls moved, status bits set.

    Shared by `dynamics_step` and the DEM-FEM coupled step (which then places the FEM
    triangles itself).
    """
    spec = config.neighbors
    dt = params.dt
    pairs = state.pairs
    m, inertia = particle_mass_inertia(state.radius, params)
    x, v, w = leapfrog(state.position, state.velocity, state.angular_velocity, fr.force + state.external_force,
                       fr.torque, m, inertia,
                       params.gravity, dt, state.active, rotation=config.rotation)
    lo = jnp.asarray(spec.box_lo, x.dtype)
    hi = jnp.asarray(spec.box_hi, x.dtype)
    inside = jnp.all((x >= lo) & (x <= hi), axis=-1)
    active = state.active & inside
    # A lost grain is frozen where it left, so it never re-enters the contact search.
    x = jnp.where(active[:, None], x, jnp.where(state.active[:, None], jnp.clip(x, lo, hi), state.position))
    v = jnp.where(active[:, None], v, 0.0)
    w = jnp.where(active[:, None], w, 0.0)
    status = state.status
    status = status | jnp.where(pairs.overflow, Status.NEIGHBOR_OVERFLOW, 0)
    finite = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(v)) & jnp.all(jnp.isfinite(w))
    status = status | jnp.where(finite, 0, Status.NONFINITE)
    status = status | jnp.where(fr.max_overlap_ratio > 0.2, Status.EXCESSIVE_OVERLAP, 0)
    return state.replace(position=x, velocity=v, angular_velocity=w, active=active,
                         walls=advance_walls(state.walls, dt), pair_history=fr.pair_history,
                         wall_history=fr.wall_history, wall_force=fr.wall_force, time=state.time + dt,
                         step=state.step + 1, status=status.astype(jnp.int32))


@functools.partial(jax.jit, static_argnames=("config", "n_steps"))
def rollout(state: State, params: Params, config: Config, n_steps: int) -> State:
    """`n_steps` steps in one `lax.scan` (jitted; a new `params` value does not recompile)."""
    def body(s, _):
        return step(s, params, config), None
    state, _ = jax.lax.scan(body, state, None, length=n_steps)
    return state


@functools.partial(jax.jit, static_argnames=("config",))
def advance(state: State, params: Params, config: Config, n_steps) -> State:
    """`n_steps` steps with a traced step count (one compilation serves every chunk length).

    A `lax.fori_loop` with dynamic bounds: forward-mode differentiable; for reverse mode use
    `rollout`, whose `lax.scan` has a static length.
    """
    return jax.lax.fori_loop(0, n_steps, lambda _, s: step(s, params, config), state)


def grow_capacity(state: State, config: Config, factor: float = 1.6) -> tuple[State, Config]:
    """Re-allocate the pair list with a larger capacity, carrying the history over (host)."""
    from .transfer import carry_history

    spec = _nb.grown(config.neighbors, factor)
    new_pairs, spec = _nb.allocate(state.position, state.radius, state.active, spec, walls=state.walls,
                                   capacity_factor=factor)
    new = carry_history(state, state.replace(pairs=dataclasses.replace(new_pairs, overflow=jnp.asarray(False))))
    return new, dataclasses.replace(config, neighbors=spec)


def run(state: State, params: Params, config: Config, n_steps: int, *, chunk: int = 1000,
        on_chunk: Callable[[State], None] | None = None, progress: bool = True, label: str = "jaxdem",
        stop_when: Callable[[State], bool] | None = None) -> tuple[State, Config, dict]:
    """Run `n_steps` steps in chunks of `chunk`, handling overflow, output and progress on the host.

    Args:
      state, params, config: Initial state, parameters (dt resolved by `resolve_params` if NaN),
        static config.
      n_steps: Number of steps. chunk: steps per jitted `lax.scan` call (and per output frame).
      on_chunk: Called with the state after each chunk (e.g. an HDF5 writer's `append`).
      progress: Print steps, simulated time, particle-steps/s and ETA to stderr.
      stop_when: Optional predicate on the state after a chunk that ends the run early.

    Returns:
      (final state, final config (capacity may have grown), info dict with wall_time_s,
      particle_steps_per_s, steps, regrows).
    """
    if n_steps < 0 or chunk < 1:
        raise ValueError(f"'n_steps' = {n_steps} must be >= 0 and 'chunk' = {chunk} >= 1")
    # Validates every field and refuses an unstable dt before anything is compiled.
    params = resolve_params(params, state.radius, config.rotation, config.laws)
    check_range(state, params, config)
    config.check_params(params)
    stepper = Stepper(advance=lambda s, c, k: advance(s, params, c, k), grow=grow_capacity, n_particles=state.n)
    return run_chunks(state, config, n_steps, chunk, stepper, on_chunk=on_chunk, progress=progress, label=label,
                      stop_when=stop_when)
