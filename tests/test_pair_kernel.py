"""The compiled CPU pair and wall kernels against the pure-JAX reference laws.

Random pair sets (many touching, some bridged, padding slots, histories that slip and stick):
float64 results equal to 1e-12, float32 and mixed to float32 rounding; derivatives through the
kernel path (custom_jvp) against central finite differences; `vmap`.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem
from jaxdem import pair_kernel as K
from jaxdem.forces import pair_reference, wall_reference
from jaxdem.neighbors import NeighborSpec
from jaxdem.params import make_params
from jaxdem.state import Config
from jaxdem.walls import make_walls

# The project's install builds the kernel; only an explicit JAXDEM_PAIR_KERNEL=jax skips these.
pytestmark = pytest.mark.skipif(not K.available() and K.unavailable_reason() == "JAXDEM_PAIR_KERNEL=jax",
                                reason="pure-JAX path requested")


@pytest.fixture(autouse=True, scope="module")
def _x64():
    jaxdem.enable_float64()


def test_kernel_is_built():
    assert K.available(), K.unavailable_reason()

SPEC = NeighborSpec((0, 0, 0), (1, 1, 1), 2.3e-4, 0.0, 1e-5, 0)


def _dtypes(mode):
    return (jnp.float32 if mode == "float32" else jnp.float64), (jnp.float64 if mode == "float64" else jnp.float32)


def _pair_case(mode, seed=0, N=300, C=2500, pad=100, speed=1.0, **prm):
    rng = np.random.default_rng(seed)
    P, Q = _dtypes(mode)
    r = rng.uniform(1.3e-4, 2.3e-4, N)
    x = rng.uniform(0, 3e-3, (N, 3))
    i = rng.integers(0, N, C)
    j = rng.integers(0, N, C)
    keep = i != j
    i, j = np.minimum(i, j)[keep], np.maximum(i, j)[keep]
    # Place partners at gaps from -5 % to +5 % of a radius (later placements win: some pairs
    # end far apart, as in a real list).
    d = rng.normal(size=(len(i), 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    x[j] = x[i] + d * (r[i] + r[j] + rng.uniform(-0.05, 0.05, len(i)) * r[i])[:, None]
    i = np.concatenate([i, np.full(pad, N)])
    j = np.concatenate([j, np.full(pad, N)])
    C = len(i)
    v = rng.normal(size=(N, 3)) * 1e-2 * speed
    w = rng.normal(size=(N, 3)) * 10 * speed
    ht = rng.normal(size=(C, 3)) * 1e-8 * speed
    hr = rng.normal(size=(C, 3)) * 1e-3 * speed
    hs = (rng.random(C) < 0.3) * 1.0
    params = make_params(dtype=P, dt=1e-7, **prm)
    m = 4 / 3 * np.pi * r**3 * 2650
    args = ([jnp.asarray(a, P) for a in (x, v, w, r, m)] + [jnp.asarray(i, jnp.int32), jnp.asarray(j, jnp.int32)]
            + [jnp.asarray(a, Q) for a in (ht, hr, hs)] + [params])
    return args


def _compare(ref, ker, tol):
    for a, b in zip(ref, ker):
        a, b = np.asarray(a, float), np.asarray(b, float)
        scale = np.max(np.abs(a)) if np.any(a) else 1.0
        assert np.max(np.abs(a - b)) <= tol * scale


@pytest.mark.parametrize("mode,tol", [("float64", 1e-12), ("mixed", 3e-5), ("float32", 3e-5)])
@pytest.mark.parametrize("laws,prm", [({}, {}), (dict(capillary="lsdyna"), {}),
                                      (dict(rolling="spring_lever"), dict(rolling_lever=1e-4)),
                                      (dict(rolling="spring_lever", rolling_wall="same"), dict(rolling_lever=1e-4)),
                                      (dict(rolling_wall="same", wall_sliding="static_dynamic"), {})])
def test_pair_kernel_equals_reference(mode, tol, laws, prm):
    cfg = Config(neighbors=SPEC, dtype=mode, laws=laws)
    assert K.supported(cfg)
    args = _pair_case(mode, **prm)
    ref_fn = functools.partial(pair_reference, cfg)
    ref = jax.jit(ref_fn)(*args)
    ker = jax.jit(lambda *a: K.pair_forces(*a, laws=cfg.laws, reference=ref_fn))(*args)
    assert 0 < float(ref[4][1]) < args[5].shape[0]  # some slots touch, not all
    _compare(ref, ker, tol)


def _wall_case(mode, seed=1, N=400, E=1500, **prm):
    rng = np.random.default_rng(seed)
    P, Q = _dtypes(mode)
    R, L = 3e-3, 4e-3
    walls = make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, 1))],
                       cylinders=[dict(base=(0, 0, 1e-3), axis=(0, 0, 1), radius=R, length=L)], dtype=P)
    r = rng.uniform(1.3e-4, 2.3e-4, N)
    phi = rng.uniform(0, 2 * np.pi, N)
    rho = R - r * rng.uniform(0.9, 1.1, N)
    # heights across the plate, the tube's lower rim (beyond its end: rim contacts) and inside
    z = np.where(rng.random(N) < 0.4, r * rng.uniform(0.9, 1.1, N), rng.uniform(0.5e-3, 5.5e-3, N))
    x = np.stack([rho * np.cos(phi), rho * np.sin(phi), z], 1)
    p = np.sort(rng.integers(0, N, E))
    wl = rng.integers(0, 2, E)
    order = np.lexsort((wl, p))
    p, wl = p[order], wl[order]
    p[-50:] = N  # padding
    v = rng.normal(size=(N, 3)) * 1e-2
    w = rng.normal(size=(N, 3)) * 10
    active = rng.random(N) > 0.05
    ht = rng.normal(size=(E, 3)) * 1e-8
    hr = rng.normal(size=(E, 3)) * 1e-3
    hs = (rng.random(E) < 0.3) * 1.0
    params = make_params(dtype=P, dt=1e-7, **{"frics": 0.5, "fricd": 0.3, **prm})
    m = 4 / 3 * np.pi * r**3 * 2650
    acc = rng.normal(size=(N, 6)) * 1e-6
    return ([jnp.asarray(acc, P)] + [jnp.asarray(a, P) for a in (x, v, w, r, m)]
            + [jnp.asarray(active), jnp.asarray(p, jnp.int32), jnp.asarray(wl, jnp.int32)]
            + [jnp.asarray(a, Q) for a in (ht, hr, hs)] + [walls, params])


@pytest.mark.parametrize("mode,tol", [("float64", 1e-12), ("mixed", 3e-5)])
@pytest.mark.parametrize("laws,prm", [(dict(rolling_wall="own"), dict(fricr_wall=0.2)), ({}, {}),
                                      (dict(rolling="spring_lever"), dict(rolling_lever=1e-4)),
                                      (dict(rolling="spring_lever", rolling_wall="same"), dict(rolling_lever=1e-4)),
                                      (dict(rolling_wall="same", wall_sliding="static_dynamic"), {})])
def test_wall_kernel_equals_reference(mode, tol, laws, prm):
    cfg = Config(neighbors=SPEC, dtype=mode, laws=laws)
    args = _wall_case(mode, **prm)
    assert K.supported_walls(cfg, args[-2])
    ref_fn = functools.partial(wall_reference, cfg)
    ref = jax.jit(ref_fn)(*args)
    ker = jax.jit(lambda *a: K.wall_forces(*a, laws=cfg.laws, reference=ref_fn))(*args)
    assert np.count_nonzero(np.linalg.norm(np.asarray(ref[4]), axis=1)) > 50  # many entries touch
    _compare(ref, ker, tol)


def test_kernel_derivatives_match_finite_differences():
    """Forward mode through the kernel path (primal: kernel, tangent: reference JVP) against
    central differences of the kernel itself, w.r.t. a parameter and the positions."""
    cfg = Config(neighbors=SPEC, dtype="float64")
    # Slow grains and small springs: few contacts near a slip threshold, a kink of the laws.
    args = _pair_case("float64", seed=3, N=120, C=900, pad=10, speed=1e-3)
    ref_fn = functools.partial(pair_reference, cfg)
    rng = np.random.default_rng(11)
    # Random weights (the plain sum of the pair forces is zero by Newton's third law).
    wf = jnp.asarray(rng.normal(size=(args[0].shape[0], 6)) * np.array([1, 1, 1, 1e4, 1e4, 1e4]))
    wh = jnp.asarray(rng.normal(size=args[8].shape))

    def total(fricr, shift):
        a = list(args)
        a[-1] = a[-1].replace(fricr=fricr)
        a[0] = a[0] + shift
        acc, ht, hr, hs, _ = K.pair_forces(*a, laws=cfg.laws, reference=ref_fn)
        return jnp.sum(acc * wf) + 1e-3 * jnp.sum(hr * wh)

    f = jax.jit(total)
    fricr0 = jnp.asarray(0.1)
    dx = jnp.asarray(np.random.default_rng(5).normal(size=args[0].shape) * 1e-9)
    zero = jnp.zeros_like(dx)
    _, d_fricr = jax.jvp(lambda a: f(a, zero), (fricr0,), (jnp.asarray(1.0),))
    _, d_x = jax.jvp(lambda s: f(fricr0, s), (zero,), (dx,))
    h = 1e-4
    fd_fricr = (f(fricr0 + h, zero) - f(fricr0 - h, zero)) / (2 * h)
    eps = 1e-3
    fd_x = (f(fricr0, eps * dx) - f(fricr0, -eps * dx)) / (2 * eps)
    assert abs(float(d_fricr - fd_fricr)) <= 1e-5 * abs(float(fd_fricr)) + 1e-12
    assert abs(float(d_x - fd_x)) <= 1e-4 * abs(float(fd_x)) + 1e-12
    # reverse mode goes through the same rule
    g = jax.grad(lambda a: f(a, zero))(fricr0)
    assert abs(float(g - d_fricr)) <= 1e-9 * abs(float(d_fricr))


def test_kernel_under_vmap_equals_each_member():
    cfg = Config(neighbors=SPEC, dtype="mixed")
    args = _pair_case("mixed", seed=7, N=150, C=1000, pad=10)
    ref_fn = functools.partial(pair_reference, cfg)
    fricr = jnp.asarray([0.05, 0.1, 0.3])

    def one(fr):
        a = list(args)
        a[-1] = a[-1].replace(fricr=fr)
        return K.pair_forces(*a, laws=cfg.laws, reference=ref_fn)[0]

    batched = jax.jit(jax.vmap(one))(fricr)
    for k in range(3):
        np.testing.assert_array_equal(np.asarray(batched[k]), np.asarray(jax.jit(one)(fricr[k])))
