"""Calibration machinery: forward-mode derivatives of the lift outputs vs central FD (float64),
no recompilation across calibration iterations, the bounds transform, recovery of known
parameters by the optax loop (on a model with a known answer; the slump's own synthetic recovery
is in calibration/results, see calibration/README.md)."""

import functools
import math

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem
from jaxdem import calibrate as cal
from jaxdem import simulate

# A tiny column: 3 mm tube, 2 mm fill, double-size grains, soft grains, fast lift.
TINY = dict(tube_diameter=3.0e-3, fill_height=2.0e-3, size_scale=2.0, youngs_modulus=70e6, lift_speed=0.3,
            prep_time=0.006, relax_time=0.001)


@pytest.fixture(scope="module")
def tiny():
    jaxdem.enable_float64()
    from jaxdem.scenarios import slump_calibration as slump

    prep = slump.prepare_columns(seeds=(0,), settle_s=0.004, **TINY)
    return prep


def _observe_with_mean_height(state, sv):
    from jaxdem.scenarios import slump_calibration as slump

    zbar = jnp.sum(jnp.where(state.active, state.position[:, 2], 0.0)) / jnp.sum(state.active)
    vx = jnp.sum(jnp.where(state.active, jnp.abs(state.velocity[:, 2]), 0.0))
    return jnp.concatenate([slump.measure_soft(state, sv), jnp.stack([zbar * 1e3, vx])])


@pytest.mark.parametrize("name,value", [("fricr", 0.2), ("fricd", 0.4)])
def test_forward_derivative_of_lift_outputs_matches_central_fd(tiny, name, value):
    obs = functools.partial(_observe_with_mean_height, sv=cal.FrozenDict(tiny.sv))
    p = tiny.params.replace(fricr=0.2, fricd=0.4)
    n = 900  # short horizon (5 ms): the tube has risen 1.5 mm, the grains are flowing out under it
    st = tiny.member(0)
    hist = cal.jvp_run(st, p, tiny.config, n, [{name: 1.0}], obs, chunk=450)
    y, dy = hist[-1][1], hist[-1][2][:, 0]

    def f(v):
        s = simulate.advance(st, p.replace(**{name: v}), tiny.config, jnp.asarray(n, jnp.int32))
        return np.asarray(obs(s))

    h = 1e-6
    fd = (f(value + h) - f(value - h)) / (2 * h)
    np.testing.assert_allclose(y, f(value), rtol=1e-6)
    assert abs(dy[3]) > 1e-4 and abs(dy[2]) > 1e-5  # the motion does depend on the parameter
    np.testing.assert_allclose(dy, fd, rtol=2e-3, atol=1e-7 * np.abs(fd).max())
    # The chunked run (two chunks) reports both horizons.
    assert [q[0] for q in hist] == [450, 900]


def test_box_transform_keeps_parameters_in_bounds():
    bt = cal.BoxTransform.from_dict({"fricr": (0.005, 1.0), "fricd": (0.01, 1.5)})
    rng = np.random.default_rng(0)
    u = rng.uniform(-30, 30, size=(1000, 2))
    th = np.array([bt.to_physical(x) for x in u])
    assert np.all(th > np.array(bt.lo)) and np.all(th < np.array(bt.hi))
    th0 = np.array([0.1, 0.3])
    np.testing.assert_allclose(bt.to_physical(bt.to_unconstrained(th0)), th0, rtol=1e-12)
    u0 = bt.to_unconstrained(th0)
    e = 1e-6
    fd = (bt.to_physical(u0 + e) - bt.to_physical(u0 - e)) / (2 * e)
    np.testing.assert_allclose(bt.jacobian(u0), fd, rtol=1e-6)
    with pytest.raises(ValueError):
        bt.to_unconstrained([1.2, 0.3])
    with pytest.raises(ValueError):
        cal.BoxTransform.from_dict({"fricr": (1.0, 0.5)})


class _Quadratic:
    """A model with a known answer: outputs = A theta + b for every member (plus member noise)."""

    names = ("fricr", "fricd")
    n_members = 3

    def __init__(self):
        self.A = np.array([[2.0, 0.5], [-10.0, 30.0]])
        self.b = np.array([1.0, 10.0])
        self.noise = np.array([[0.01, -0.2], [-0.02, 0.1], [0.01, 0.1]])

    def evaluate(self, theta):
        return (self.A @ np.asarray(theta) + self.b)[None] + self.noise


def test_optax_loop_recovers_a_linear_model_and_counts_simulations(tmp_path):
    import optax

    m = _Quadratic()
    truth = np.array([0.3, 0.6])
    y = m.A @ truth + m.b + m.noise.mean(0)
    target = {"H_mm": y[0], "angle_deg": y[1]}
    s = cal.calibrate(m, target, {"H_mm": 0.1, "angle_deg": 0.9}, {"fricr": 0.1, "fricd": 0.3},
                      {"fricr": (0.005, 1.0), "fricd": (0.01, 1.5)}, fd_steps={"fricr": 0.25, "fricd": 0.25},
                      optimizer=optax.adam(optax.exponential_decay(0.2, 1, 0.97)), max_iter=150, loss_tol=1e-6, out=str(tmp_path / "s.json"), progress=False)
    for k in ("target", "initial", "fitted", "achieved", "loss_history", "gradient_method", "simulations"):
        assert k in s
    assert s["fitted"]["fricr"] == pytest.approx(0.3, abs=2e-3)
    assert s["fitted"]["fricd"] == pytest.approx(0.6, abs=2e-3)
    # 4 evaluations of 3 members per iteration, plus the final one.
    assert s["simulations"] == 12 * len(s["loss_history"]) + 3
    assert s["loss_history"][-1] < s["loss_history"][0]
    import json

    assert json.load(open(tmp_path / "s.json"))["fitted"] == s["fitted"]


def test_gauss_newton_direction_recovers_the_linear_model_in_a_few_iterations():
    """The same ill-conditioned problem that takes adam ~100 iterations: Levenberg-Marquardt steps
    (consumed by optax.sgd) reach the truth in a handful, and stay in the box."""
    m = _Quadratic()
    truth = np.array([0.3, 0.6])
    y = m.A @ truth + m.b + m.noise.mean(0)
    target = {"H_mm": y[0], "angle_deg": y[1]}
    kw = dict(fd_steps={"fricr": 0.25, "fricd": 0.25}, loss_tol=1e-8, progress=False, fitted="last")
    bounds = {"fricr": (0.005, 1.0), "fricd": (0.01, 1.5)}
    for init in ({"fricr": 0.1, "fricd": 0.3}, {"fricr": 0.9, "fricd": 0.05}, {"fricr": 0.01, "fricd": 1.4}):
        s = cal.calibrate(m, target, {"H_mm": 0.1, "angle_deg": 0.9}, init, bounds, direction="gauss_newton",
                          max_iter=12, **kw)
        assert s["fitted"]["fricr"] == pytest.approx(0.3, abs=1e-4), s["loss_history"]
        assert s["fitted"]["fricd"] == pytest.approx(0.6, abs=1e-4), s["loss_history"]
        assert len(s["loss_history"]) <= 10 and s["direction"] == "gauss_newton"
        assert s["iterations"][0]["gauss_newton_step_u"] is not None
    with pytest.raises(ValueError, match="direction"):
        cal.calibrate(m, target, {"H_mm": 0.1, "angle_deg": 0.9}, init, bounds, direction="newton", **kw)


def test_step_rule_is_one_gauss_newton_step_and_is_evaluated():
    """fitted='step' with max_iter=1: the start moved by the stored Levenberg-Marquardt step (on a
    linear model with a small damping, close to the truth), and the final evaluation is at that point."""
    m = _Quadratic()
    truth = np.array([0.3, 0.6])
    y = m.A @ truth + m.b + m.noise.mean(0)
    target = {"H_mm": y[0], "angle_deg": y[1]}
    bounds = {"fricr": (0.005, 1.0), "fricd": (0.01, 1.5)}
    s = cal.calibrate(m, target, {"H_mm": 0.1, "angle_deg": 0.9}, {"fricr": 0.25, "fricd": 0.5}, bounds,
                      fd_steps={"fricr": 0.05, "fricd": 0.05}, direction="gauss_newton", lm_damping=1e-6,
                      max_iter=1, loss_tol=0.0, progress=False, fitted="step")
    bt = cal.BoxTransform.from_dict(bounds)
    u0 = bt.to_unconstrained(np.array([0.25, 0.5]))
    expect = bt.to_physical(u0 + np.asarray(s["iterations"][0]["gauss_newton_step_u"]))
    assert [s["fitted"]["fricr"], s["fitted"]["fricd"]] == pytest.approx(expect.tolist(), rel=1e-6)
    assert s["fitted"]["fricr"] == pytest.approx(0.3, abs=0.02) and s["fitted"]["fricd"] == pytest.approx(0.6, abs=0.02)
    np.testing.assert_allclose(list(s["achieved"].values()), m.evaluate(expect).mean(0), rtol=1e-6)
    assert s["simulations"] == 4 * 3 + 3 and "step" in s["fitted_rule"]
    with pytest.raises(ValueError, match="fitted"):
        cal.calibrate(m, target, {"H_mm": 0.1, "angle_deg": 0.9}, {"fricr": 0.25, "fricd": 0.5}, bounds,
                      max_iter=1, progress=False, fitted="final")


def test_stacked_model_fits_two_experiments_that_one_cannot_separate():
    """Two linear 'experiments' each of rank 1 (outputs depend on one combination of the two
    parameters, like a slump's H and angle tied by the pile's volume): neither alone identifies
    the truth, the stack does, with Gauss-Newton."""
    class Lin(_Quadratic):
        def __init__(self, A):
            super().__init__()
            self.A, self.simulations = np.asarray(A, float), 0

        def evaluate(self, theta):
            self.simulations += self.n_members
            return super().evaluate(theta)

    a, b = Lin([[1.0, 1.0], [2.0, 2.0]]), Lin([[1.0, -1.0], [3.0, -3.0]])
    st = cal.StackedModel([a, b])
    truth = np.array([0.3, 0.6])
    y = st.evaluate(truth)
    assert y.shape == (3, 4) and st.simulations == 6
    np.testing.assert_allclose(y[:, :2], a.evaluate(truth))
    target = dict(zip(("H1", "a1", "H2", "a2"), y.mean(0)))
    sigma = dict(zip(target, (0.1, 0.9, 0.1, 0.9)))
    s = cal.calibrate(st, target, sigma, {"fricr": 0.1, "fricd": 0.3}, {"fricr": (0.005, 1.0), "fricd": (0.01, 1.5)},
                      fd_steps={"fricr": 0.25, "fricd": 0.25}, direction="gauss_newton", max_iter=12, loss_tol=1e-10,
                      progress=False, fitted="last")
    assert s["fitted"]["fricr"] == pytest.approx(0.3, abs=1e-4) and s["fitted"]["fricd"] == pytest.approx(0.6, abs=1e-4)
    with pytest.raises(ValueError, match="same"):
        class Other(Lin):
            names = ("fricr", "fric")
        cal.StackedModel([a, Other([[1.0, 0.0], [0.0, 1.0]])])


def test_parameter_covariance_closed_forms():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(2, 2))
    C = np.array([[0.04, 0.01], [0.01, 0.09]])
    Ji = np.linalg.inv(J)
    np.testing.assert_allclose(cal.parameter_covariance(J, C, [0.3, 2.0]), Ji @ C @ Ji.T, rtol=1e-10)
    # One parameter measured twice with independent errors c1, c2 and weights 1/sigma^2 = 1/c:
    # the inverse-variance weighted mean, variance 1 / (1/c1 + 1/c2).
    c1, c2 = 0.04, 0.01
    v = cal.parameter_covariance(np.array([[1.0], [1.0]]), np.diag([c1, c2]), [c1**0.5, c2**0.5])
    assert v[0, 0] == pytest.approx(1.0 / (1.0 / c1 + 1.0 / c2), rel=1e-12)
    with pytest.raises(np.linalg.LinAlgError):
        cal.parameter_covariance(np.array([[1.0, 1.0], [2.0, 2.0]]), C, [1.0, 1.0])


def test_no_recompilation_across_calibration_iterations(tiny, tmp_path):
    from jaxdem.scenarios import slump_calibration as slump

    model = slump.SlumpEnsemble(tiny)
    bounds = {"fricr": (0.005, 1.0), "fricd": (0.01, 1.5)}
    tgt, sig = {"H_mm": 1.5, "angle_deg": 20.0}, {"H_mm": 0.1, "angle_deg": 0.9}
    cal.calibrate(model, tgt, sig, {"fricr": 0.1, "fricd": 0.3}, bounds, max_iter=1, progress=False,
                  evaluate_final=False)
    n0 = simulate.advance._cache_size()
    s = cal.calibrate(model, tgt, sig, {"fricr": 0.4, "fricd": 0.8}, bounds, max_iter=2, progress=False,
                      out=str(tmp_path / "s.json"))
    assert simulate.advance._cache_size() == n0
    assert len(s["loss_history"]) == 2 and s["simulations"] == 2 * 4 + 1
    lo = np.array([b[0] for b in bounds.values()])
    hi = np.array([b[1] for b in bounds.values()])
    th = np.array([[it["theta"][k] for k in bounds] for it in s["iterations"]])
    assert np.all(th > lo) and np.all(th < hi)


def test_with_lift_relifts_the_same_columns_at_another_speed(tiny):
    fast = tiny.with_lift(lift_speed=0.6, settle_s=0.002)
    assert fast.sv["lift_speed"] == 0.6 and tiny.sv["lift_speed"] == TINY["lift_speed"]
    rmax = float(np.max(np.asarray(tiny.states.radius)))
    assert fast.t_clear == pytest.approx((TINY["fill_height"] + 2 * rmax) / 0.6)
    assert fast.n_steps == int(np.ceil((fast.t_clear + 0.002) / float(tiny.params.dt)))
    np.testing.assert_array_equal(np.asarray(fast.states.position), np.asarray(tiny.states.position))
    assert np.all(np.asarray(tiny.states.walls.cyl_velocity)[..., 2] == TINY["lift_speed"])
    # The tube really moves at the new speed: its base rises v * n * dt over n steps.
    n = 20
    z0 = np.asarray(fast.member(0).walls.cyl_base)[:, 2]
    s = simulate.advance(fast.member(0), fast.params, fast.config, jnp.asarray(n, jnp.int32))
    np.testing.assert_allclose(np.asarray(s.walls.cyl_base)[:, 2] - z0, 0.6 * n * float(fast.params.dt), rtol=1e-9)
    with pytest.raises(ValueError, match="lift_speed"):
        tiny.with_lift(lift_speed=0.0)
    with pytest.raises(ValueError, match="settle_s"):
        tiny.with_lift(settle_s=-1.0)


def test_evaluation_cache_replays_member_runs_exactly(tiny, tmp_path):
    """A second model on the same preparation reads each member run from the cache (identical
    outputs and hard measures, no simulation); another theta or another fixed value is a miss,
    and another preparation has another fingerprint."""
    import dataclasses

    from jaxdem.scenarios import slump_calibration as slump

    short = dataclasses.replace(tiny, n_steps=300)
    th = np.array([0.2, 0.4])
    a = slump.SlumpEnsemble(short, cache=str(tmp_path))
    ya = a.evaluate(th)
    assert a.cache_hits == 0 and a.simulations == 1 and len(list(tmp_path.glob("*.json"))) == 1
    b = slump.SlumpEnsemble(short, cache=str(tmp_path))
    yb = b.evaluate(th)
    assert b.cache_hits == 1 and b.simulations == 1 and b.last_states == []
    np.testing.assert_array_equal(ya, yb)
    import json

    assert json.dumps(b.last_hard) == json.dumps(a.last_hard)  # NaN-safe equality
    b.evaluate(np.array([0.2, 0.41]))
    assert b.cache_hits == 1 and len(list(tmp_path.glob("*.json"))) == 2
    c = slump.SlumpEnsemble(short, fixed={"frics": 0.5}, cache=str(tmp_path))
    c.evaluate(th)
    assert c.cache_hits == 0
    assert dataclasses.replace(short, n_steps=301).fingerprint() != short.fingerprint()


def test_base_angle_reading_is_atan_H_over_R99_and_cached_apart(tiny, tmp_path):
    """angle="base" gives (H, atan(H / R99)) with the soft R99 of the final state; its member runs
    are cached under their own key (the flank model's file is never read for it)."""
    import dataclasses

    from jaxdem import measure
    from jaxdem.scenarios import slump_calibration as slump

    short = dataclasses.replace(tiny, n_steps=300)
    th = np.array([0.2, 0.4])
    flank = slump.SlumpEnsemble(short, cache=str(tmp_path))
    yf = flank.evaluate(th)
    base = slump.SlumpEnsemble(short, cache=str(tmp_path), angle="base")
    yb = base.evaluate(th)
    assert base.cache_hits == 0 and len(list(tmp_path.glob("*.json"))) == 2
    s = base.last_states[0]
    R = float(measure.soft_footprint_radius(s.position, s.radius, s.active, 0.99))
    assert yb[0, 0] == pytest.approx(yf[0, 0], rel=1e-12)
    assert yb[0, 1] == pytest.approx(math.degrees(math.atan2(yb[0, 0] * 1e-3, R)), rel=1e-9)
    again = slump.SlumpEnsemble(short, cache=str(tmp_path), angle="base")
    np.testing.assert_array_equal(again.evaluate(th), yb)
    assert again.cache_hits == 1
    with pytest.raises(ValueError, match="angle"):
        slump.SlumpEnsemble(short, angle="flank_fit")


def test_noise_weighted_sigma_adds_the_standard_error_of_the_mean():
    """Members (3, 1) and (5, 3) around (4, 2): sd sqrt(2) each, se = 1 for two members, so the
    weights 0.3 and 0.9 become sqrt(1.09) and sqrt(1.81)."""

    class Two:
        names = ("fricr", "fricd")

        def evaluate(self, theta):
            return np.array([[3.0, 1.0], [5.0, 3.0]]) + 0.0 * theta.sum()

    sig, info = cal.noise_weighted_sigma(Two(), {"fricr": 0.1, "fricd": 0.3}, {"H_mm": 0.3, "angle_deg": 0.9})
    assert sig == pytest.approx({"H_mm": math.sqrt(1.09), "angle_deg": math.sqrt(1.81)})
    assert info["seed_standard_error"] == pytest.approx({"H_mm": 1.0, "angle_deg": 1.0})
    with pytest.raises(ValueError, match="weights"):
        cal.noise_weighted_sigma(Two(), {"fricr": 0.1, "fricd": 0.3}, {"H_mm": 0.3})


def test_study_script_refuses_a_bad_fit_choice_before_any_work(tmp_path):
    """calibration/calibrate_slump.py --fit: one to three different coefficients of fricr, fricd,
    frics; a fixed value may not be a fitted one; a start names fitted coefficients only, inside
    the box (all refused before the columns are prepared)."""
    import importlib.util
    import os

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    spec = importlib.util.spec_from_file_location("calibrate_slump", os.path.join(root, "calibration", "calibrate_slump.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "never"
    with pytest.raises(ValueError, match="--fit"):
        mod.main(["--stage", "real", "--fit", "fricr,fric", "--out", str(out)])
    with pytest.raises(ValueError, match="--fit"):
        mod.main(["--stage", "real", "--fit", "fricr,fricr", "--out", str(out)])
    with pytest.raises(ValueError, match="--init field 'fricd'"):
        mod.main(["--stage", "real", "--fit", "fricr,frics", "--fix", "fricd=0.08", "--init", "fricd=0.2",
                  "--out", str(out)])
    with pytest.raises(ValueError, match="fitted coefficient"):
        mod.main(["--stage", "real", "--fit", "fricr,frics", "--fix", "frics=1.0", "--out", str(out)])
    with pytest.raises(ValueError, match="fitted coefficient"):
        mod.main(["--stage", "real", "--fit", "fricr,fricd,frics", "--fix", "frics=1.0", "--out", str(out)])
    with pytest.raises(ValueError, match="frics"):
        mod.main(["--stage", "real", "--fit", "fricr,fricd,frics", "--init", "frics=3.0", "--out", str(out)])
    # A wider box admits a start the default box refuses; a malformed box is refused.
    with pytest.raises(ValueError, match="fricr"):
        mod.main(["--stage", "real", "--init", "fricr=1.3,fricd=0.1", "--out", str(out)])
    with pytest.raises(ValueError, match="--bounds fricr"):
        mod.main(["--stage", "real", "--bounds", "fricr=1.0:0.5", "--out", str(out)])
    with pytest.raises(ValueError, match="--bounds item"):
        mod.main(["--stage", "real", "--bounds", "fric=0.1:1", "--out", str(out)])
    with pytest.raises(ValueError, match="--loss-tol"):
        mod.main(["--stage", "real", "--loss-tol", "-1", "--out", str(out)])
    with pytest.raises(ValueError, match="--prepare"):
        mod.main(["--stage", "synthetic", "--out", str(out)])
    with pytest.raises(ValueError, match="--prepare"):
        mod.main(["--stage", "real,study", "--prepare", "start", "--out", str(out)])
    assert not out.exists()


class _PreparedLinear:
    """A linear model whose members depend on where they were prepared: outputs
    A theta + b + C p for members prepared at p (the slump column packed by grains of p)."""

    names = ("fricr", "fricd")
    n_members = 2
    A = np.array([[2.0, 0.5], [-10.0, 30.0]])
    b = np.array([1.0, 10.0])
    C = np.array([[-1.0, 0.0], [0.0, 5.0]])

    def __init__(self, point):
        self.p = np.array([point[k] for k in self.names])
        self.simulations = 0
        self.prepared = None

    def evaluate(self, theta):
        self.simulations += self.n_members
        y = self.A @ np.asarray(theta) + self.b + self.C @ self.p
        return y[None] + np.array([[0.01, -0.1], [-0.01, 0.1]])


def test_prepared_at_iterate_reads_every_iterate_on_its_own_members():
    """Members re-made at each iterate: Gauss-Newton (whose FD Jacobian leaves the preparation's
    own dependence C out) converges to the point where the consistently prepared outputs hit the
    target, (A + C) theta + b = y; members prepared once at the start would stop elsewhere."""
    truth = np.array([0.3, 0.6])
    y = (_PreparedLinear.A + _PreparedLinear.C) @ truth + _PreparedLinear.b
    target, sigma = {"H_mm": y[0], "angle_deg": y[1]}, {"H_mm": 0.1, "angle_deg": 0.9}
    bounds = {"fricr": (0.005, 1.0), "fricd": (0.01, 1.5)}
    init = {"fricr": 0.1, "fricd": 0.3}
    made = []

    def make(point):
        made.append(point)
        return _PreparedLinear(point)

    m = cal.PreparedAtIterate(make, ("fricr", "fricd"), initial=init)
    kw = dict(fd_steps={"fricr": 0.25, "fricd": 0.25}, direction="gauss_newton", loss_tol=1e-10, max_iter=25,
              progress=False, fitted="last")
    s = cal.calibrate(m, target, sigma, init, bounds, **kw)
    assert [s["fitted"]["fricr"], s["fitted"]["fricd"]] == pytest.approx(truth.tolist(), abs=1e-4)
    # One preparation per distinct centre: the start (once, though the loop visits it again) and
    # each later iterate; the final evaluation at the last iterate reuses its members.
    centres = [tuple(it["theta"].values()) for it in s["iterations"]]
    assert len(made) == len(set(centres)) and made[0] == init
    assert [p["at"] for p in s["preparations"]] == made
    assert s["simulations"] == m.simulations == 4 * 2 * len(centres) + 2
    # The loss at every iterate is read on that iterate's members.
    for it in s["iterations"]:
        th = np.array(list(it["theta"].values()))
        expect = (_PreparedLinear.A + _PreparedLinear.C) @ th + _PreparedLinear.b
        assert list(it["outputs"].values()) == pytest.approx(expect.tolist(), rel=1e-9)
    fixed = cal.calibrate(_PreparedLinear(init), target, sigma, init, bounds, **kw)
    assert abs(fixed["fitted"]["fricr"] - truth[0]) > 0.05  # once-prepared members stop elsewhere


def test_slump_model_prepares_the_columns_where_it_is_told(tmp_path):
    """prepare="start" fills and settles the columns with the start's and the fixed coefficients
    (the same column as the scenario's own build with them); "defaults" with the scenario's;
    "iterate" re-makes them when the centre moves; a bad mode or a missing start is refused."""
    jaxdem.enable_float64()
    from jaxdem.scenarios import slump, slump_calibration as sc

    kw = dict(seeds=(0,), scale="small", dtype="float64", names=("fricr",), fixed={"frics": 0.9}, settle_s=0.002,
              **TINY)
    start = {"fricr": 0.8}
    m, sv = sc.slump_model(prepare="start", start=start, **kw)
    st, _, params, _ = slump.build("small", 0, "float64", False, **TINY, fricr=0.8, frics=0.9)
    assert m.prepared.n_grains == (st.n,)
    np.testing.assert_array_equal(np.asarray(m.prepared.states.position)[0, :st.n], np.asarray(st.position))
    assert float(m.prepared.params.fricr) == pytest.approx(0.8) and float(m.prepared.params.frics) == pytest.approx(0.9)
    d, _ = sc.slump_model(prepare="defaults", start=None, **kw)
    assert float(d.prepared.params.fricr) == pytest.approx(0.1) and d.fixed == {"frics": 0.9}
    it, _ = sc.slump_model(prepare="iterate", start=start, **kw)
    first = it.prepared
    it.at_iterate(np.array([0.8]))
    assert it.prepared is first
    it.at_iterate(np.array([0.4]))
    assert float(it.prepared.params.fricr) == pytest.approx(0.4) and len(it.preparations) == 2
    with pytest.raises(ValueError, match="prepare"):
        sc.slump_model(prepare="once", start=start, **kw)
    with pytest.raises(ValueError, match="start"):
        sc.slump_model(prepare="iterate", start=None, **kw)


def test_column_cache_returns_the_built_column(tmp_path, monkeypatch):
    """build(cache=True) stores the levelled column; a second call reads it: the same grains,
    motion, contact history and time step, and the same lift to 1e-12 m (dropping the restored
    history moves the grains by ~2e-6 m in this lift); the lift's fields share the entry,
    another seed is another entry."""
    jaxdem.enable_float64()
    from jaxdem import simulate
    from jaxdem.scenarios import slump

    monkeypatch.setenv("JAXDEM_CACHE", str(tmp_path))
    col = dict(TINY, tube_diameter=4.0e-3, fill_height=3.0e-3, prep_time=0.02, relax_time=0.002)  # ~70 grains in contact
    a = slump.build("small", 0, "float64", False, cache=True, **col)
    assert len(list(tmp_path.glob("slump-column-*.npz"))) == 1
    assert float(jnp.abs(a[0].pair_history["tangential"]).max()) > 1e-7  # springs to restore
    b = slump.build("small", 0, "float64", False, cache=True, **col)
    assert len(list(tmp_path.glob("slump-column-*.npz"))) == 1
    for f in ("position", "velocity", "angular_velocity", "radius", "time"):
        np.testing.assert_array_equal(np.asarray(getattr(a[0], f)), np.asarray(getattr(b[0], f)))
    assert float(a[2].dt) == float(b[2].dt) and a[3] == b[3]
    n = 400
    sa = simulate.advance(slump._start_lift(a[0], 0.3), a[2], a[1], jnp.asarray(n, jnp.int32))
    sb = simulate.advance(slump._start_lift(b[0], 0.3), b[2], b[1], jnp.asarray(n, jnp.int32))
    np.testing.assert_allclose(np.asarray(sb.position), np.asarray(sa.position), rtol=0, atol=1e-12)
    slump.build("small", 0, "float64", False, cache=True, **{**col, "lift_speed": 0.1})  # the lift's field: same entry
    assert len(list(tmp_path.glob("slump-column-*.npz"))) == 1
    slump.build("small", 1, "float64", False, cache=True, **col)
    assert len(list(tmp_path.glob("slump-column-*.npz"))) == 2


@pytest.mark.slow
def test_point_stage_reads_the_ensemble_on_columns_filled_at_the_point(tmp_path):
    """calibrate_slump.py --stage point --prepare start: one reduced-scale column filled with the
    point's coefficients (the grain count of the scenario's own build with them), its soft and
    hard measures and their means written to point{tag}.json; the same command again replays
    the cached member run."""
    import importlib.util
    import json
    import os

    from jaxdem.scenarios import slump, slump_calibration as sc

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    spec = importlib.util.spec_from_file_location("calibrate_slump", os.path.join(root, "calibration", "calibrate_slump.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    argv = ["--stage", "point", "--scale", "reduced", "--seeds", "0", "--init", "fricr=0.6,fricd=0.2",
            "--fix", "frics=0.9", "--prepare", "start", "--settle-ms", "2", "--tag", "_t", "--out", str(tmp_path)]
    mod.main(argv)
    res = json.load(open(tmp_path / "point_t.json"))
    st, *_ = slump.build("small", 0, "float64", False, cache=True, **sc.REDUCED_SCALE, fricr=0.6, fricd=0.2, frics=0.9)
    assert res["grains_per_seed"] == [st.n]
    assert res["outputs"]["H_mm"] == pytest.approx(res["members"][0][0])
    assert res["hard_mean"]["pile_height_mm"] == pytest.approx(res["hard"][0]["pile_height_mm"])
    # 2 ms after clearing the pile still flows: the member says it is not at rest.
    assert res["at_rest"] == [False] and res["hard"][0]["translational_ke_per_grain_J"] > 1e-12
    assert res["at"] == {"fricr": 0.6, "fricd": 0.2} and res["fixed_during_lift"] == {"frics": 0.9}
    mod.main(argv)
    assert json.load(open(tmp_path / "point_t.json"))["members"] == res["members"]
    assert len(list((tmp_path / "evaluations").glob("*.json"))) == 1


def test_hard_measures_report_the_kinetic_energy_and_rest(tiny):
    """measure_hard's translational energy per grain equals the integrator's (ghost grains, which
    are inactive, left out), and at_rest compares it with the scenario's rest_ke_per_grain."""
    from jaxdem.scenarios import slump

    st = tiny.member(0)
    st = st.replace(velocity=st.velocity.at[0].set(jnp.array([0.01, 0.0, -0.02])))
    n = int(np.asarray(st.active).sum())
    h = slump.measure_hard(st, tiny.sv, params=tiny.params)
    ke = float(simulate.translational_kinetic_energy(st.replace(velocity=jnp.where(st.active[:, None], st.velocity, 0.0)),
                                                     tiny.params)) / n
    assert h["translational_ke_per_grain_J"] == pytest.approx(ke, rel=1e-9) and ke > 0
    assert h["at_rest"] == (ke < tiny.sv["rest_ke_per_grain"])
    still = slump.measure_hard(st.replace(velocity=jnp.zeros_like(st.velocity)), tiny.sv, params=tiny.params)
    assert still["at_rest"] and still["translational_ke_per_grain_J"] == 0.0
    assert "at_rest" not in slump.measure_hard(st, tiny.sv)
