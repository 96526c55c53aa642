"""Drop test scenario: batched sweep equals single runs; outputs; bad input."""

import json
import math
import os

import numpy as np
import pytest

from jaxdem.scenarios import drop

# bond_time 0: the bridges switch on at impact (the bonding phase has its own test).
TINY = dict(n_particles=60, prep_time=0.002, max_time=0.001, output_interval=0.0005, coordination=5.5, bond_time=0.0)


def test_batched_sweep_matches_single_runs(tmp_path):
    rows = drop.sweep(str(tmp_path / "sw"), saturations=[0.02, 0.05], contact_angles_deg=[40.0], heights_cm=[25.0, 75.0],
                      progress=False, **TINY)
    assert len(rows) == 4
    table = json.load(open(tmp_path / "sw" / "table.json"))["rows"]
    assert [r["saturation"] for r in table] == [0.02, 0.02, 0.05, 0.05]
    assert os.path.exists(tmp_path / "sw" / "table.csv")
    # The single run reads the plug the sweep prepared from the cache: same result as a fresh one.
    single = drop.run_drop(str(tmp_path / "one"), saturation=0.05, drop_height_cm=75.0, contact_angle_deg=40.0,
                           progress=False, **TINY)
    assert "from_cache" in single["plug_preparation"]
    assert "from_cache" not in json.load(open(tmp_path / "sw" / "table.json"))["plug"]["plug_preparation"]
    batched = json.load(open(tmp_path / "sw" / rows[3]["folder"] / "summary.json"))
    assert single["VOL"] == pytest.approx(batched["VOL"], rel=1e-12)
    assert single["pile_height_mm"] == pytest.approx(batched["pile_height_mm"], abs=1e-6)
    from jaxdem.io import read_trajectory
    a = read_trajectory(str(tmp_path / "one" / "trajectory.h5"))["position"][-1]
    b = read_trajectory(str(tmp_path / "sw" / rows[3]["folder"] / "trajectory.h5"))["position"][-1]
    np.testing.assert_allclose(a, b, atol=1e-8)
    # The cases differ (VOL and impact speed are really per case).
    assert rows[0]["VOL"] < rows[2]["VOL"]
    s0 = json.load(open(tmp_path / "sw" / rows[0]["folder"] / "summary.json"))
    assert s0["impact_velocity_m_per_s"] == pytest.approx(math.sqrt(2 * 9.81 * 0.25))
    # The rest rule is translational (a spinning grain does not hold the run open).
    assert 0 <= s0["translational_kinetic_energy_J"] <= s0["kinetic_energy_J"]
    assert s0["at_rest"] == (s0["translational_kinetic_energy_J"]
                             < s0["scenario_parameters"]["rest_ke_per_grain"] * s0["particle_count"])
    # The capillary binding at impact = the bridge work over ALL pairs of the first frame (brute
    # force: the wet pair list must hold every bridge), over 1/2 m v^2 of the grains.
    from jaxdem.contact import capillary_work
    t0 = read_trajectory(str(tmp_path / "sw" / rows[0]["folder"] / "trajectory.h5"))
    x, r = np.asarray(t0["position"][0], float), np.asarray(t0["radius"][0], float)
    i, j = np.triu_indices(len(r), 1)
    gap = np.linalg.norm(x[i] - x[j], axis=1) - r[i] - r[j]
    p = s0["parameters"]
    w = float(np.sum(np.asarray(capillary_work(gap, r[i], r[j], surface_tension=p["surface_tension"],
                                               contact_angle=p["contact_angle"], vol=p["VOL"]), float)))
    assert w > 0 and s0["capillary_binding_energy_J"] == pytest.approx(w, rel=1e-4)
    ke = 0.5 * p["density"] * 4 / 3 * math.pi * np.sum(r**3) * s0["impact_velocity_m_per_s"] ** 2
    assert s0["capillary_binding_over_impact_kinetic_energy"] == pytest.approx(w / ke, rel=1e-4)
    assert rows[0]["capillary_binding_over_impact_kinetic_energy"] == pytest.approx(w / ke, rel=1e-4)
    # The same plug and VOL at 3x the impact energy (75 cm): a third of the ratio.
    assert rows[1]["capillary_binding_over_impact_kinetic_energy"] == pytest.approx(w / ke / 3, rel=1e-3)
    assert os.path.getsize(tmp_path / "one" / "top_view.png") > 1000


@pytest.mark.slow  # keeps the default suite within its 15-minute budget
def test_prep_physics_prepares_with_other_physics_than_the_impact(tmp_path):
    """`prep_physics` changes only the dry preparation: an impact at NDAMP 0.9 reuses the plug
    prepared at the default NDAMP, and the summary says which physics did what."""
    drop.sweep(str(tmp_path / "a"), cases=[(0.05, 40.0, 25.0)], progress=False, **TINY)
    rows = drop.sweep(str(tmp_path / "b"), cases=[(0.05, 40.0, 25.0)], progress=False, NDAMP=0.9,
                      prep_physics={"NDAMP": 0.7}, **TINY)
    s = json.load(open(tmp_path / "b" / rows[0]["folder"] / "summary.json"))
    assert "from_cache" in s["plug_preparation"]
    assert s["plug_preparation"]["physics_overrides"] == {"NDAMP": 0.7}
    assert s["parameters"]["NDAMP"] == pytest.approx(0.9)
    # Without prep_physics an NDAMP change is another plug (a cache miss).
    rows = drop.sweep(str(tmp_path / "c"), cases=[(0.05, 40.0, 25.0)], progress=False, NDAMP=0.9, **TINY)
    assert "from_cache" not in json.load(open(tmp_path / "c" / rows[0]["folder"] / "summary.json"))["plug_preparation"]


def test_bonding_in_the_ring_pulls_grains_into_contact(tmp_path):
    """`bond_time`: the plug first rests in its ring with its bridges on. The bridges pull grains
    into contact (coordination rises above the dry plug's) and the summary reports it. (Bonding
    also ends once at rest, by the run's rest_ke_per_grain.)"""
    rows = drop.sweep(str(tmp_path / "one"), cases=[(0.05, 40.0, 25.0)], progress=False, **{**TINY, "bond_time": 0.003})
    plug = json.load(open(tmp_path / "one" / "table.json"))["plug"]
    (b,) = plug["bonding"]
    dt = json.load(open(tmp_path / "one" / rows[0]["folder"] / "summary.json"))["time_step_s"]
    assert b["bond_steps"] == math.ceil(0.003 / dt)
    assert b["kinetic_energy_after_bond_J"] > 0
    assert b["coordination_number_after_bond"] > plug["coordination_number_measured"] + 0.5
    assert rows[0]["pile_height_mm"] > 0
    with pytest.raises(ValueError, match="bond_time"):
        drop.sweep(str(tmp_path / "bad"), cases=[(0.05, 40.0, 25.0)], progress=False,
                   **{**TINY, "prep_time": 1.0, "bond_time": -1.0})


@pytest.mark.slow
def test_bonded_batch_matches_bonded_single_runs(tmp_path):
    """Each case of a batch bonds with its own VOL and angle; a bonded case in a batch is the
    bonded single run."""
    from jaxdem.io import read_trajectory
    # The single case has the batch's largest VOL and angle: the same interaction range.
    cases = [(0.02, 10.0, 25.0), (0.05, 40.0, 25.0)]
    rows = drop.sweep(str(tmp_path / "sw"), cases=cases, progress=False, **{**TINY, "bond_time": 0.002})
    single = drop.sweep(str(tmp_path / "one"), cases=cases[1:], progress=False, **{**TINY, "bond_time": 0.002})
    a = read_trajectory(str(tmp_path / "one" / single[0]["folder"] / "trajectory.h5"))["position"]
    b = read_trajectory(str(tmp_path / "sw" / rows[1]["folder"] / "trajectory.h5"))["position"]
    # The bonded plugs agree to well under a micrometre (grains ~0.4 mm): float32 sums in another
    # pair order (the batch regrows its lists for both members). The 1 ms impact then amplifies
    # such roundoff ~200x (chaotic), so the end states are not compared here; the impact's
    # batched-equals-single is test_batched_sweep_matches_single_runs.
    np.testing.assert_allclose(a[0], b[0], atol=1e-6)
    # ...while the two cases' bonds really made different plugs.
    c = read_trajectory(str(tmp_path / "sw" / rows[0]["folder"] / "trajectory.h5"))["position"]
    assert np.abs(c[0] - b[0]).max() > 1e-5


@pytest.mark.slow  # 34-47 s; default-suite budget (906 s measured in the eighth session)
def test_resume_from_checkpoint_continues_the_same_run(tmp_path):
    """A sweep stopped at 0.5 ms and resumed to 1 ms (contact history from the checkpoint, neighbour
    lists rebuilt) ends where the uninterrupted 1 ms sweep ends; its trajectory has the same frames."""
    from jaxdem.io import read_trajectory
    cases = [(0.02, 40.0, 25.0), (0.05, 40.0, 75.0)]
    ref = drop.sweep(str(tmp_path / "ref"), cases=cases, progress=False, **TINY)
    half = {**TINY, "max_time": 0.0005}
    drop.sweep(str(tmp_path / "res"), cases=cases, progress=False, **half)
    assert os.path.exists(tmp_path / "res" / "checkpoint.npz")
    rows = drop.sweep(str(tmp_path / "res"), cases=cases, progress=False, resume=True, **TINY)
    for r0, r1 in zip(ref, rows):
        a = read_trajectory(str(tmp_path / "ref" / r0["folder"] / "trajectory.h5"))
        b = read_trajectory(str(tmp_path / "res" / r1["folder"] / "trajectory.h5"))
        # Same end (the half run's end-of-run frame, one step after its last interval, stays in
        # the continued file, and the frames after it are counted from there).
        assert b["time"][-1] == pytest.approx(a["time"][-1], rel=1e-6) and np.all(np.diff(b["time"]) >= 0)
        np.testing.assert_allclose(b["position"][-1], a["position"][-1], atol=1e-8)
        np.testing.assert_allclose(b["velocity"][-1], a["velocity"][-1], atol=1e-5)
    s = json.load(open(tmp_path / "res" / rows[0]["folder"] / "summary.json"))
    assert s["resumed_from_time_s"] == pytest.approx(0.0005, rel=1e-3)
    # The stopping rules may change (nothing left to run here: the same end), the physics may not.
    again = drop.sweep(str(tmp_path / "res"), cases=cases, progress=False, resume=True,
                       **{**TINY, "rest_ke_per_grain": 1e-30})
    assert again[0]["pile_height_mm"] == pytest.approx(rows[0]["pile_height_mm"], abs=1e-9)
    # Another physics or case list is refused, naming the field.
    with pytest.raises(ValueError, match="resume"):
        drop.sweep(str(tmp_path / "res"), cases=cases, progress=False, resume=True, NDAMP=0.5, **TINY)
    with pytest.raises(ValueError, match="resume"):
        drop.sweep(str(tmp_path / "nothing"), cases=cases, progress=False, resume=True, **TINY)


@pytest.mark.slow
def test_run_drop_resumes(tmp_path):
    """run_drop writes its trajectory at the top of its folder and a resume continues it there: the
    same end as one uninterrupted run. (Slow set only to keep the default suite under 15 min.)"""
    from jaxdem.io import read_trajectory
    one = {**TINY, "saturation": 0.02, "drop_height_cm": 25.0}
    ref = drop.run_drop(str(tmp_path / "ref"), progress=False, **one)
    drop.run_drop(str(tmp_path / "one"), progress=False, **{**one, "max_time": 0.0005})
    s1 = drop.run_drop(str(tmp_path / "one"), progress=False, resume=True, **one)
    c = read_trajectory(str(tmp_path / "one" / "trajectory.h5"))
    a = read_trajectory(str(tmp_path / "ref" / "trajectory.h5"))
    assert c["time"][-1] == pytest.approx(a["time"][-1], rel=1e-6)
    assert s1["simulated_time_s"] == pytest.approx(ref["simulated_time_s"], rel=1e-6)
    np.testing.assert_allclose(c["position"][-1], a["position"][-1], atol=1e-8)


@pytest.mark.parametrize("kw,field", [(dict(saturations=[1.2]), "saturation"), (dict(contact_angles_deg=[95.0]), "contact_angle"),
                                      (dict(heights_cm=[-1.0]), "drop_height_cm"), (dict(cases=[]), "cases"),
                                      (dict(cases=[(0.1, 40.0)]), "cases"), (dict(cases=[(0.1, 95.0, 25.0)]), "contact_angle")])
def test_bad_sweep_inputs(tmp_path, kw, field):
    with pytest.raises(ValueError, match=field):
        drop.sweep(str(tmp_path), progress=False, **{**TINY, "prep_time": 0.0}, **kw)


@pytest.mark.parametrize("field", ["capillary_walls", "capillary_on_contact", "rolling_law"])
def test_bad_law_switch_fails_before_preparation(tmp_path, field):
    with pytest.raises(ValueError, match=field):
        drop.sweep(str(tmp_path), cases=[(0.05, 40.0, 25.0)], progress=False, **{field: 2}, **TINY)


def test_cli_resume_errors_name_the_problem(tmp_path, capsys):
    from jaxdem.cli import main
    assert main(["run", "shpb", "--resume", "--out", str(tmp_path / "s")]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(["run", "slump", "--resume", "--out", str(tmp_path / "s")]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    assert main(["sweep", "drop", "--resume", "--cases", "0.05:40:25", "--set", "n_particles=60",
                 "--set", "prep_time=0.0", "--out", str(tmp_path / "d"), "--quiet"]) == 2
    assert "no checkpoint" in capsys.readouterr().err


def test_bad_physical_inputs():
    from jaxdem.params import make_params
    with pytest.raises(ValueError, match="VOL"):
        make_params(VOL=0.0)
    with pytest.raises(ValueError, match="surface_tension"):
        make_params(surface_tension=-0.07)
    with pytest.raises(ValueError, match="contact_angle"):
        make_params(contact_angle=math.radians(90))


def test_table5_cases_and_paper_values_match_the_shared_tables():
    path = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "paper_tables.json")
    if not os.path.exists(path):
        pytest.skip("the project's shared paper tables are not next to this checkout")
    t = json.load(open(path))["drop_test"]
    cases = drop.table5_cases()
    assert len(cases) == len(set(cases)) == 18
    for h in (25, 75):
        tab = t["table5_ls_dyna_pile_height"][f"h{h}"]
        want = {(float(s), 40.0): v for s, v in tab["saturation_sweep_theta40"].items()}
        want.update({(0.1, float(a)): v for a, v in tab["contact_angle_sweep_S0.10"].items()})
        assert {(s, a) for s, a, hh in cases if hh == h} == set(want)
        assert {k: drop.PAPER_LSDYNA_MM[(*k, float(h))] for k in want} == want
        for s, v in t["table2_pile_height"][f"h{h}"]["experiment"].items():
            assert drop.PAPER_EXPERIMENT_MM[(float(s), 40.0, float(h))] == tuple(v)
        for s, v in t["table2_pile_height"][f"h{h}"]["ls_dyna_simulation"].items():
            # Table 2's LS-DYNA column repeats Table 5's S sweep except at S = 0.3, h = 75 (5.5 vs 5.2).
            assert drop.PAPER_LSDYNA_MM[(float(s), 40.0, float(h))] == v or (s, h) == ("0.30", 75)


@pytest.mark.slow  # 30 s (a subprocess with two host devices); batching itself: test_batched_sweep_matches_single_runs
def test_cli_sweep_sharded_over_two_host_devices(tmp_path):
    """`jaxdem sweep drop` with explicit cases, split over two (host) devices, with sphere-plate
    bridges and bridges formed on contact (whose per-pair flag the dry plug's history lacks: it
    starts at zero). One subprocess: the device count is fixed when JAX starts."""
    import subprocess, sys
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    r = subprocess.run([sys.executable, "-m", "jaxdem.cli", "sweep", "drop", "--cases", "0.02:40:25,0.05:10:75",
                        "--set", "n_particles=60", "--set", "prep_time=0.002",
                        "--set", "max_time=0.0005", "--set", "coordination=5.5", "--set", "bond_time=0",
                        "--out", str(tmp_path), "--quiet", "--set", "capillary_walls=1", "--set", "capillary_on_contact=1"],
                       env=env, capture_output=True, text=True,
                       cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert r.returncode == 0, r.stderr[-2000:]
    assert (tmp_path / "table.csv").read_text().count("\n") == 3
    table = json.load(open(tmp_path / "table.json"))
    assert table["devices"] == 2
    # Explicit cases (paper Table 5's one-parameter sweeps), in the order given, not their product.
    assert [os.path.basename(row["folder"]) for row in table["rows"]] == ["S0.02_theta40_h25", "S0.05_theta10_h75"]
    s1 = json.load(open(tmp_path / "S0.05_theta10_h75" / "summary.json"))
    assert s1["parameters"]["contact_angle"] == pytest.approx(math.radians(10.0))
    assert s1["impact_velocity_m_per_s"] == pytest.approx(math.sqrt(2 * 9.81 * 0.75))


@pytest.mark.slow
def test_reduced_scale_trends_follow_the_paper(tmp_path):
    """Paper section 4.2 / Table 5: higher saturation and lower contact angle give a higher pile.

    The reduced scale of `results/drop_rest.py`: paper-size grains (size_scale 1) in a 5 mm x
    3 mm plug, 1,367 grains, nc = 5.5, h = 25 cm, run until at rest (at most 0.15 s: the core of
    the frictional plug springs up off the plate at impact and lands again after roughly 0.1 s,
    so shorter runs measure material in flight). Long: one case steps at about 2-3e5 particle-steps/s on the 2-core CPU
    (about 1.5-2.5 h per case of 1.7e6 steps, plus 15 min of plug preparation); GPU work:
    `python -m pytest -m slow tests/test_drop.py -k trends`.

    Expected to FAIL with the present physics at this scale: the plug shatters at h = 25 cm and no
    grain stays at the centre (results/README.md, drop_reduced); the test states the paper's
    finding that the model has to reproduce.
    """
    cases = [(0.05, 40.0, 25.0), (0.3, 40.0, 25.0), (0.1, 10.0, 25.0), (0.1, 80.0, 25.0)]
    rows = drop.sweep(str(tmp_path), cases=cases, progress=False, **drop.REDUCED_PLUG, max_time=0.15,
                      output_interval=5e-3, pair_capacity_factor=1.3)
    assert all(r["at_rest"] for r in rows), rows
    # At rest nothing is in flight, so the highest top at the centre is the pile height (a
    # photograph's); the contiguous height would read 0 for a dome over a cavity (seen at h = 5 cm).
    H = {(r["saturation"], r["contact_angle_deg"]): r["pile_height_mm"] for r in rows}
    assert H[(0.3, 40.0)] > H[(0.05, 40.0)], H
    assert H[(0.1, 10.0)] > H[(0.1, 80.0)], H


@pytest.mark.slow  # keeps the default suite within its 15-minute budget
def test_batched_overflow_regrows_and_matches_single_run():
    import dataclasses
    import jax.numpy as jnp
    from jaxdem import neighbors, simulate
    from jaxdem.contact.model import zero_history
    from jaxdem.scenarios import column

    state, config, p, _ = column.build("small", n_particles=120, drop_velocity=1.0)
    ref, _, _ = simulate.run(state, p, config, 2000, chunk=1000, progress=False)
    small = dataclasses.replace(config.neighbors, pair_capacity=8)
    pl, small = neighbors.allocate(state.position, state.radius, state.active, small, walls=state.walls,
                                   capacity_factor=0.0, min_pairs_per_particle=0.0)
    st = state.replace(pairs=dataclasses.replace(pl, overflow=jnp.asarray(False)),
                       pair_history=zero_history((small.pair_capacity,), jnp.float32))
    cfg = dataclasses.replace(config, neighbors=small)
    from jaxdem import batch
    states = batch.stack([st, st])
    pb = batch.stack([p, p])
    out, cfg2, info = batch.run_batched(states, pb, cfg, 2000, chunk=1000, progress=False)
    assert info["regrows"] >= 1 and cfg2.neighbors.pair_capacity > 8
    np.testing.assert_allclose(np.asarray(out.position[1]), np.asarray(ref.position), atol=1e-9)




def test_plug_preparation_cut_short_continues_from_its_partial_state(tmp_path, monkeypatch):
    """A dry-plug settling interrupted after two chunks leaves its state beside the cache entry;
    the next call continues from there (not from the pour) and gives the plug of an
    uninterrupted preparation; the partial state is removed once the entry is written."""
    from jaxdem.experiment import Run
    from jaxdem.scenarios import drop_plug

    kw = {**TINY, "prep_time": 0.004}
    run_ = Run("drop", drop.FIELDS, None, scale="small", seed=0, dtype="float32", progress=False, overrides=kw)
    sv, params = run_.sv, run_.params
    real = drop_plug.run

    def crashing(*a, on_chunk=None, **k):
        seen = []

        def oc(s):
            on_chunk(s)
            seen.append(1)
            if len(seen) == 2:
                raise RuntimeError("cut short")
        return real(*a, on_chunk=oc, **k)

    monkeypatch.setenv("JAXDEM_CACHE", str(tmp_path / "a"))
    monkeypatch.setattr(drop_plug, "run", crashing)
    with pytest.raises(RuntimeError, match="cut short"):
        drop_plug.prepare_plug(sv, params, progress=False)
    assert len(list((tmp_path / "a").glob("drop-plug-*.partial.npz"))) == 1
    monkeypatch.setattr(drop_plug, "run", real)
    resumed = drop_plug.prepare_plug(sv, params, progress=False)
    assert resumed.info["prep_resumed_from_step"] == 10000 and resumed.info["prep_steps"] > 10000
    assert not list((tmp_path / "a").glob("drop-plug-*.partial.npz"))
    monkeypatch.setenv("JAXDEM_CACHE", str(tmp_path / "b"))
    whole = drop_plug.prepare_plug(sv, params, progress=False)
    assert whole.info["prep_resumed_from_step"] == 0
    np.testing.assert_allclose(resumed.position, whole.position, rtol=0, atol=1e-9)
