"""DEM-FEM coupling: triangle search, surfaces, sphere on an FEM plate, momentum balance."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem import neighbors as nb
from jaxdem.state import make_state
from jaxdem.walls import make_walls


def _grid_quads(n, size, z=0.0):
    g = np.linspace(-size / 2, size / 2, n + 1)
    X, Y = np.meshgrid(g, g, indexing="ij")
    nodes = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], 1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    q = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)
    return nodes, q


def _entries(state):
    p, w = np.asarray(state.pairs.wall_p), np.asarray(state.pairs.wall_w)
    ok = p < state.n
    return set(zip(p[ok].tolist(), w[ok].tolist()))


def test_triangle_grid_search_equals_dense_search(monkeypatch):
    from jaxdem.walls import quads_to_triangles

    nodes, q = _grid_quads(16, 6e-3)  # 512 triangles: above DENSE_TRIANGLES
    tri, _ = quads_to_triangles(nodes, q)
    rng = np.random.default_rng(1)
    n = 300
    x = np.column_stack([rng.uniform(-3.5e-3, 3.5e-3, n), rng.uniform(-3.5e-3, 3.5e-3, n), rng.uniform(2.05e-4, 3.5e-4, n)])
    r = np.full(n, 2e-4)
    walls = make_walls(planes=[dict(point=(0, 0, -1e-3), normal=(0, 0, 1))], triangles=tri)
    kw = dict(box_lo=(-4e-3, -4e-3, -1e-3), box_hi=(4e-3, 4e-3, 3e-3))
    grid_state, grid_cfg = make_state(x, r, walls=walls, **kw)
    assert grid_cfg.neighbors.tri_grids  # the grid path was taken
    monkeypatch.setattr(nb, "DENSE_TRIANGLES", 10**6)
    dense_state, dense_cfg = make_state(x, r, walls=walls, **kw)
    assert not dense_cfg.neighbors.tri_grids
    got, want = _entries(grid_state), _entries(dense_state)
    # The grid keeps every triangle the dense test keeps (it may keep a few more, by bounding sphere).
    assert want <= got, sorted(want - got)[:10]
    assert len(want) > 200 and len(got) == len(want), (len(want), len(got))
    # and the plane entries are identical
    assert {e for e in got if e[1] == 0} == {e for e in want if e[1] == 0}


def test_large_faces_go_to_a_coarser_grid_and_the_search_still_equals_the_dense_one(monkeypatch):
    """A fine floor (512 triangles) beside a coarsely meshed wall (8 triangles, 6x the floor's
    circumradius): the large ones are binned on their own grid, the floor's cells stay narrow,
    and the entries are the dense search's."""
    from jaxdem.walls import quads_to_triangles

    fn, fq = _grid_quads(16, 6e-3)
    wn, wq = _grid_quads(2, 6e-3)
    wn = wn[:, [2, 1, 0]] + np.array([-3.0e-3, 0.0, 3.0e-3])  # the plane x = -3 mm, z in (0, 6) mm
    tf, _ = quads_to_triangles(fn, fq)
    tw, _ = quads_to_triangles(wn, wq)
    rng = np.random.default_rng(2)
    n = 400
    x = np.column_stack([rng.uniform(-2.8e-3, 2.8e-3, n), rng.uniform(-2.8e-3, 2.8e-3, n), rng.uniform(2.05e-4, 2.0e-3, n)])
    x[: n // 3, 0] = rng.uniform(-2.8e-3, -2.76e-3, n // 3)  # a third within reach of the wall
    r = np.full(n, 2e-4)
    walls = make_walls(triangles=np.concatenate([tf, tw]), triangle_surface=[0] * len(tf) + [1] * len(tw))
    kw = dict(box_lo=(-4e-3, -4e-3, -1e-3), box_hi=(4e-3, 4e-3, 7e-3))
    grid_state, grid_cfg = make_state(x, r, walls=walls, **kw)
    fine, coarse = grid_cfg.neighbors.tri_grids  # two size classes
    assert fine.cell_size < 0.5 * coarse.cell_size  # the floor's cells did not widen
    monkeypatch.setattr(nb, "DENSE_TRIANGLES", 10**6)
    dense_state, _ = make_state(x, r, walls=walls, **kw)
    got, want = _entries(grid_state), _entries(dense_state)
    n_wall = sum(1 for e in want if e[1] >= len(tf))
    assert n_wall > 10 and len(want) > 100
    assert got == want, (sorted(want - got)[:10], sorted(got - want)[:10])


def test_surface_ids_give_one_contact_per_surface():
    from jaxdem import simulate
    from jaxdem.params import make_params
    from jaxdem.walls import quads_to_triangles

    # A grain in the concave corner of a floor (z = 0) and a wall (x = 0), both triangulated.
    fn, fq = _grid_quads(2, 4e-3)
    wn = fn[:, [2, 1, 0]]  # the same grid in the plane x = 0
    tf, _ = quads_to_triangles(fn, fq)
    tw, _ = quads_to_triangles(wn, fq)
    R = 2e-4
    x = [[R * 0.999, 0.3e-3, R * 0.999]]
    kw = dict(box_lo=(-2e-3,) * 3, box_hi=(2e-3,) * 3, rotation=False)
    p = None
    forces = {}
    for name, surf in (("one", [0] * 16), ("two", [0] * 8 + [1] * 8)):
        walls = make_walls(triangles=np.concatenate([tf, tw]), triangle_surface=surf)
        s, c = make_state(x, [R], walls=walls, **kw)
        p = simulate.resolve_params(make_params(gravity=(0, 0, 0)), s.radius)
        from jaxdem.forces import compute_forces
        forces[name] = np.asarray(compute_forces(s, p, c, p.dt).force[0])
    f1, f2 = forces["one"], forces["two"]
    # One surface: only the deeper face pushes; two surfaces: both push, equally here.
    assert (f1[0] > 0) != (f1[2] > 0)
    assert f2[0] > 0 and f2[2] > 0 and f2[0] == pytest.approx(f2[2], rel=1e-4)


def _plate_setup(fixed, dtype="float64", v0=-0.3, material=None, gravity=(0.0, 0.0, 0.0)):
    from jaxdem import fem, simulate
    from jaxdem.coupling import CoupledState, make_coupling
    from jaxdem.params import make_params

    jdt = jnp.float64 if dtype == "float64" else jnp.float32
    mesh = fem.box_mesh((4e-3, 4e-3, 1e-3), (4, 4, 1), origin=(-2e-3, -2e-3, -1e-3))
    model = fem.make_model(mesh, fixed_nodes={"zmin": "xyz"} if fixed else None, dtype=jdt)
    mat = material or fem.named_material("steel", dtype=jdt)
    coupling, tri = make_coupling(model, mat, mesh.face_sets["zmax"], dtype=jdt)
    R = 2e-4
    walls = make_walls(triangles=mesh.nodes[tri])
    st, cfg = make_state([[0.1e-3, 0.2e-3, R * 1.02]], [R], velocity=[[0.05, 0.0, v0]], walls=walls,
                         box_lo=(-3e-3, -3e-3, -1e-3), box_hi=(3e-3, 3e-3, 2e-3), dtype=dtype)
    p = simulate.resolve_params(make_params(jdt, gravity=gravity), st.radius)
    p = p.replace(dt=min(float(p.dt), 0.5 * fem.stable_time_step(model, mat)))
    return CoupledState(dem=st, fem=fem.make_fem_state(model)), p, coupling, cfg


@pytest.mark.slow
def test_sphere_bounces_on_stiff_fem_plate_like_on_a_rigid_wall():
    """(Slow set only to keep the default suite under 15 min, about 16 s; the coupling stays in the
    default suite through exact momentum conservation, the coupled FD derivatives and the SHPB
    contract test.)"""
    from jaxdem import simulate
    from jaxdem.coupling import coupled_advance

    with jax.enable_x64(True):
        cs, p, coupling, cfg = _plate_setup(fixed=True)
        n = int(2.5e-4 / float(p.dt))
        out = coupled_advance(cs, p, coupling, cfg, n)
        # The same grain against a rigid plane at z = 0 with the same laws.
        walls = make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, 1))])
        st, c2 = make_state(np.asarray(cs.dem.position), np.asarray(cs.dem.radius),
                            velocity=np.asarray(cs.dem.velocity), walls=walls,
                            box_lo=(-3e-3, -3e-3, -1e-3), box_hi=(3e-3, 3e-3, 2e-3), dtype="float64")
        ref = simulate.advance(st, p, c2, n)
        vz_fem, vz_rigid = float(out.dem.velocity[0, 2]), float(ref.velocity[0, 2])
        assert vz_rigid > 0.02  # it bounced (NDAMP 0.7: e ~ 0.2)
        assert vz_fem == pytest.approx(vz_rigid, rel=0.03)
        assert float(out.dem.velocity[0, 0]) == pytest.approx(float(ref.velocity[0, 0]), rel=0.03)


def test_grain_plus_free_plate_momentum_is_conserved_exactly():
    from jaxdem.coupling import coupled_advance, total_momentum

    with jax.enable_x64(True):
        # A soft, free plate: it takes a visible share of the impulse.
        from jaxdem import fem
        mat = fem.make_material(2e8, 0.3, 2000.0, dtype=jnp.float64)
        cs, p, coupling, cfg = _plate_setup(fixed=False, material=mat)
        p0 = np.asarray(total_momentum(cs, p, coupling))
        out = coupled_advance(cs, p, coupling, cfg, int(2.5e-4 / float(p.dt)))
        p1 = np.asarray(total_momentum(out, p, coupling))
        m_grain = 4 / 3 * np.pi * (2e-4) ** 3 * float(p.density)
        scale = m_grain * 0.3
        assert float(out.dem.velocity[0, 2]) > 0  # the grain bounced
        assert np.max(np.abs(np.asarray(out.fem.velocity))) > 1e-4  # and the plate moved
        np.testing.assert_allclose(p1, p0, atol=1e-9 * scale)


def test_coupled_forward_derivatives_match_central_differences():
    """d(rebound velocity)/d(plate E, NDAMP, fricd) of a grain on a soft FEM plate: jvp = central FD."""
    import dataclasses

    from jaxdem import fem
    from jaxdem.coupling import coupled_advance

    with jax.enable_x64(True):
        mat = fem.make_material(5e7, 0.3, 2000.0, dtype=jnp.float64)
        cs, p, coupling, cfg = _plate_setup(fixed=True, material=mat)
        n = int(2.0e-4 / float(p.dt))

        def f(E, ndamp, fricd):
            m2 = dataclasses.replace(coupling.material, youngs_modulus=jnp.reshape(E, (1,)))
            out = coupled_advance(cs, p.replace(NDAMP=ndamp, fricd=fricd), dataclasses.replace(coupling, material=m2),
                                  cfg, n)
            return out.dem.velocity[0, 2] + out.dem.velocity[0, 0]

        x0 = (jnp.float64(5e7), jnp.float64(0.7), jnp.float64(0.3))
        for k, h in enumerate((5e7 * 1e-6, 1e-6, 1e-6)):
            tang = tuple(jnp.float64(1.0 if q == k else 0.0) for q in range(3))
            _, d = jax.jvp(f, x0, tang)
            xp = tuple(x + (h if q == k else 0.0) for q, x in enumerate(x0))
            xm = tuple(x - (h if q == k else 0.0) for q, x in enumerate(x0))
            fd = (f(*xp) - f(*xm)) / (2 * h)
            assert abs(float(d)) > 0, k
            assert float(d) == pytest.approx(float(fd), rel=1e-4), k


def test_dashpot_on_a_light_soft_face_uses_the_reduced_mass_and_stays_stable():
    """A large grain dropped gently on a thin polyolefin membrane whose nodes are ~100x lighter
    than the grain, at a time step set by something stiffer (as a steel bar sets the SHPB's): with
    the grain's mass alone the wall dashpot is c dt / m_node > 2, explicitly unstable (the nodes
    reach km/s and throw the grain out of the domain); with the reduced mass of grain and face the
    membrane rings at a fraction of a m/s and keeps the grain. The inverse masses the coupling
    hands to the walls are the lumped nodal masses' (0 at held nodes)."""
    from jaxdem import fem, simulate
    from jaxdem.coupling import CoupledState, coupled_advance, face_inverse_mass, make_coupling
    from jaxdem.params import make_params

    with jax.enable_x64(True):
        mesh = fem.box_mesh((2e-3, 2e-3, 0.1e-3), (8, 8, 1), origin=(-1e-3, -1e-3, -0.1e-3))
        model = fem.make_model(mesh, fixed_nodes={"zmin": "xyz"}, dtype=jnp.float64)
        mat = fem.named_material("polyolefin", dtype=jnp.float64)
        coupling, tri = make_coupling(model, mat, mesh.face_sets["zmax"], dtype=jnp.float64)
        R = 4e-4
        walls = make_walls(triangles=mesh.nodes[tri])
        st, cfg = make_state([[0.0, 0.0, R * 0.999]], [R], walls=walls, box_lo=(-2e-3, -2e-3, -1e-3),
                             box_hi=(2e-3, 2e-3, 2e-3), dtype="float64")
        p = simulate.resolve_params(make_params(jnp.float64, gravity=(0, 0, -9.81)), st.radius).replace(dt=7e-8)
        m_node = np.asarray(fem.nodal_mass(model, mat))
        m_grain = 4 / 3 * np.pi * R**3 * float(p.density)
        top = np.unique(tri)
        assert m_grain > 100 * m_node[top].max()
        np.testing.assert_allclose(np.asarray(face_inverse_mass(coupling)), 1.0 / m_node[tri], rtol=1e-12)
        kn = float(p.bulk_modulus()) * R * float(p.NORMK)
        assert 2 * float(p.NDAMP) * np.sqrt(m_grain * kn) * float(p.dt) / m_node[top].min() > 2
        cs = CoupledState(dem=st, fem=fem.make_fem_state(model))
        out = coupled_advance(cs, p, coupling, cfg, int(5e-4 / float(p.dt)))
        v_nodes = float(np.max(np.abs(np.asarray(out.fem.velocity))))
        assert bool(out.dem.active[0]) and np.all(np.isfinite(np.asarray(out.dem.position)))
        assert v_nodes < 2.0, v_nodes
        assert float(out.dem.position[0, 2]) < 1.2 * R  # still on the membrane
        held = dataclasses.replace(coupling, model=dataclasses.replace(model, fixed=jnp.ones_like(model.fixed)))
        assert not np.any(np.asarray(face_inverse_mass(held)))
