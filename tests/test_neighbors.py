"""Neighbour list vs brute force; history across rebuilds; overflow regrowth; lost grains."""


import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem import neighbors, simulate
from jaxdem.params import make_params
from jaxdem.state import make_state
from jaxdem.walls import make_walls


def _random_packing(n=400, seed=1):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.5e-3, 1.5e-3, (n, 3))
    r = rng.choice([0.13e-3, 0.18e-3, 0.23e-3], n)
    return x, r


def test_pair_list_matches_brute_force():
    x, r = _random_packing()
    state, config = make_state(x, r, box_lo=(-2e-3,) * 3, box_hi=(2e-3,) * 3)
    spec = config.neighbors
    got = {(int(i), int(j)) for i, j in zip(np.asarray(state.pairs.i), np.asarray(state.pairs.j)) if i < len(r)}
    want = neighbors.brute_force_pairs(np.asarray(state.position), np.asarray(state.radius), spec.skin)
    # Ignore pairs within float32 round-off of the reach.
    d = lambda p: np.linalg.norm(x[p[0]] - x[p[1]]) - (r[p[0]] + r[p[1]] + spec.skin)
    sym = {p for p in got ^ want if abs(d(p)) > 1e-9}
    assert not sym and len(want) > 100
    assert int(state.pairs.count) == len(got)
    # Sorted by (i, j), so a history remap is a binary search.
    keys = np.asarray(state.pairs.i).astype(np.int64) * (len(r) + 1) + np.asarray(state.pairs.j)
    assert np.all(np.diff(keys) >= 0)


@pytest.mark.parametrize("case", ["cells", "all pairs", "boundary"])
def test_candidate_allocation_equals_jax_md_allocate(case):
    """The adapter's allocation (host-sized, one jitted update) gives jax-md's own allocate: the
    same cell and candidate capacities and the same candidate pairs, for a cell list, for a box
    under 3 cells (all pairs) and where jax-md counts the cell occupancy on a coarser grid than it
    fills (float32 rounding of its cell size; two grains then overflow a 1-slot cell)."""
    rng = np.random.default_rng(3)
    r, lo, hi = 2e-4, -1e-4, None
    if case == "boundary":
        r, lo, hi = 1.8e-4, -2e-3, 2e-3
        x = np.array([[1.5e-3, 1.5e-3, 1.5e-3], [-1.5e-3, -1.5e-3, 1.5e-3], [-2.1e-4, 0, 0], [2.1e-4, 0, 0]])
        rng_extra = 1.2427e-4
    else:
        side = 6e-3 if case == "cells" else 1e-3
        x = rng.uniform(0, side, (400 if case == "cells" else 30, 3))
        hi, rng_extra = side + 1e-4, 0.0
    n = len(x)
    spec = neighbors.NeighborSpec(box_lo=(lo,) * 3, box_hi=(hi,) * 3, r_max=r, interaction_range=rng_extra,
                                  skin=0.25 * r, pair_capacity=0)
    xs = neighbors._shifted(jnp.asarray(x, jnp.float32), jnp.ones(n, bool), spec)
    for extra in (0, 3):
        ref = neighbors._neighbor_fns(neighbors._fns_key(spec)).allocate(xs, extra_capacity=extra)
        got = neighbors._allocate_candidates(xs, spec, extra)
        assert (got.cell_list_capacity, got.max_occupancy) == (ref.cell_list_capacity, ref.max_occupancy)
        assert got.idx.shape == ref.idx.shape and bool(got.did_buffer_overflow) == bool(ref.did_buffer_overflow)
        pairs = lambda nl: {tuple(p) for p in np.asarray(nl.idx).T.tolist() if p[0] < n}
        assert pairs(got) == pairs(ref)
        if case != "boundary":
            assert len(pairs(ref)) > 10
    if case == "all pairs":
        assert ref.cell_list_capacity is None
    if case == "boundary":
        assert bool(neighbors._neighbor_fns(neighbors._fns_key(spec)).allocate(xs).did_buffer_overflow)


def test_all_pairs_candidates_in_float64_raise_no_dtype_warning():
    """A box under 3 cells (all pairs) under 64-bit JAX: the candidates equal the brute-force set
    within jax-md's cutoff, overflow is flagged when the buffer is short, and no int64 -> int32
    scatter warning (which JAX deprecates towards an error) is raised."""
    import warnings

    x64 = bool(jax.config.jax_enable_x64)
    jax.config.update("jax_enable_x64", True)
    try:
        rng = np.random.default_rng(5)
        x = rng.uniform(0, 1e-3, (30, 3))
        r = 2e-4
        spec = neighbors.NeighborSpec(box_lo=(-1e-4,) * 3, box_hi=(1.1e-3,) * 3, r_max=r, interaction_range=0.0,
                                      skin=0.25 * r, pair_capacity=0)
        with warnings.catch_warnings():
            warnings.simplefilter("error", FutureWarning)
            xs = neighbors._shifted(jnp.asarray(x), jnp.ones(len(x), bool), spec)
            got = neighbors._allocate_candidates(xs, spec, 0)
            cutoff = neighbors._jaxmd_cutoff_and_box(spec, True)[0]
            d2 = np.sum((np.asarray(xs)[:, None] - np.asarray(xs)[None]) ** 2, axis=-1)
            want = {(j, i) for i in range(len(x)) for j in range(i) if d2[i, j] < cutoff**2}
            pairs = {tuple(p) for p in np.asarray(got.idx).T.tolist() if p[0] < len(x)}
            assert pairs == want and len(want) > 10 and not bool(got.did_buffer_overflow)
            short = got.set(idx=got.idx[:, : len(want) - 1], max_occupancy=len(want) - 1)
            again = neighbors._update_candidates(short.set(reference_position=jnp.full_like(xs, jnp.inf)), xs)
            assert bool(again.did_buffer_overflow)
    finally:
        jax.config.update("jax_enable_x64", x64)


@pytest.mark.slow  # default-suite budget; test_pair_list_matches_brute_force stays in the default set
def test_rebuilt_list_matches_brute_force_after_motion():
    from jaxdem.scenarios import column
    state, config, p, _ = column.build("small", n_particles=300, drop_velocity=1.0)
    s, config, info = simulate.run(state, p, config, 15000, chunk=5000, progress=False)
    assert int(s.pairs.rebuilds) > 0
    # Every touching pair must be in the list (the skin guarantees it between rebuilds).
    xs, rs = np.asarray(s.position, float), np.asarray(s.radius, float)
    act = np.asarray(s.active)
    touching = {q for q in neighbors.brute_force_pairs(xs, rs, 0.0) if act[q[0]] and act[q[1]]}
    assert len(touching) > 20
    got = {(int(i), int(j)) for i, j in zip(np.asarray(s.pairs.i), np.asarray(s.pairs.j)) if i < len(rs)}
    assert touching <= got


def _sliding_pair(extra=()):
    """Two grains pressed together and sheared, plus optional spectators."""
    r = 2e-4
    x = [[0.0, 0.0, 0.0], [0.0, 0.0, 2 * r * 0.9999]] + list(extra)
    v = np.zeros((len(x), 3))
    v[1] = (0.02, 0.0, -0.05)  # pressed together (for about 10 steps) and sheared
    v[0] = (0.0, 0.0, 0.05)
    state, config = make_state(x, [r] * len(x), velocity=v, box_lo=(-3e-3,) * 3, box_hi=(3e-3,) * 3)
    p = simulate.resolve_params(make_params(gravity=(0, 0, 0), NDAMP=0.0, fric=0.6), state.radius)
    return state, config, p


def test_tangential_history_continuous_across_forced_rebuild():
    extra = [[1e-3, 1e-3, 0.0], [-1e-3, 1e-3, 0.0], [1e-3, -1e-3, 0.5e-3]]
    state, config, p = _sliding_pair(extra)
    s = simulate.rollout(state, p, config, 4)  # spring loaded, contact still sticking
    k = int(np.argmax((np.asarray(s.pairs.i) == 0) & (np.asarray(s.pairs.j) == 1)))
    assert float(jnp.linalg.norm(s.pair_history["tangential"][k])) > 0
    # Reference: no rebuild. Test: force a rebuild with the spectators' pairs moved around.
    ref = simulate.step(s, p, config)
    reb = simulate.step(s, p, config, force_rebuild=jnp.asarray(True))
    assert int(reb.pairs.rebuilds) == int(s.pairs.rebuilds) + 1
    np.testing.assert_allclose(np.asarray(reb.velocity), np.asarray(ref.velocity), rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(np.asarray(reb.angular_velocity), np.asarray(ref.angular_velocity), rtol=1e-6, atol=1e-9)
    # The history really matters: dropping it changes the result (the test can fail).
    wiped = s.replace(pair_history=jax.tree_util.tree_map(jnp.zeros_like, s.pair_history))
    bad = simulate.step(wiped, p, config)
    assert not np.allclose(np.asarray(bad.angular_velocity), np.asarray(ref.angular_velocity), rtol=1e-3)


def test_history_remap_moves_entries_by_key():
    state, config, p = _sliding_pair([[1e-3, 0, 0]])
    old = state.pairs
    hist = {"h": jnp.arange(old.i.shape[0], dtype=jnp.float32)}
    N = state.n
    # A new list with the same pairs in a different (re-sorted) capacity.
    new, spec = neighbors.allocate(state.position, state.radius, state.active,
                                   __import__("dataclasses").replace(config.neighbors, pair_capacity=old.i.shape[0] + 7),
                                   walls=state.walls)
    out = neighbors.remap_history(old, new, hist, N)["h"]
    for q in range(new.i.shape[0]):
        i, j = int(new.i[q]), int(new.j[q])
        if i < N:
            src = int(np.argmax((np.asarray(old.i) == i) & (np.asarray(old.j) == j)))
            assert float(out[q]) == float(hist["h"][src])
        else:
            assert float(out[q]) == 0.0


def test_overflow_regrows_and_matches_unconstrained_run():
    x, r = _random_packing(n=200, seed=4)
    x *= 0.6
    state, config = make_state(x, r, box_lo=(-3e-3,) * 3, box_hi=(3e-3,) * 3,
                               velocity=np.random.default_rng(1).normal(0, 0.3, x.shape))
    p = simulate.resolve_params(make_params(gravity=(0, 0, 0)), state.radius)
    ref, _, _ = simulate.run(state, p, config, 600, chunk=300, progress=False)
    # Shrink the pair capacity below the need: the first chunk overflows and is re-run.
    import dataclasses
    small = dataclasses.replace(config.neighbors, pair_capacity=8)
    pl, small = neighbors.allocate(state.position, state.radius, state.active, small, walls=state.walls,
                                   min_pairs_per_particle=0.0)
    small = dataclasses.replace(small, pair_capacity=8)
    pl, small = neighbors.allocate(state.position, state.radius, state.active, small, walls=state.walls,
                                   capacity_factor=0.0, min_pairs_per_particle=0.0)
    from jaxdem.contact.model import zero_history
    st2 = state.replace(pairs=pl, pair_history=zero_history((small.pair_capacity,), jnp.float32))
    cfg2 = dataclasses.replace(config, neighbors=small)
    assert bool(pl.overflow)
    st2 = st2.replace(pairs=dataclasses.replace(pl, overflow=jnp.asarray(False)))
    out, cfg_out, info = simulate.run(st2, p, cfg2, 600, chunk=300, progress=False)
    assert info["regrows"] >= 1 and cfg_out.neighbors.pair_capacity > 8
    np.testing.assert_allclose(np.asarray(out.position), np.asarray(ref.position), rtol=0, atol=1e-9)


def test_grain_leaving_domain_is_reported_not_lost_silently():
    walls = make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, 1))])
    state, config = make_state([[0, 0, 1e-3], [1e-3, 0, 1e-3]], [1e-4, 1e-4], velocity=[[0, 0, 0], [5.0, 0, 0]],
                               walls=walls, box_lo=(-2e-3, -2e-3, -1e-3), box_hi=(2e-3, 2e-3, 3e-3))
    p = simulate.resolve_params(make_params(), state.radius)
    s, _, info = simulate.run(state, p, config, 5000, chunk=1000, progress=False)
    assert info["lost_particles"] == 1
    assert bool(s.active[0]) and not bool(s.active[1])


def _piston_bed(wall_skin=None, n=200):
    """Grains on a lattice under a plane piston moving down into them (gravity off)."""
    r = 1.5e-4
    g = np.arange(-1.2e-3, 1.21e-3, 4.2 * r)
    X, Y, Z = np.meshgrid(g, g, np.arange(0.0, 1.0e-3, 4.2 * r), indexing="ij")
    x = np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1)[:n]
    walls = make_walls(planes=[dict(point=(0, 0, -2 * r), normal=(0, 0, 1)),
                               dict(point=(0, 0, 1.3e-3), normal=(0, 0, -1), velocity=(0, 0, -2.0))])
    state, config = make_state(x, np.full(len(x), r), walls=walls, box_lo=(-2e-3, -2e-3, -1e-3),
                               box_hi=(2e-3, 2e-3, 2e-3), wall_skin=wall_skin)
    p = simulate.resolve_params(make_params(gravity=(0, 0, 0)), state.radius)
    return state, config, p


def test_wall_skin_rebuilds_less_and_misses_no_wall_contact():
    """A wider wall skin: entries reach wall_skin from each wall, a wall moving less than
    wall_skin/2 does not force a rebuild, the pairs and the wall entries are rebuilt on their own
    schedules, and a piston pushed into a bed moves the grains as with the grain skin (a missed
    wall contact would change their paths)."""
    state, config, p = _piston_bed()
    skin = config.neighbors.skin
    wide, wcfg, _ = _piston_bed(wall_skin=4 * skin)
    assert wcfg.neighbors.wall_skin == pytest.approx(4 * skin) and wcfg.neighbors.wall_reach > config.neighbors.wall_reach
    assert int(wide.pairs.wall_count) >= int(state.pairs.wall_count)
    moved = lambda s, dz: dataclasses.replace(s.walls, plane_point=s.walls.plane_point.at[1, 2].add(dz))
    dz = -0.75 * skin  # more than skin/2, less than wall_skin/2
    assert bool(neighbors.needs_rebuild(state.pairs, state.position, config.neighbors, moved(state, dz)))
    assert not bool(neighbors.needs_rebuild(wide.pairs, wide.position, wcfg.neighbors, moved(wide, dz)))
    n = int(0.6 * skin / 2.0 / float(p.dt)) * 40  # the piston travels about 12 skins
    a, _, _ = simulate.run(state, p, config, n, chunk=n // 4, progress=False)
    b, _, _ = simulate.run(wide, p, wcfg, n, chunk=n // 4, progress=False)
    assert float(jnp.max(a.position[:, 2])) < float(jnp.max(state.position[:, 2])) - 2e-4  # the piston pushed the bed
    assert int(b.pairs.rebuilds) <= int(a.pairs.rebuilds)
    # The pairs and the wall entries were rebuilt on their own schedules.
    assert int(a.pairs.wall_rebuilds) == int(a.pairs.rebuilds)
    assert 0 < int(b.pairs.wall_rebuilds) < int(b.pairs.rebuilds)
    assert not np.array_equal(np.asarray(b.pairs.reference_position), np.asarray(b.pairs.wall_reference_position))
    np.testing.assert_array_equal(np.asarray(a.pairs.reference_position), np.asarray(a.pairs.wall_reference_position))
    np.testing.assert_allclose(np.asarray(b.position), np.asarray(a.position), rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(b.velocity), np.asarray(a.velocity), rtol=0, atol=1e-5)
    with pytest.raises(ValueError, match="wall_skin"):
        _piston_bed(wall_skin=0.5 * skin)
