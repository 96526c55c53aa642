"""The compiled CPU pair and wall passes (XLA FFI) behind the pure-JAX reference of `jaxdem.forces`.

`jaxdem/_kernels/pair_forces.cc`, built by the project's install (setup.py) against jaxlib's FFI
headers, evaluates the particle-particle laws of one step and sums them per particle in one
loop over the pair list, without the per-slot intermediates XLA:CPU materialises; a second
handler does the same for particle-plane and particle-cylinder entries. It implements the law
table entries listed in `KERNEL_ENTRIES` (`jaxdem.contact.laws`: linear normal, tangential spring
with static/dynamic Coulomb cap, elastic-plastic rolling spring with the fricr or the fixed-lever
convention, the wall's own or the grains' rolling coefficient, eq. (11) capillary bridges acting
by distance between grains) in three precisions; any other entry, another device, or
`JAXDEM_PAIR_KERNEL=jax` selects the reference. Derivatives always come from the reference (`custom_jvp`): the kernel
gives the primal, the reference's JVP the tangent, so forward- and reverse-mode work unchanged.
Under `vmap` the kernel runs once per batch member.
"""

from __future__ import annotations

import ctypes
import functools
import importlib.util
import os

import jax
import jax.numpy as jnp

__all__ = ["available", "unavailable_reason", "supported", "supported_walls", "pair_forces", "wall_forces",
           "PRM_FIELDS", "WALL_PRM_FIELDS", "KERNEL_ENTRIES", "threads"]

#: The law-table entries the kernel implements, per slot (`jaxdem.contact.laws.Laws`); the rolling
#: slot must be on (the kernel has no rotation-free variant either: `Config.rotation` True).
KERNEL_ENTRIES = {
    "normal": ("linear",),
    "tangential": ("coulomb",),
    "rolling": ("spring", "spring_lever"),
    "rolling_wall": ("fricd", "same", "own"),
    "wall_sliding": ("frics", "static_dynamic"),
    "capillary": ("none", "lsdyna"),
    "capillary_wall": ("none",),
}

#: Order of the kernel's scalar parameter vector (the enum `Prm` in pair_forces.cc).
PRM_FIELDS = ("bulk_modulus", "NORMK", "SHEARK", "NDAMP", "TDAMP", "fric", "fricr", "rdamp", "dt",
              "rolling_lever", "surface_tension", "contact_angle", "VOL")

_TARGET = "jaxdem_pair_forces"
_WALL_TARGET = "jaxdem_wall_forces"


@functools.lru_cache(maxsize=1)
def _load() -> str | None:
    """Register the FFI target once; None when it is available, else the reason it is not."""
    spec = importlib.util.find_spec("jaxdem._pair_forces")
    if spec is None or not spec.origin:
        return "the compiled kernel jaxdem/_pair_forces*.so is not built (reinstall: pip install -e .)"
    try:
        lib = ctypes.CDLL(spec.origin)
        jax.ffi.register_ffi_target(_TARGET, jax.ffi.pycapsule(lib.JaxdemPairForces), platform="cpu")
        jax.ffi.register_ffi_target(_WALL_TARGET, jax.ffi.pycapsule(lib.JaxdemWallForces), platform="cpu")
    except (OSError, AttributeError, RuntimeError, ValueError) as e:  # a broken build: the reference runs
        return f"the compiled kernel could not be loaded: {e}"
    return None


def available() -> bool:
    """True when the compiled kernel is built, loads, and is not switched off by the environment."""
    if os.environ.get("JAXDEM_PAIR_KERNEL", "auto") == "jax":
        return False
    return _load() is None


def unavailable_reason() -> str | None:
    """Why `available()` is False (None when it is True)."""
    if os.environ.get("JAXDEM_PAIR_KERNEL", "auto") == "jax":
        return "JAXDEM_PAIR_KERNEL=jax"
    return _load()


def _implements(laws, slots) -> bool:
    names = laws.slots()
    return all(names[slot] in KERNEL_ENTRIES[slot] for slot in slots)


def supported(config) -> bool:
    """Whether the kernel implements the pair laws of `config.laws` (`KERNEL_ENTRIES`) and runs
    on the default device."""
    if not config.rotation or not _implements(config.laws, ("normal", "tangential", "rolling", "capillary")):
        return False
    return jax.default_backend() == "cpu" and available()


def threads() -> int:
    """Threads of the kernel: `JAXDEM_THREADS`, else the cores this process may use."""
    env = os.environ.get("JAXDEM_THREADS")
    if env:
        n = int(env)
        if n < 1:
            raise ValueError(f"Environment variable JAXDEM_THREADS = {env!r} must be an integer >= 1")
        return n
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _packed(params, dtype):
    p = params
    vals = [p.bulk_modulus(), p.NORMK, p.SHEARK, p.NDAMP, p.TDAMP, p.fric, p.fricr, p.rdamp, p.dt,
            p.rolling_lever, p.surface_tension, p.contact_angle, p.VOL]
    return jnp.stack([jnp.asarray(v, dtype) for v in vals])


def _pair_flags(laws) -> tuple[bool, bool, bool]:
    """(rolling slot on, capillary bridges by distance on, fixed rolling lever) of the table."""
    return (laws.rolling_on, laws.capillary_on, laws.entry("rolling").lever == "fixed")


def _ffi(static, x, v, w, r, m, i, j, ht, hr, hs, params):
    rolling, capillary, lever = static
    P, Q = x.dtype, ht.dtype
    N, C = x.shape[0], i.shape[0]
    out = (jax.ShapeDtypeStruct((N, 6), P), jax.ShapeDtypeStruct((C, 3), Q), jax.ShapeDtypeStruct((C, 3), Q),
           jax.ShapeDtypeStruct((C,), Q), jax.ShapeDtypeStruct((2,), P))
    # The history is updated in place.
    call = jax.ffi.ffi_call(_TARGET, out, vmap_method="sequential", input_output_aliases={7: 1, 8: 2, 9: 3})
    return call(x, v, w, r, m, i, j, ht, hr, hs, _packed(params, P), rolling=int(rolling), capillary=int(capillary),
                lever=int(lever), threads=int(threads()))


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def _pair(static, reference, x, v, w, r, m, i, j, ht, hr, hs, params):
    return _ffi(static, x, v, w, r, m, i, j, ht, hr, hs, params)


@_pair.defjvp
def _pair_jvp(static, reference, primals, tangents):
    out = _pair(static, reference, *primals)
    _, t_out = jax.jvp(reference, primals, tangents)
    return out, t_out


def pair_forces(x, v, w, r, m, i, j, ht, hr, hs, params, *, laws, reference):
    """Forces and torques of every pair of the list, summed per particle, by the compiled kernel.

    Args:
      x [m], v [m/s], w [rad/s]: (N, 3), the particle dtype P. r [m], m [kg]: (N,), P.
      i, j: Pair list (C,) int32, padded with N. ht [m], hr [rad], hs [-]: tangential spring,
        rolling spring and sliding flag (C, 3), (C, 3), (C,), in the law dtype Q.
      params: `Params` (its dt [s] is the time step).
      laws: The law table (`jaxdem.contact.laws.Laws`, static), of entries in `KERNEL_ENTRIES`.
      reference: The pure-JAX function of the same arguments and results (the tangent's source).

    Returns:
      (force and torque per particle (N, 6) [N, N m], new ht, hr, hs, stats (2,) = (largest
      overlap / smaller radius [-], number of touching pairs)).
    """
    return _pair(_pair_flags(laws), reference, x, v, w, r, m, i, j, ht, hr, hs, params)


#: Order of the wall kernel's scalar parameter vector (the enum `WallPrm` in pair_forces.cc). The
#: table fills the coefficient slots: the sliding coefficient ("fricd" slot) is the "wall_sliding"
#: entry's field, the wall rolling coefficient ("fricr_wall" slot) the "rolling_wall" entry's field
#: (fricd, fricr_wall) or fricr under "same".
WALL_PRM_FIELDS = ("bulk_modulus", "NORMK", "SHEARK", "NDAMP", "TDAMP", "frics", "fricd", "fricr_wall", "rdamp",
                   "dt", "rolling_lever")


def supported_walls(config, walls) -> bool:
    """Whether the wall kernel covers `walls` (planes and cylinders only) and the laws of `config`."""
    if walls.counts[2] or not _implements(config.laws, ("rolling_wall", "capillary_wall")):
        return False
    return supported(config)


def _wall_flags(laws) -> tuple[bool, str, str, bool]:
    """(rolling slot on, the wall rolling coefficient's field, the sliding coefficient's field, fixed
    lever on walls) of the table."""
    own = laws.entry("rolling_wall").own
    roll = laws.entry("rolling_wall").field if own else "fricr"
    return (laws.rolling_on, roll, laws.entry("wall_sliding").dynamic,
            laws.entry("rolling").lever == "fixed" and not own)


def _wall_packed(params, dtype, roll, slide):
    p = params
    vals = [p.bulk_modulus(), p.NORMK, p.SHEARK, p.NDAMP, p.TDAMP, p.frics, getattr(p, slide),
            getattr(p, roll), p.rdamp, p.dt, p.rolling_lever]
    return jnp.stack([jnp.asarray(v, dtype) for v in vals])


def _wall_ffi(static, acc, x, v, w, r, m, active, wp, ww, ht, hr, hs, walls, params):
    rolling, roll, slide, lever = static
    P, Q = x.dtype, ht.dtype
    N, E, W = x.shape[0], wp.shape[0], walls.counts[0] + walls.counts[1]
    out = (jax.ShapeDtypeStruct((N, 6), P), jax.ShapeDtypeStruct((E, 3), Q), jax.ShapeDtypeStruct((E, 3), Q),
           jax.ShapeDtypeStruct((E,), Q), jax.ShapeDtypeStruct((E, 3), P), jax.ShapeDtypeStruct((W, 3), P),
           jax.ShapeDtypeStruct((1,), P))
    # The history and the per-particle sums are updated in place.
    call = jax.ffi.ffi_call(_WALL_TARGET, out, vmap_method="sequential",
                            input_output_aliases={8: 1, 9: 2, 10: 3, 21: 0})
    wl = walls
    cast = lambda a: jnp.asarray(a, P)
    return call(x, v, w, r, m, active, wp, ww, ht, hr, hs, cast(wl.plane_point), cast(wl.plane_normal),
                cast(wl.plane_velocity), cast(wl.cyl_base), cast(wl.cyl_axis), cast(wl.cyl_radius),
                cast(wl.cyl_length), cast(wl.cyl_side), cast(wl.cyl_velocity), _wall_packed(params, P, roll, slide),
                acc, rolling=int(rolling), lever=int(lever))


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def _walls(static, reference, acc, x, v, w, r, m, active, wp, ww, ht, hr, hs, walls, params):
    return _wall_ffi(static, acc, x, v, w, r, m, active, wp, ww, ht, hr, hs, walls, params)


@_walls.defjvp
def _walls_jvp(static, reference, primals, tangents):
    out = _walls(static, reference, *primals)
    _, t_out = jax.jvp(reference, primals, tangents)
    return out, t_out


def wall_forces(acc, x, v, w, r, m, active, wall_p, wall_w, ht, hr, hs, walls, params, *, laws, reference):
    """Forces and torques of every (particle, wall) entry on planes and cylinders, by the kernel.

    Args:
      acc: Forces [N] and torques [N m] per particle so far (N, 6); the walls' are added to it.
      x [m], v [m/s], w [rad/s]: (N, 3); r [m], m [kg]: (N,); active: (N,) bool.
      wall_p, wall_w: (particle, global wall index) entries (E,) int32, sorted, padded with N.
      ht [m], hr [rad], hs [-]: the entries' history, (E, 3), (E, 3), (E,), law dtype.
      walls: `jaxdem.walls.Walls` without triangles. params: `Params` (dt [s] the time step).
      laws: The law table (static), of entries in `KERNEL_ENTRIES`. reference: Pure-JAX function of
        the same arguments and results.

    Returns:
      (acc plus the walls' forces and torques (N, 6), new ht, hr, hs, force of each entry on its particle
      [N] (E, 3), force of the particles on each wall [N] (W, 3), (largest overlap / radius,)).
    """
    return _walls(_wall_flags(laws), reference, acc, x, v, w, r, m, active, wall_p, wall_w, ht, hr, hs, walls, params)
