"""Explicit hex8 FEM (jaxdem.fem) against closed forms: patch test, rigid motion, bar waves,
static stretch, hourglass stability, mesh generators, validation, recompilation, derivatives."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem import fem

E_STEEL, NU_STEEL, RHO_STEEL = 210e9, 0.3, 7800.0
C0_STEEL = math.sqrt(E_STEEL / RHO_STEEL)  # 5189 m/s (docs/physics.md §6)


def _distorted_box(n=3, size=0.03, amp=0.2, seed=0):
    """A box mesh whose interior nodes are moved randomly by up to amp * h in each direction."""
    mesh = fem.box_mesh((size, size, size), (n, n, n))
    x = mesh.nodes.copy()
    interior = np.all((x > 1e-9 * size) & (x < size * (1 - 1e-9)), axis=1)
    rng = np.random.default_rng(seed)
    x[interior] += rng.uniform(-amp, amp, (interior.sum(), 3)) * size / n
    return mesh.replace(nodes=x), interior


def _scan(model, mat, state, load_fn, dt, n_steps, record):
    """lax.scan of fem_step with f_ext = load_fn(t) and a per-step record(state)."""
    mass = fem.nodal_mass(model, mat)

    def body(s, n):
        s = fem.fem_step(model, mat, s, load_fn(n * dt), dt, mass=mass)
        return s, record(s)

    return jax.jit(lambda s: jax.lax.scan(body, s, jnp.arange(n_steps)))(state)


def _leapfrog_energy(model, mat, mass, dt):
    """record(state) -> the energy leapfrog conserves exactly for a linear undamped system.

    With the full-step velocity v_n = v_(n-1/2) - dt/2 f_int/m and the modified potential
    u.f/2 - dt^2/8 f.M^-1 f (f = f_int(u) = K u), it is constant to rounding below the limit.
    """

    def record(s):
        f = fem.internal_force(model, mat, s.displacement)
        vn = s.velocity - 0.5 * dt * f / mass[:, None]
        pot = 0.5 * jnp.sum(s.displacement * f) - dt**2 / 8 * jnp.sum(f * f / mass[:, None])
        return fem.kinetic_energy(model, mat, vn, mass) + pot

    return record


# ----------------------------------------------------------------------------------------------
# 1-2. Patch test and rigid-body motion


def test_patch_test_on_distorted_mesh():
    with jax.enable_x64(True):
        mesh, interior = _distorted_box()
        assert mesh.volumes().sum() == pytest.approx(0.03**3, rel=1e-12)
        model = fem.make_model(mesh, dtype=jnp.float64)
        mat = fem.named_material("steel", dtype=jnp.float64)
        G = np.random.default_rng(1).normal(size=(3, 3)) * 1e-3
        u = jnp.asarray(mesh.nodes @ G.T)
        f = np.asarray(fem.internal_force(model, mat, u, jnp.zeros_like(u)))
        scale = E_STEEL * 1e-3 * (0.01**2)  # E |G| h^2 [N]
        assert np.abs(f[interior]).max() < 1e-12 * scale
        eps = np.asarray(fem.element_strain(model, u))
        np.testing.assert_allclose(eps, np.broadcast_to(0.5 * (G + G.T), eps.shape), atol=1e-15)
        # Boundary nodes carry exactly the consistent loads of the uniform stress: f = int N sigma n dA.
        sig = np.asarray(fem.element_stress(model, mat, u))
        np.testing.assert_allclose(sig, np.broadcast_to(sig[0], sig.shape), rtol=1e-10, atol=1e-6 * np.abs(sig).max())
        faces = mesh.boundary_faces()
        _, w = fem.face_load_weights(model.X, faces)
        fb = fem.assemble_nodal(model.n_nodes, faces, jnp.einsum("ij,faj->fai", sig[0], w))
        np.testing.assert_allclose(f, np.asarray(fb), atol=1e-10 * scale)
        # The hourglass displacements q of a linear field vanish, so the energy is pure elastic.
        lam, mu = E_STEEL * NU_STEEL / (1.3 * 0.4), E_STEEL / 2.6
        eps0 = 0.5 * (G + G.T)
        w_el = 0.5 * lam * np.trace(eps0) ** 2 + mu * np.sum(eps0 * eps0)
        assert float(fem.strain_energy(model, mat, u)) == pytest.approx(w_el * 0.03**3, rel=1e-10)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_rigid_body_motion_gives_zero_force(dtype):
    with jax.enable_x64(dtype == "float64"):
        dt_ = jnp.float64 if dtype == "float64" else jnp.float32
        tol = 1e-9 if dtype == "float64" else 2e-4
        for mesh in (_distorted_box()[0], fem.cylinder_mesh(0.0095, 0.02, 3, 2, 4)):
            model = fem.make_model(mesh, dtype=dt_)
            mat = fem.named_material("steel", dtype=dt_)
            x = mesh.nodes - mesh.nodes.mean(axis=0)
            theta = 1e-6  # rad: small strain is linear, so any skew gradient is strain free
            W = theta * np.array([[0.0, -0.3, 0.5], [0.3, 0.0, -0.8], [-0.5, 0.8, 0.0]])
            h = 0.01
            for u in (np.broadcast_to([1e-6, -2e-6, 3e-6], x.shape), x @ W.T):
                f = np.asarray(fem.internal_force(model, mat, jnp.asarray(u, dt_)))
                # Force scale of a strain |u|/h on one element face: E h^2 |u|/h.
                scale = E_STEEL * h * np.abs(u).max()
                assert np.abs(f).max() < tol * scale, (mesh.n_elements, np.abs(f).max() / scale)


# ----------------------------------------------------------------------------------------------
# 3. Elastic wave in a slender bar


def test_bar_wave_speed_amplitude_and_free_end_reflection():
    # Steel bar 10 x 10 mm x 0.5 m (2 x 2 x 100 elements, real nu, lateral faces free); a
    # sin^2 pressure pulse of 20 us (0.1 m, 10 bar widths, 21 elements) enters at z = 0.
    h, L, T, p0 = 0.005, 0.5, 20e-6, 100e6
    mesh = fem.box_mesh((2 * h, 2 * h, L), (2, 2, 100))
    model = fem.make_model(mesh)
    mat = fem.named_material("steel")
    dt = 0.9 * fem.stable_time_step(model, mat)
    unit = fem.face_nodal_forces(model, mesh.face_sets["zmin"], 1.0)  # 1 Pa pressure (pushes +z)
    np.testing.assert_allclose(np.asarray(unit.sum(axis=0)), [0, 0, 4 * h * h], atol=1e-12)
    cent = np.asarray(fem.element_centroids(model))[:, 2]
    zg = (0.15, 0.30)
    esel = [jnp.asarray(np.abs(cent - z - h / 2) < h / 4) for z in zg]  # the 4 elements above z
    nsel = [jnp.asarray(np.abs(mesh.nodes[:, 2] - z) < 1e-9) for z in zg]  # the 9 nodes at z

    def record(s):
        sig = fem.element_stress(model, mat, s.displacement)[:, 2, 2]
        out = [jnp.sum(jnp.where(m, sig, 0.0)) / jnp.sum(m) for m in esel]
        out += [jnp.sum(jnp.where(m, s.velocity[:, 2], 0.0)) / jnp.sum(m) for m in nsel]
        return jnp.stack(out)

    load = lambda t: p0 * jnp.where(t < T, jnp.sin(jnp.pi * t / T) ** 2, 0.0) * unit
    n = int(math.ceil((0.72 / C0_STEEL + T) / dt))
    _, rec = _scan(model, mat, fem.make_fem_state(model), load, dt, n, record)
    rec = np.asarray(rec, float)
    assert np.all(np.isfinite(rec))
    t = (np.arange(n) + 1) * dt

    def centroid(sig, lo, hi):
        m = (t > lo) & (t < hi)
        return np.sum(t[m] * sig[m]) / np.sum(sig[m])

    # Speed from the time centroid of the compressive pulse at both gauges.
    tc = [centroid(-rec[:, i], z / C0_STEEL - 0.3 * T, z / C0_STEEL + 1.3 * T) for i, z in enumerate(zg)]
    c = (zg[1] - zg[0]) / (tc[1] - tc[0])
    assert c == pytest.approx(C0_STEEL, rel=0.02), c / C0_STEEL
    assert tc[0] == pytest.approx(zg[0] / C0_STEEL + T / 2, abs=2 * dt)
    # Amplitude: compression -p0 and particle velocity p0 / (rho c0) (stress = rho c0 v).
    v0 = p0 / (RHO_STEEL * C0_STEEL)
    assert -rec[:, 0].min() == pytest.approx(p0, rel=0.03)
    assert rec[:, 2].max() == pytest.approx(v0, rel=0.03)
    # Free end: the compression returns as tension of the same size, on time, at gauge 2.
    tr = (2 * L - zg[1]) / C0_STEEL
    window = (t > tr - 0.6 * T) & (t < tr + 1.6 * T)
    before = t < tr - 0.6 * T
    # Before, only the compression (and its small dispersive tail, ~6 %) has passed.
    assert rec[before, 1].min() == pytest.approx(-p0, rel=0.05)
    assert rec[before, 1].max() < 0.1 * p0
    assert rec[window, 1].max() == pytest.approx(p0, rel=0.05)
    assert rec[window, 1].min() > -0.1 * p0
    assert centroid(rec[:, 1], tr - 0.3 * T, tr + 1.3 * T) == pytest.approx(tr + T / 2, abs=2 * dt)
    # The reflected tension travels in -z, so its particle velocity is +z again.
    assert rec[window, 3].max() == pytest.approx(v0, rel=0.05)


# ----------------------------------------------------------------------------------------------
# 4. Static-like stretch


def test_bar_stretch_under_slow_end_load():
    with jax.enable_x64(True):
        L, w, sigma0 = 0.2, 0.02, 50e6
        mesh = fem.box_mesh((w, w, L), (2, 2, 20))
        x = mesh.nodes
        origin = int(np.argmin(np.linalg.norm(x, axis=1)))
        xcorner = int(np.argmin(np.linalg.norm(x - [w, 0, 0], axis=1)))
        # Axially supported end, laterally free (uniaxial stress), rigid motions removed.
        model = fem.make_model(mesh, [("zmin", "z"), (np.array([origin]), "xyz"), ((xcorner,), "y")],
                               dtype=jnp.float64)
        mat = fem.named_material("steel", dtype=jnp.float64)
        dt = 0.9 * fem.stable_time_step(model, mat)
        unit = fem.face_nodal_forces(model, mesh.face_sets["zmax"], jnp.array([0.0, 0.0, 1.0]))
        period = 4 * L / C0_STEEL  # fixed-free fundamental
        t_ramp, t_avg = 5 * period, 6 * period
        ramp = lambda t: sigma0 * jnp.where(t < t_ramp, 0.5 - 0.5 * jnp.cos(jnp.pi * t / t_ramp), 1.0)
        tip = jnp.asarray(mesh.node_sets["zmax"])
        n = int((t_ramp + t_avg) / dt)
        _, rec = _scan(model, mat, fem.make_fem_state(model), lambda t: ramp(t) * unit, dt, n,
                       lambda s: jnp.mean(s.displacement[tip, 2]))
        rec = np.asarray(rec)
        t = (np.arange(n) + 1) * dt
        stretch = rec[t > t_ramp].mean()  # dynamic-relaxation average over the hold
        expected = sigma0 * w * w * L / (E_STEEL * w * w)  # F L / (E A)
        assert stretch == pytest.approx(expected, rel=0.02)
        assert abs(stretch / expected - 1) < 2e-3  # in fact much closer
        # The oscillation left by the smooth ramp is small.
        assert np.abs(rec[t > t_ramp] - expected).max() < 0.05 * expected


# ----------------------------------------------------------------------------------------------
# 5. Hourglass modes


def _hourglass_pattern(mesh, h):
    """u_x = (-1)^(i+j) on a regular grid: the x-eta hourglass mode in every element."""
    ij = np.rint(mesh.nodes[:, :2] / h).astype(int)
    u = np.zeros_like(mesh.nodes)
    u[:, 0] = (-1.0) ** (ij[:, 0] + ij[:, 1])
    return u


def test_hourglass_stiffness_closed_form_and_zero_energy_without_control():
    with jax.enable_x64(True):
        h = 0.01
        cube = fem.box_mesh((h, h, h), (1, 1, 1))
        model = fem.make_model(cube, dtype=jnp.float64)
        u = _hourglass_pattern(cube, h) * 1e-7
        for kappa in (0.0, 0.05, 0.1):
            mat = fem.named_material("steel", hourglass=kappa, dtype=jnp.float64)
            f = np.asarray(fem.internal_force(model, mat, jnp.asarray(u)))
            m = np.asarray(fem.nodal_mass(model, mat))
            # Pure mode: omega^2 = 3 kappa (2 c_d / h)^2 (module docstring of jaxdem.fem.hex8).
            cd = float(fem.dilatational_wave_speed(E_STEEL, NU_STEEL, RHO_STEEL))
            omega2 = 3 * kappa * (2 * cd / h) ** 2
            np.testing.assert_allclose(f / m[:, None], omega2 * u, atol=1e-12 * (cd / h) ** 2 * 1e-7)
        # With hourglass = 0 the global hourglass pattern of a 2 x 2 x 2 mesh costs no energy.
        box = fem.box_mesh((2 * h, 2 * h, 2 * h), (2, 2, 2))
        mb = fem.make_model(box, dtype=jnp.float64)
        mat0 = fem.named_material("steel", hourglass=0.0, dtype=jnp.float64)
        ub = jnp.asarray(_hourglass_pattern(box, h) * 1e-6)
        scale = E_STEEL * h * 1e-6
        assert np.abs(np.asarray(fem.internal_force(mb, mat0, ub))).max() < 1e-10 * scale
        assert float(fem.strain_energy(mb, mat0, ub)) < 1e-20 * scale * 1e-6


def test_hourglass_mode_stays_bounded():
    with jax.enable_x64(True):
        h, v0 = 0.01, 1.0
        box = fem.box_mesh((2 * h, 2 * h, 2 * h), (2, 2, 2))  # unconstrained
        model = fem.make_model(box, dtype=jnp.float64)
        v = jnp.asarray(_hourglass_pattern(box, h) * v0)
        for kappa in (0.0, 0.05):
            mat = fem.named_material("steel", hourglass=kappa, dtype=jnp.float64)
            dt = 0.9 * fem.stable_time_step(model, mat)
            mass = fem.nodal_mass(model, mat)
            n = 3000  # ~100 hourglass periods at kappa = 0.05

            conserved = _leapfrog_energy(model, mat, mass, dt)

            def energy(s):
                return jnp.stack([conserved(s), fem.strain_energy(model, mat, s.displacement),
                                  jnp.abs(s.displacement).max()])

            _, rec = _scan(model, mat, fem.make_fem_state(model, velocity=v), lambda t: None, dt, n, energy)
            rec = np.asarray(rec)
            e0 = 0.5 * float(jnp.sum(mass[:, None] * v * v))
            if kappa == 0.0:
                # Zero stiffness: the mode drifts freely, u = v0 t, and costs no energy.
                assert rec[-1, 2] == pytest.approx(v0 * n * dt, rel=1e-9)
                np.testing.assert_allclose(rec[:, 0], e0, rtol=1e-9)
                assert np.abs(rec[:, 1]).max() < 1e-12 * e0
            else:
                # Stiffness form: energy exactly conserved, so the mode oscillates, bounded by
                # the single-mode amplitude v0 / omega (omega^2 = 3 kappa (2 c_d / h)^2).
                np.testing.assert_allclose(rec[:, 0], e0, rtol=1e-9)
                cd = float(fem.dilatational_wave_speed(E_STEEL, NU_STEEL, RHO_STEEL))
                umax = v0 / (math.sqrt(3 * kappa) * 2 * cd / h)
                assert rec[:, 2].max() < 1.2 * umax
                assert rec[:, 2].max() > 0.8 * umax
                half = n // 2
                assert rec[half:, 2].max() < 1.02 * rec[:half, 2].max()
                assert rec[:, 1].max() < 1.2 * e0


def test_damping_dissipates_and_keeps_the_step_stable():
    with jax.enable_x64(True):
        mesh = fem.box_mesh((0.02, 0.02, 0.1), (2, 2, 10))
        model = fem.make_model(mesh, {"zmin": "xyz"}, dtype=jnp.float64)
        v = jnp.asarray(np.random.default_rng(3).normal(size=(model.n_nodes, 3)))
        out = {}
        for damping in (0.0, 0.3):
            mat = fem.named_material("steel", damping=damping, dtype=jnp.float64)
            dt = 0.9 * fem.stable_time_step(model, mat)  # includes sqrt(1 + z^2) - z
            mass = fem.nodal_mass(model, mat)
            _, rec = _scan(model, mat, fem.make_fem_state(model, velocity=v), lambda t: None, dt, 400,
                           _leapfrog_energy(model, mat, mass, dt))
            out[damping] = np.asarray(rec)
        e0 = out[0.0][0]
        np.testing.assert_allclose(out[0.0], e0, rtol=1e-9)  # undamped: no loss
        assert np.all(np.isfinite(out[0.3]))
        assert np.all(np.diff(out[0.3]) < 1e-9 * e0)  # damped: monotone decay
        assert out[0.3][-1] < 0.3 * e0  # the high modes of random noise go quickly


# ----------------------------------------------------------------------------------------------
# Time step


def test_stable_time_step_methods_against_the_true_eigenvalue():
    with jax.enable_x64(True):
        mesh, _ = _distorted_box(n=2, size=0.02)
        for name in ("steel", "polyolefin"):
            model = fem.make_model(mesh, dtype=jnp.float64)
            mat = fem.named_material(name, dtype=jnp.float64)
            nd = 3 * model.n_nodes
            K = jax.jacfwd(lambda u: fem.internal_force(model, mat, u.reshape(-1, 3)).reshape(-1))(jnp.zeros(nd))
            m = np.repeat(np.asarray(fem.nodal_mass(model, mat)), 3)
            Kn = np.asarray(K) / np.sqrt(np.outer(m, m))
            np.testing.assert_allclose(Kn, Kn.T, atol=1e-9 * np.abs(Kn).max())  # symmetric K
            ev = np.linalg.eigvalsh(0.5 * (Kn + Kn.T))
            assert ev[0] > -1e-9 * ev[-1]  # positive semi-definite
            assert np.sum(ev < 1e-9 * ev[-1]) == 6  # only the rigid-body modes are free
            dt_true = 2 / math.sqrt(ev[-1])
            dt_eigen = fem.stable_time_step(model, mat, "eigen")
            dt_ls = fem.stable_time_step(model, mat)
            assert 0.5 * dt_true < dt_eigen <= dt_true  # a rigorous bound, not too pessimistic
            assert 0.5 * dt_true < 0.9 * dt_ls < 1.5 * dt_true
            # Damping shrinks the limit by sqrt(1 + z^2) - z.
            matd = mat.replace(damping=0.2)
            assert fem.stable_time_step(model, matd) == pytest.approx(dt_ls * (math.sqrt(1.04) - 0.2))


# ----------------------------------------------------------------------------------------------
# 6. Mesh generators


def _check_closed_outward(mesh):
    """Divergence theorem on the boundary: sum int x_k n_k dA = V for each k, and sets cover it."""
    faces = mesh.boundary_faces()
    _, w = fem.face_load_weights(jnp.asarray(mesh.nodes), faces)
    x = mesh.nodes[faces]  # bilinear x times exact vector-area weights: exact integral
    vol = mesh.volumes().sum()
    for k in range(3):
        assert float(jnp.sum(x[..., k] * w[..., k])) == pytest.approx(vol, rel=1e-9)
    assert sum(q.shape[0] for q in mesh.face_sets.values()) == faces.shape[0]
    key = lambda q: {tuple(r) for r in np.sort(q, axis=1)}
    assert set().union(*(key(q) for q in mesh.face_sets.values())) == key(faces)
    assert corner_ok(mesh)
    return vol


def corner_ok(mesh):
    return bool(np.all(fem.corner_jacobians(mesh.nodes, mesh.elements) > 0))


def _face_normals(mesh, name):
    _, w = fem.face_load_weights(jnp.asarray(mesh.nodes), mesh.face_sets[name])
    n = np.asarray(w.sum(axis=1))
    return n / np.linalg.norm(n, axis=1, keepdims=True), mesh.nodes[mesh.face_sets[name]].mean(axis=1)


def test_cylinder_mesh_at_paper_size():
    with jax.enable_x64(True):
        r, L = 0.0095, 1.0
        mesh = fem.cylinder_mesh_with_elements(r, L, 13447, origin=(0.0, 0.0, -0.5))
        assert abs(mesh.n_elements - 13447) / 13447 < 0.005
        vol = _check_closed_outward(mesh)
        assert vol == pytest.approx(math.pi * r * r * L, rel=0.01)
        n0, c0 = _face_normals(mesh, "end0")
        n1, _ = _face_normals(mesh, "end1")
        ns, cs = _face_normals(mesh, "side")
        np.testing.assert_allclose(n0, np.broadcast_to([0, 0, -1], n0.shape), atol=1e-12)
        np.testing.assert_allclose(n1, np.broadcast_to([0, 0, 1], n1.shape), atol=1e-12)
        assert np.all(np.abs(c0[:, 2] + 0.5) < 1e-12)
        radial = cs[:, :2] / np.linalg.norm(cs[:, :2], axis=1, keepdims=True)
        assert np.all(np.sum(ns[:, :2] * radial, axis=1) > 0.99)
        # Node sets are the nodes of the face sets; the side nodes lie on the circle.
        side = mesh.nodes[mesh.node_sets["side"]]
        np.testing.assert_allclose(np.linalg.norm(side[:, :2], axis=1), r, rtol=1e-12)
        assert np.all(np.abs(mesh.nodes[mesh.node_sets["end1"], 2] - 0.5) < 1e-12)
        # The end face of the bar loaded by a pressure: total force p * (polygon area) along +z.
        area = vol / L
        f = fem.face_nodal_forces(mesh, mesh.face_sets["end0"], 2.0)
        np.testing.assert_allclose(np.asarray(f.sum(axis=0)), [0, 0, 2.0 * area], rtol=1e-5, atol=1e-9)


def test_tube_box_and_merge():
    with jax.enable_x64(True):
        ri, ro, L = 0.0095, 0.0115, 0.05
        tube = fem.tube_mesh(ri, ro, L, 2, 96, 240)
        assert tube.n_elements == 46080
        vol = _check_closed_outward(tube)
        assert vol == pytest.approx(math.pi * (ro**2 - ri**2) * L, rel=0.01)
        ni, ci = _face_normals(tube, "inner")
        no, co = _face_normals(tube, "outer")
        rad = lambda c: c[:, :2] / np.linalg.norm(c[:, :2], axis=1, keepdims=True)
        assert np.all(np.sum(ni[:, :2] * rad(ci), axis=1) < -0.99)  # inner surface faces the axis
        assert np.all(np.sum(no[:, :2] * rad(co), axis=1) > 0.99)
        np.testing.assert_allclose(np.linalg.norm(tube.nodes[tube.node_sets["inner"], :2], axis=1), ri, rtol=1e-12)

        box = fem.box_mesh((0.01, 0.02, 0.03), (2, 3, 4), origin=(1.0, 2.0, 3.0), material=1)
        assert box.n_elements == 24 and box.n_nodes == 60
        assert _check_closed_outward(box) == pytest.approx(6e-6, rel=1e-12)
        for ax, name in enumerate("xyz"):
            for side, sgn in (("min", -1), ("max", 1)):
                n, _ = _face_normals(box, name + side)
                np.testing.assert_allclose(n, np.broadcast_to(sgn * np.eye(3)[ax], n.shape), atol=1e-12)

        bar = fem.cylinder_mesh(0.0095, 0.02, 2, 1, 3)
        merged = fem.merge_meshes({"bar": bar, "box": box})
        assert merged.n_nodes == bar.n_nodes + box.n_nodes
        assert merged.n_elements == bar.n_elements + box.n_elements
        np.testing.assert_array_equal(merged.face_sets["box/xmin"], box.face_sets["xmin"] + bar.n_nodes)
        np.testing.assert_array_equal(merged.node_sets["bar/end0"], bar.node_sets["end0"])
        np.testing.assert_array_equal(merged.element_material, np.r_[np.zeros(bar.n_elements), np.ones(24)])
        np.testing.assert_array_equal(merged.element_sets["box"], bar.n_elements + np.arange(24))
        assert merged.boundary_faces().shape[0] == bar.boundary_faces().shape[0] + box.boundary_faces().shape[0]
        model = fem.make_model(merged)
        mat = fem.named_material("steel", "polyolefin")
        m = np.asarray(fem.nodal_mass(model, mat), float)
        assert m.sum() == pytest.approx(7800 * bar.volumes().sum() + 1200 * 6e-6, rel=1e-5)


    # ----------------------------------------------------------------------------------------------
    # 7. Validation, recompilation, derivatives


def test_validation_errors_name_the_field():
    with pytest.raises(ValueError, match=r"youngs_modulus.*-1.*\[Pa\]"):
        fem.make_material(-1.0, 0.3, 7800)
    with pytest.raises(ValueError, match=r"poisson_ratio.*0.5.*\[-\]"):
        fem.make_material(210e9, 0.5, 7800)
    with pytest.raises(ValueError, match=r"density.*\[kg/m\^3\]"):
        fem.make_material(210e9, 0.3, 0.0)
    with pytest.raises(ValueError, match=r"hourglass"):
        fem.make_material(210e9, 0.3, 7800, hourglass=-0.1)
    with pytest.raises(ValueError, match=r"damping"):
        fem.make_material(210e9, 0.3, 7800, damping=2.0)
    with pytest.raises(ValueError, match=r"youngs_modulus\[1\]"):
        fem.make_material([210e9, float("nan")], [0.3, 0.37], [7800, 1200])
    with pytest.raises(ValueError, match=r"poisson_ratio"):
        fem.named_material("steel").replace(poisson_ratio=0.6)
    with pytest.raises(ValueError, match="Unknown"):
        fem.named_material("steel").replace(E=1.0)
    with pytest.raises(ValueError, match="radius"):
        fem.cylinder_mesh(-0.01, 0.1, 2, 1, 2)
    with pytest.raises(ValueError, match="r_outer"):
        fem.tube_mesh(0.01, 0.005, 0.1, 1, 8, 2)
    with pytest.raises(ValueError, match="n_core"):
        fem.cylinder_mesh(0.01, 0.1, 0, 1, 2)
    box = fem.box_mesh((1, 1, 1), (1, 1, 1))
    with pytest.raises(ValueError, match="Jacobian"):
        fem.HexMesh(box.nodes, box.elements[:, [4, 5, 6, 7, 0, 1, 2, 3]])  # upside down
    with pytest.raises(ValueError, match="node set"):
        fem.make_model(box, {"nope": "z"})
    with pytest.raises(ValueError, match="dofs"):
        fem.make_model(box, {"zmin": "w"})
    with pytest.raises(ValueError, match="traction"):
        fem.face_nodal_forces(box.nodes, box.face_sets["zmin"], jnp.ones((2, 2)))


def test_new_material_values_do_not_recompile():
    mesh = fem.box_mesh((0.01, 0.01, 0.05), (1, 1, 5))
    model = fem.make_model(mesh, {"zmin": "xyz"})
    step = jax.jit(fem.fem_step)
    mat = fem.named_material("steel")
    load = fem.face_nodal_forces(model, mesh.face_sets["zmax"], 1e6)
    state = fem.make_fem_state(model)
    dt = jnp.float32(0.9 * fem.stable_time_step(model, mat))
    out = step(model, mat, state, load, dt)
    n0 = step._cache_size()
    for E in (100e9, 150e9, 300e9):
        m2 = mat.replace(youngs_modulus=E, hourglass=0.08, damping=0.05)
        out = step(model, m2, out, 0.5 * load, dt * 0.9)
        jax.block_until_ready(out.displacement)
    m3 = fem.make_material(70e9, 0.25, 2700.0, hourglass=0.1)
    step(model, m3, out, load, dt)
    assert step._cache_size() == n0
    # The material is a pytree of traced arrays; vmapping over moduli works too.
    mats = jax.tree_util.tree_map(lambda a: jnp.stack([a, 2 * a]), mat)
    outs = jax.vmap(lambda m: fem.fem_step(model, m, state, load, dt))(mats)
    assert outs.displacement.shape == (2, model.n_nodes, 3)


def test_forward_derivative_of_tip_displacement_wrt_youngs_modulus():
    with jax.enable_x64(True):
        mesh = fem.box_mesh((0.01, 0.01, 0.1), (1, 1, 10))
        model = fem.make_model(mesh, {"zmin": "xyz"}, dtype=jnp.float64)
        base = fem.named_material("steel", dtype=jnp.float64)
        dt = 0.9 * fem.stable_time_step(model, base, "eigen")  # one element across: lsdyna's is too big
        load = fem.face_nodal_forces(model, mesh.face_sets["zmax"], jnp.array([0.0, 0.0, 1e6]))
        tip = jnp.asarray(mesh.node_sets["zmax"])
        n = int(3 * 0.1 / C0_STEEL / dt)  # the wave reaches the support and returns once

        def tip_disp(E):
            mat = dataclasses.replace(base, youngs_modulus=jnp.reshape(E, (1,)))
            mass = fem.nodal_mass(model, mat)

            def body(s, _):
                return fem.fem_step(model, mat, s, load, dt, mass=mass), None

            s, _ = jax.lax.scan(body, fem.make_fem_state(model), None, length=n)
            return jnp.mean(s.displacement[tip, 2])

        E = jnp.float64(E_STEEL)
        val, dval = jax.jvp(tip_disp, (E,), (jnp.float64(1.0),))
        hE = 1e-5 * E_STEEL
        fd = (tip_disp(E + hE) - tip_disp(E - hE)) / (2 * hE)
        assert float(val) > 0 and abs(float(dval) * E_STEEL / float(val)) > 0.1
        assert float(dval) == pytest.approx(float(fd), rel=1e-5)
