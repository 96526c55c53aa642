"""Slump scenario at a tiny size: the column collapses when the tube is lifted; outputs written."""

import json
import os
import shutil

import numpy as np
import pytest

from jaxdem.scenarios import slump


def _load_tool(name):
    """A documented tool of `results/` (a script, not a package module)."""
    import importlib.util

    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "results", f"{name}.py")
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_tiny_slump_collapses_and_writes_contract(tmp_path):
    # Soft grains (E = 70 MPa, as the calibration tests use): a 32x larger time step, 3,640 steps
    # instead of 115,084, so the contract test costs its compilation, not the stepping.
    s = slump.run_slump(str(tmp_path), n_particles=150, prep_time=0.008, relax_time=0.001, lift_speed=0.3,
                        max_time=0.02, progress=False, youngs_modulus=70e6)
    assert s["tube_cleared"]
    assert 0 < s["pile_height_mm"] < 4.0  # levelled at 4 mm; lifting the tube lets it spread
    # 150 coarse grains, 20 ms: still flowing, too few flank bins for a reliable angle (the
    # estimator itself is tested on known shapes); the profile must still fall towards its edge.
    h = [v for v in s["radial_profile_mm"]["height"] if v is not None]
    assert h[-1] < max(h) and max(h) == pytest.approx(s["pile_height_mm"], abs=1.0)
    for name in ("summary.json", "trajectory.h5", "side_view.png", "profile.png"):
        assert os.path.getsize(tmp_path / name) > 100
    saved = json.load(open(tmp_path / "summary.json"))
    assert saved["target"]["pile_height_mm"] == 7.0 and "radial_profile_mm" in saved
    assert 0 < saved["max_overlap_over_smaller_radius"] < 0.05
    assert "angle_above_monolayer_deg" in saved and len(saved["flank_window_above_monolayer_mm"]) == 2
    assert 0 <= saved["translational_kinetic_energy_J"] <= saved["kinetic_energy_J"]
    v_fill = np.pi * (0.5 * saved["scenario_parameters"]["tube_diameter"]) ** 2 * saved["scenario_parameters"]["fill_height"]
    # The base (99 % of the grain volume) lies outside the tube once it is lifted; base angle and
    # profile exponent follow from it, H and the fill's volume.
    R = saved["footprint_radius_mm"]
    assert 3.5 < R < 30.0
    assert saved["base_angle_deg"] == pytest.approx(np.degrees(np.arctan2(saved["pile_height_mm"], R)), rel=1e-9)
    assert saved["profile_exponent"] == pytest.approx(
        0.5 * (np.sqrt(1 + 8 * np.pi * saved["pile_height_mm"] * 1e-3 * (R * 1e-3) ** 2 / v_fill) - 3), rel=1e-9)
    assert saved["fill_volume_cone_angle_deg"] == pytest.approx(
        np.degrees(np.arctan(np.sqrt(np.pi * (saved["pile_height_mm"] * 1e-3) ** 3 / (3 * v_fill)))), rel=1e-9)
    # The pile's record over the lift: its first frame the lift's start (the levelled column in the
    # tube), its last the final state, so it ends at the summary's measures.
    h = saved["history"]
    assert h["time_s"][0] == 0.0 and h["time_s"][-1] == pytest.approx(saved["simulated_time_s"], rel=1e-4)
    assert len(h["time_s"]) == len(h["pile_height_mm"]) == len(h["footprint_radius_mm"]) == len(h["base_angle_deg"])
    assert h["pile_height_mm"][-1] == pytest.approx(saved["pile_height_mm"], rel=1e-6)
    assert h["footprint_radius_mm"][-1] == pytest.approx(R, rel=1e-6)
    assert h["footprint_radius_mm"][0] <= 0.5 * saved["scenario_parameters"]["tube_diameter"] * 1e3 * (1 + 1e-6)
    assert h["base_angle_deg"] == pytest.approx(np.degrees(np.arctan2(h["pile_height_mm"], h["footprint_radius_mm"])))
    assert saved["footprint_growth_mm_per_s"] == h["footprint_growth_mm_per_s"] > 0  # still spreading at 20 ms
    tool = _load_tool("slump_history")
    out = tmp_path / "history.json"
    tool.main([f"tiny={tmp_path}", "--at", "0.01", "--out", str(out), "--plot", str(tmp_path / "history.png")])
    rec = json.load(open(out))["runs"]["tiny"]
    assert rec["history"] == h and rec["particle_count"] == saved["particle_count"]
    assert abs(rec["at"]["time_s"] - 0.01) <= 0.5 * saved["scenario_parameters"]["output_interval"] + 1e-9
    assert os.path.getsize(tmp_path / "history.png") > 1000
    # A summary without the record (written before it existed): measured again from the trajectory.
    old = tmp_path / "old"
    old.mkdir()
    shutil.copy(tmp_path / "trajectory.h5", old / "trajectory.h5")
    json.dump({k: v for k, v in saved.items() if k != "history"}, open(old / "summary.json", "w"))
    tool.main([f"old={old}", "--out", str(out)])
    again = json.load(open(out))["runs"]["old"]["history"]
    assert again["time_s"] == pytest.approx(h["time_s"]) and again["base_angle_deg"] == pytest.approx(h["base_angle_deg"])
    with pytest.raises(ValueError, match="LABEL=FOLDER"):
        tool.main([str(tmp_path), "--out", str(out)])
    with pytest.raises(ValueError, match="no finished slump run"):
        tool.main([f"none={tmp_path / 'missing'}", "--out", str(out)])


def test_max_overlap_over_the_pair_list_equals_brute_force():
    from jaxdem.state import make_state

    rng = np.random.default_rng(3)
    g = np.arange(4) * 0.37e-3  # spacing below 2 r: every lattice neighbour overlaps
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + 0.3e-3
    x = x + rng.uniform(-2e-5, 2e-5, x.shape)
    r = rng.uniform(0.18e-3, 0.2e-3, len(x))
    state, _ = make_state(x, r, box_lo=(-1e-3,) * 3, box_hi=(3e-3,) * 3)
    state = state.replace(active=state.active.at[5].set(False))
    a = np.arange(len(r)) != 5
    x, r = np.asarray(state.position, float), np.asarray(state.radius, float)
    i, j = np.triu_indices(len(r), 1)
    ok = a[i] & a[j]
    i, j = i[ok], j[ok]
    brute = np.max(np.maximum(r[i] + r[j] - np.linalg.norm(x[i] - x[j], axis=1), 0) / np.minimum(r[i], r[j]))
    assert brute > 0.01
    from jaxdem import measure
    got = measure.max_overlap_ratio(state.position, state.radius, state.pairs.i, state.pairs.j, state.active)
    assert got == pytest.approx(brute, rel=1e-5)


def test_levelling_keeps_pair_history_by_particle_identity():
    import jax.numpy as jnp
    from jaxdem.state import make_state
    from jaxdem.transfer import carry_history, subset_index

    rng = np.random.default_rng(0)
    g = np.arange(5) * 0.39e-3
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + 0.3e-3
    r = np.full(len(x), 0.2e-3)
    kw = dict(box_lo=(-1e-3,) * 3, box_hi=(3e-3,) * 3)
    state, _ = make_state(x, r, **kw)
    i, j = np.asarray(state.pairs.i), np.asarray(state.pairs.j)
    N = state.n
    tag = np.where(i < N, i * 1000.0 + j, 0.0).astype(np.float32)  # history value = identity of the pair
    state = state.replace(pair_history={**state.pair_history, "sliding": jnp.asarray(tag)})
    keep = rng.random(N) > 0.3
    new2old = subset_index(keep)
    new, _ = make_state(x[new2old], r[new2old], **kw)
    new = carry_history(state, new, new2old)
    ni, nj = np.asarray(new.pairs.i), np.asarray(new.pairs.j)
    got = np.asarray(new.pair_history["sliding"])
    checked = 0
    for q in range(len(ni)):
        if ni[q] < new.n:
            assert got[q] == new2old[ni[q]] * 1000.0 + new2old[nj[q]]
            checked += 1
    assert checked > 20


@pytest.mark.slow  # ~21 s of host-side allocation compiles; default-suite budget
def test_rolling_law_switch_reaches_the_lift_config(monkeypatch):
    """`rolling_law=constant` selects the constant rolling torque for the whole slump run,
    through the levelling and the padding of the calibration columns; other values are refused
    before any grain is poured. The settling runs are stubbed out (this is about the static
    config, not the dynamics), and a 20 mm fill keeps every grain of the unsettled column. (The
    default, "spring", is what every other slump test runs.)"""
    from jaxdem import loop

    with pytest.raises(ValueError, match="rolling_law"):
        slump.build(n_particles=60, rolling_law="bogus", progress=False)
    seen = []

    def no_steps(state, config, n_steps, chunk, stepper, **kw):
        seen.append(config.rolling_law)
        return state, config, {}

    monkeypatch.setattr(loop, "run_chunks", no_steps)
    from jaxdem.scenarios import slump_calibration

    prep = slump_calibration.prepare_columns(seeds=(0,), n_particles=60, tube_diameter=3.0e-3, fill_height=20e-3,
                                 rolling_law="constant", dtype="float32")
    assert seen == ["constant"] * 2  # settle and relax
    assert prep.config.rolling_law == "constant" and prep.sv["rolling_law"] == "constant"


def test_slump_resumes_a_crashed_filling(tmp_path, monkeypatch):
    """A crash during the filling (before the lift) loses at most one chunk: `resume` continues the
    settle from the checkpoint and the run ends where the uninterrupted one ends; a fresh run
    removes a stale checkpoint instead of reading it."""
    from jaxdem import checkpoint as ck

    monkeypatch.setattr(slump, "FILL_CHUNK", 400)
    kw = dict(n_particles=120, prep_time=0.006, relax_time=0.0015, lift_speed=0.3, progress=False,
              youngs_modulus=70e6, rest_ke_per_grain=1e-30, max_time=0.004)
    ref = slump.run_slump(str(tmp_path / "ref"), **kw)
    real_save, phases = ck.save, []

    def crash_in_settle(path, members, meta):
        real_save(path, members, meta)
        phases.append(meta.get("phase"))
        if phases.count("settle") == 3:  # the phase's start, then two chunks
            raise RuntimeError("simulated crash")

    monkeypatch.setattr(ck, "save", crash_in_settle)
    with pytest.raises(RuntimeError, match="simulated crash"):
        slump.run_slump(str(tmp_path / "res"), **kw)
    fill = tmp_path / "res" / "checkpoint.npz"
    members, meta = ck.load(str(fill))
    assert meta["phase"] == "settle" and int(members[0]["step"]) == 800
    monkeypatch.setattr(ck, "save", real_save)
    os.makedirs(tmp_path / "stale")
    shutil.copy(fill, tmp_path / "stale" / "checkpoint.npz")
    with pytest.raises(ValueError, match="fricr"):
        slump.run_slump(str(tmp_path / "res"), resume=True, **{**kw, "fricr": 0.5})
    res = slump.run_slump(str(tmp_path / "res"), resume=True, **kw)
    assert ck.load(str(fill))[1]["phase"] == "lift"
    assert res["particle_count"] == ref["particle_count"] and res["steps"] == ref["steps"]
    assert res["pile_height_mm"] == pytest.approx(ref["pile_height_mm"], abs=1e-6)
    from jaxdem.io import read_trajectory
    a = read_trajectory(str(tmp_path / "ref" / "trajectory.h5"))
    b = read_trajectory(str(tmp_path / "res" / "trajectory.h5"))
    np.testing.assert_allclose(b["position"][-1], a["position"][-1], atol=1e-9)
    # A folder holding a stale checkpoint is refused without --overwrite; with it the run starts
    # over and the stale checkpoint (of another fricr: reading it would be refused) is replaced.
    with pytest.raises(ValueError, match="overwrite"):
        slump.run_slump(str(tmp_path / "stale"), **{**kw, "fricr": 0.5})
    fresh = slump.run_slump(str(tmp_path / "stale"), overwrite=True, **{**kw, "fricr": 0.5})
    assert fresh["parameters"]["fricr"] == pytest.approx(0.5)
    assert ck.load(str(tmp_path / "stale" / "checkpoint.npz"))[1]["params"]["fricr"] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="resume"):
        slump.run_slump(str(tmp_path / "none"), resume=True, **kw)


def test_resumed_slump_ends_where_the_uninterrupted_run_ends(tmp_path):
    """A slump stopped 10 ms after the lift started and resumed to 20 ms (state, tube position and
    contact history from the checkpoint, neighbour lists rebuilt) ends where one 20 ms run ends;
    the continued trajectory has the same frames, and another physics is refused."""
    from jaxdem.io import read_trajectory

    kw = dict(n_particles=150, prep_time=0.008, relax_time=0.001, lift_speed=0.3, progress=False,
              youngs_modulus=70e6, rest_ke_per_grain=1e-30)
    ref = slump.run_slump(str(tmp_path / "ref"), max_time=0.02, **kw)
    half = slump.run_slump(str(tmp_path / "res"), max_time=0.01, **kw)
    assert half["resumed_from_time_s"] is None and os.path.exists(tmp_path / "res" / "checkpoint.npz")
    res = slump.run_slump(str(tmp_path / "res"), max_time=0.02, resume=True, **kw)
    assert res["resumed_from_time_s"] == pytest.approx(half["simulated_time_s"], rel=1e-6)
    assert res["steps"] == ref["steps"] and res["simulated_time_s"] == pytest.approx(ref["simulated_time_s"], rel=1e-9)
    a = read_trajectory(str(tmp_path / "ref" / "trajectory.h5"))
    b = read_trajectory(str(tmp_path / "res" / "trajectory.h5"))
    np.testing.assert_allclose(b["time"], a["time"], rtol=1e-9)
    np.testing.assert_allclose(b["position"][-1], a["position"][-1], atol=1e-9)
    np.testing.assert_allclose(b["velocity"][-1], a["velocity"][-1], atol=1e-6)
    assert res["pile_height_mm"] == pytest.approx(ref["pile_height_mm"], abs=1e-6)
    # A run that ended at rest is not stepped again by a resume (here: at rest by any measure).
    again = slump.run_slump(str(tmp_path / "res"), max_time=0.05, resume=True, **{**kw, "rest_ke_per_grain": 1.0})
    assert again["steps"] == res["steps"] and again["pile_height_mm"] == pytest.approx(res["pile_height_mm"], abs=1e-12)
    with pytest.raises(ValueError, match="fricr"):
        slump.run_slump(str(tmp_path / "res"), max_time=0.02, resume=True, **{**kw, "fricr": 0.5})
    with pytest.raises(ValueError, match="lift_speed"):
        slump.run_slump(str(tmp_path / "res"), max_time=0.02, resume=True, **{**kw, "lift_speed": 0.2})
