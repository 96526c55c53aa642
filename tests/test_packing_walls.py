"""Packing generation, wall geometry, measurement helpers."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem
from jaxdem import measure, packing
from jaxdem.walls import cylinder_closest, triangle_closest


def test_sample_radii_number_fractions_and_seed():
    r = packing.sample_radii(1000, "river_sand", seed=5)
    d = np.round(2 * r * 1e3, 2)
    assert (d == 0.26).sum() == 360 and (d == 0.36).sum() == 490 and (d == 0.46).sum() == 150
    assert np.array_equal(r, packing.sample_radii(1000, "river_sand", seed=5))
    assert not np.array_equal(r, packing.sample_radii(1000, "river_sand", seed=6))


def test_paper_counts():
    # 14 x 8 mm tube at packing 0.6 -> ~32,000 river-sand grains (the slump size).
    n = packing.estimate_count(math.pi * 7e-3**2 * 8e-3, "river_sand")
    assert 30000 < n < 34000


def test_loose_column_has_no_overlaps():
    x, r = packing.loose_column(500, 3e-3, seed=2)
    d = np.linalg.norm(x[:, None] - x[None], axis=-1) - (r[:, None] + r[None])
    np.fill_diagonal(d, 1.0)
    assert d.min() > 0
    assert np.all(np.hypot(x[:, 0], x[:, 1]) + r < 3e-3) and np.all(x[:, 2] - r > 0)


def test_cylinder_inside_and_rim():
    one = jnp.array([1.0])
    base, axis = jnp.zeros((1, 3)), jnp.array([[0.0, 0.0, 1.0]])
    p, n, d = cylinder_closest(jnp.array([[0.8, 0.0, 0.5]]), base, axis, one, one, one)
    assert float(d[0]) == pytest.approx(0.2) and np.allclose(np.asarray(n[0]), [-1, 0, 0])
    # Below the tube's lower edge: closest point is the rim.
    p, n, d = cylinder_closest(jnp.array([[0.9, 0.0, -0.1]]), base, axis, one, one, one)
    assert float(d[0]) == pytest.approx(math.hypot(0.1, 0.1), rel=1e-5)
    assert np.allclose(np.asarray(p[0]), [1.0, 0.0, 0.0], atol=1e-6)


def test_triangle_closest_point_vs_sampling():
    rng = np.random.default_rng(0)
    tri = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.2, 0.9, 0.1]])
    u, v = np.meshgrid(np.linspace(0, 1, 401), np.linspace(0, 1, 401))
    m = u + v <= 1
    samples = tri[0] + u[m][:, None] * (tri[1] - tri[0]) + v[m][:, None] * (tri[2] - tri[0])
    for x in rng.uniform(-0.5, 1.5, (25, 3)):
        p, n, d, w = triangle_closest(jnp.asarray(x), jnp.asarray(tri))
        best = np.linalg.norm(samples - x, axis=1).min()
        assert float(d) == pytest.approx(best, abs=4e-3)
        assert float(jnp.sum(w)) == pytest.approx(1.0, abs=1e-6) and float(jnp.min(w)) >= -1e-6


def _cone(angle_deg, H, R_top=0.0, n=20000, seed=0):
    rng = np.random.default_rng(seed)
    rho = np.sqrt(rng.uniform(0, 1, n)) * 0.02
    th = rng.uniform(0, 2 * np.pi, n)
    top = np.where(rho < R_top, H, H - (rho - R_top) * math.tan(math.radians(angle_deg)))
    top = np.maximum(top, 0.0)
    r = np.full(n, 1e-4)
    return np.stack([rho * np.cos(th), rho * np.sin(th), top - r], 1), r


@pytest.mark.parametrize("angle,R_top", [(21.3, 0.0), (30.0, 0.0), (23.1, 4e-3)])
def test_angle_of_repose_on_known_shapes(angle, R_top):
    x, r = _cone(angle, 7e-3, R_top)
    c, h = measure.radial_profile(x, r, bin_width=0.5e-3)
    a, window = measure.angle_of_repose(c, h)
    assert a == pytest.approx(angle, abs=0.5)
    # Mean of the 5 highest tops within 1 mm of the axis: exact on a flat top, biased low on a
    # sharp apex by about tan(angle) times the sampling distance from the axis.
    tol = 0.05e-3 if R_top > 0 else 0.3e-3
    assert measure.pile_height(x, r) == pytest.approx(7e-3, abs=tol)


def test_min_height_drops_a_monolayer_apron_from_the_flank_fit():
    # A low 21.3 deg cone (3 mm) on a one-grain apron (tops at 0.9 mm) out to 20 mm: 0.2 of the
    # top is 0.6 mm, below the apron, so the plain window fits the apron too and reads too flat.
    import jax.numpy as jnp

    x, r = _cone(21.3, 3e-3)
    top = np.maximum(x[:, 2] + r, 0.9e-3)
    x[:, 2] = top - r
    c, h = measure.radial_profile(x, r, bin_width=0.5e-3, r_max=0.02)
    plain, _ = measure.angle_of_repose(c, h)
    a, window = measure.angle_of_repose(c, h, min_height=1.25 * 0.9e-3)
    assert plain < 15.0
    assert a == pytest.approx(21.3, abs=0.5) and window[1] < 6e-3
    soft = lambda m: float(measure.soft_angle_of_repose(
        *measure.soft_radial_profile(jnp.asarray(x), jnp.asarray(r), 0.5e-3, 40, 2e-5, 1e-5), min_height=m))
    assert soft(0.0) < 15.0 and abs(soft(1.25 * 0.9e-3) - a) < 1.5
    # A min_height above the flank's top leaves no window.
    assert np.isnan(measure.angle_of_repose(c, h, min_height=3e-3)[0])


def test_equal_volume_cone_angle_closed_form():
    # docs/physics.md §9: a 21.3 deg cone 7.0 mm high holds pi H^3 / (3 tan^2) = 2363 mm3; the 14 x 8
    # mm tube's 1231.5 mm3 at 7.0 mm is a cone of atan(sqrt(pi H^3 / (3 V))) = 28.37 deg.
    H = 7e-3
    v_cone = math.pi * H**3 / (3 * math.tan(math.radians(21.3)) ** 2)
    assert v_cone == pytest.approx(2363e-9, rel=1e-3)
    assert measure.equal_volume_cone_angle(H, v_cone) == pytest.approx(21.3, abs=1e-9)
    v_tube = math.pi * 7e-3**2 * 8e-3
    assert measure.equal_volume_cone_angle(H, v_tube) == pytest.approx(28.372, abs=1e-3)
    # On a sampled cone the flank fit agrees with the angle from H and the cone's volume.
    x, r = _cone(25.0, H)
    c, h = measure.radial_profile(x, r, bin_width=0.5e-3)
    a, _ = measure.angle_of_repose(c, h)
    v = math.pi * H**3 / (3 * math.tan(math.radians(25.0)) ** 2)
    assert a == pytest.approx(measure.equal_volume_cone_angle(H, v), abs=0.5)
    np.testing.assert_allclose(measure.equal_volume_cone_angle(np.array([0.0, H]), v), [0.0, 25.0], atol=1e-9)
    with pytest.raises(ValueError, match="volume"):
        measure.equal_volume_cone_angle(H, 0.0)


def test_profile_exponent_closed_forms():
    # V = 2 pi H R^2 / ((n + 1)(n + 2)): a cylinder (n = 0), a cone (n = 1), h = H (1 - r/R)^2 (n = 2).
    H, R = 7e-3, 17.95e-3
    for n, v in [(0.0, math.pi * R**2 * H), (1.0, math.pi * R**2 * H / 3), (2.0, math.pi * R**2 * H / 6)]:
        assert measure.profile_exponent(H, R, v) == pytest.approx(n, abs=1e-9)
    # The paper's pile read as atan(H / R) = 21.3 deg over the 14 x 8 mm tube's fill: n = 1.93.
    R_paper = 7e-3 / math.tan(math.radians(21.3))
    assert R_paper == pytest.approx(17.954e-3, rel=1e-4)
    assert measure.profile_exponent(7e-3, R_paper, math.pi * 7e-3**2 * 8e-3) == pytest.approx(1.930, abs=1e-3)
    # A numerically integrated n = 1.5 profile gives back 1.5.
    r = np.linspace(0.0, R, 200001)
    v = np.trapezoid(2 * np.pi * r * H * (1 - r / R) ** 1.5, r)
    assert measure.profile_exponent(H, R, v) == pytest.approx(1.5, abs=1e-4)
    np.testing.assert_allclose(measure.profile_exponent(np.array([H, H]), R, math.pi * R**2 * H / 3), [1.0, 1.0])
    with pytest.raises(ValueError, match="volume"):
        measure.profile_exponent(H, R, 0.0)


def test_footprint_radius_holds_the_volume_fraction():
    # Two rings of equal grains (r = 0.1 mm): 90 at rho = 5 mm, 10 at rho = 20 mm. 90 % of the
    # volume lies within 5.1 mm (edges), all of it within 20.1 mm; unequal grains weigh by r^3.
    r = 1e-4
    a = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    b = np.linspace(0, 2 * np.pi, 10, endpoint=False)
    x = np.concatenate([np.stack([5e-3 * np.cos(a), 5e-3 * np.sin(a), np.full(90, r)], 1),
                        np.stack([20e-3 * np.cos(b), 20e-3 * np.sin(b), np.full(10, r)], 1)])
    rr = np.full(100, r)
    assert measure.footprint_radius(x, rr, fraction=0.9) == pytest.approx(5.1e-3, rel=1e-9)
    assert measure.footprint_radius(x, rr, fraction=0.95) == pytest.approx(20.1e-3, rel=1e-9)
    assert measure.footprint_radius(x, rr, fraction=1.0) == pytest.approx(20.1e-3, rel=1e-9)
    # Inactive grains do not count; grains 2x larger weigh 8x.
    act = np.ones(100, bool)
    act[90:] = False
    assert measure.footprint_radius(x, rr, act, fraction=1.0) == pytest.approx(5.1e-3, rel=1e-9)
    r2 = rr.copy()
    r2[90:] = 2 * r  # outer ring: 10 x 8 = 80 volume units against 90: 47 % of the volume
    assert measure.footprint_radius(x, r2, fraction=0.5) == pytest.approx(5.1e-3, rel=1e-9)
    assert measure.footprint_radius(x, r2, fraction=0.6) == pytest.approx(20.2e-3, rel=1e-9)
    with pytest.raises(ValueError, match="fraction"):
        measure.footprint_radius(x, rr, fraction=0.0)


def test_the_papers_slump_pair_fits_the_tube_only_as_a_concave_pile_read_by_its_base():
    """docs/physics.md §9: profiles H (1 - r/R)^n holding the 14 x 8 mm fill at H = 7.0 mm have a
    base angle of 28.4 deg (cone) down to 21.3 deg at n = 1.93, while their flank fit stays
    between 26 and 28.4 deg for n from 1 to 4, never near the paper's 21.3 +- 0.9 deg."""
    V, H = math.pi * 7e-3**2 * 8e-3, 7e-3
    c = np.arange(0.25e-3, 40e-3, 0.5e-3)
    for n in (1.0, 1.5, 1.93, 2.5, 3.0, 4.0):
        R = math.sqrt(V * (n + 1) * (n + 2) / (2 * math.pi * H))
        assert measure.profile_exponent(H, R, V) == pytest.approx(n, rel=1e-9)
        h = np.where(c < R, H * np.clip(1 - c / R, 0, 1) ** n, 0.0)
        flank = measure.angle_of_repose(c, h)[0]
        assert 26.0 <= flank <= 28.4 + 0.05, (n, flank)
        base = math.degrees(math.atan(H / R))
        if n == 1.0:
            assert base == pytest.approx(28.37, abs=0.01)
        if n == 1.93:
            assert base == pytest.approx(21.3, abs=0.05)


def test_soft_footprint_radius_follows_the_hard_one_and_is_differentiable():
    """The interpolated volume quantile lies within one edge gap of `footprint_radius`, ignores
    inactive grains, and its derivative with respect to a grain's position matches central FD."""
    import jax

    jaxdem.enable_float64()
    rng = np.random.default_rng(3)
    n = 3000
    rho = 15e-3 * np.sqrt(rng.uniform(0, 1, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    rr = rng.uniform(0.5e-4, 1.5e-4, n)
    x = np.stack([rho * np.cos(phi), rho * np.sin(phi), rr], 1)
    act = np.ones(n, bool)
    act[-100:] = False
    x[-100:, 0] += 0.05  # inactive grains far outside: they must not move the quantile
    for frac in (0.5, 0.9, 0.99):
        hard = measure.footprint_radius(x, rr, act, fraction=frac)
        soft = float(measure.soft_footprint_radius(x, rr, act, frac))
        edges = np.sort(np.hypot(x[act, 0], x[act, 1]) + rr[act])
        k = np.searchsorted(edges, hard)
        assert edges[max(k - 1, 0)] - 1e-12 <= soft <= edges[min(k + 1, len(edges) - 1)] + 1e-12, (frac, hard, soft)
    f = lambda p: measure.soft_footprint_radius(p, rr, act, 0.99)
    g = np.asarray(jax.grad(f)(jnp.asarray(x)))
    assert np.count_nonzero(g) >= 1 and np.all(np.isfinite(g))
    i = int(np.argmax(np.abs(g[:, 0])))
    h = 1e-9
    xp, xm = x.copy(), x.copy()
    xp[i, 0] += h
    xm[i, 0] -= h
    fd = (float(f(jnp.asarray(xp))) - float(f(jnp.asarray(xm)))) / (2 * h)
    assert g[i, 0] == pytest.approx(fd, rel=1e-5)


def test_contiguous_height_ignores_a_cluster_in_flight():
    # A column of 10 touching grains (r = 0.1 mm) standing on the plate: 2 mm; a cluster of 3
    # above a 1 mm gap (after an impact) counts for the highest top but not for the stack.
    r = 1e-4
    col = [(0.0, 0.0, r + 2 * r * k) for k in range(10)]
    air = [(0.0, 0.0, 3e-3 + r + 2 * r * k) for k in range(3)]
    far = [(5e-3, 0.0, 4e-3)]  # outside the centre radius
    x = np.array(col + air + far)
    rr = np.full(len(x), r)
    assert measure.contiguous_height(x, rr) == pytest.approx(2e-3, rel=1e-12)
    assert measure.pile_height(x, rr, top_k=1) == pytest.approx(3.6e-3, rel=1e-12)
    # Once the cluster has landed on the column the two agree.
    x[10:13, 2] -= 1e-3
    assert measure.contiguous_height(x, rr) == pytest.approx(2.6e-3, rel=1e-12)
    assert measure.pile_height(x, rr, top_k=1) == pytest.approx(2.6e-3, rel=1e-12)
    # Nothing touches the plate: no pile.
    assert measure.contiguous_height(x[10:13] + [0, 0, 1e-3], rr[10:13]) == 0.0


def test_sphere_bounces_on_triangle_plate_like_on_plane():
    from jaxdem import simulate
    from jaxdem.params import make_params
    from jaxdem.state import make_state
    from jaxdem.walls import make_walls, quads_to_triangles

    L = 2e-3
    tris, nodes = quads_to_triangles([[-L, -L, 0], [L, -L, 0], [L, L, 0], [-L, L, 0]], [[0, 1, 2, 3]])
    r = 2e-4
    out = []
    for walls in (make_walls(planes=[dict(point=(0, 0, 0), normal=(0, 0, 1))]), make_walls(triangles=tris)):
        # Hit the plate on the quad's diagonal (the seam between its two triangles).
        s, c = make_state([[3e-4, 3e-4, r * 1.01]], [r], velocity=[[0.01, 0.0, -0.2]], walls=walls,
                          box_lo=(-3e-3,) * 3, box_hi=(3e-3,) * 3)
        p = simulate.resolve_params(make_params(gravity=(0.0, 0.0, 0.0)), s.radius)
        s = simulate.rollout(s, p, c, 2000)
        out.append((np.asarray(s.velocity[0]), np.asarray(s.angular_velocity[0])))
    assert out[0][0][2] > 0.03  # it bounced
    np.testing.assert_allclose(out[1][0], out[0][0], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(out[1][1], out[0][1], rtol=1e-4, atol=1e-3)  # spin ~30 rad/s


@pytest.mark.parametrize("angle,R_top", [(21.3, 0.0), (30.0, 0.0), (23.1, 4e-3)])
def test_differentiable_angle_estimator_bias_and_gradients(angle, R_top):
    import jax
    import jax.numpy as jnp

    x, r = _cone(angle, 7e-3, R_top)
    c, h = measure.radial_profile(x, r, bin_width=0.5e-3, r_max=0.02)
    hard, _ = measure.angle_of_repose(c, h)
    f = lambda xx: measure.soft_angle_of_repose(*measure.soft_radial_profile(xx, r, 0.5e-3, 40, 2e-5, 1e-5))
    soft = float(f(jnp.asarray(x, jnp.float32)))
    # Documented bias of the soft estimator against the hard one on known shapes: < 1.5 deg.
    assert abs(soft - hard) < 1.5, (soft, hard)
    g = jax.grad(f)(jnp.asarray(x, jnp.float32))
    assert np.all(np.isfinite(np.asarray(g))) and float(jnp.abs(g).max()) > 0
