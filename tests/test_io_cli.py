"""Output contract: incremental HDF5 with units, reader, summary, CLI."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

from jaxdem.io import read_trajectory

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_trajectory_survives_a_crash(tmp_path):
    path = tmp_path / "t.h5"
    code = textwrap.dedent(f"""
        import os
        from jaxdem import simulate
        from jaxdem.io import TrajectoryWriter
        from jaxdem.params import make_params
        from jaxdem.state import make_state
        s, c = make_state([[0, 0, 1e-3]], [1e-4], box_lo=(-1e-2,)*3, box_hi=(1e-2,)*3)
        p = simulate.resolve_params(make_params(), s.radius)
        w = TrajectoryWriter({str(path)!r}, c, p)
        w.append(s)
        for _ in range(2):
            s = simulate.rollout(s, p, c, 10)
            w.append(s)
        os._exit(1)  # crash without closing the file
    """)
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT)
    assert r.returncode == 1
    t = read_trajectory(str(path))
    assert t["position"].shape == (3, 1, 3)
    assert t["units"]["position"] == "m" and t["units"]["velocity"] == "m/s" and t["units"]["time"] == "s"
    assert t["params"]["fricr"] == pytest.approx(0.1)
    assert t["time"][-1] > t["time"][0]
    assert os.path.exists(tmp_path / "t.xdmf")


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "jaxdem.cli", *args], cwd=ROOT, capture_output=True, text=True)


def test_cli_run_column_writes_contract(tmp_path):
    out = tmp_path / "col"
    r = _cli("run", "column", "--scale", "small", "--set", "max_time=0.002", "--set", "n_particles=150",
             "--set", "fricr=0.2", "--seed", "3", "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    s = json.load(open(out / "summary.json"))
    for k in ("particle_count", "time_step_s", "column_height_mm", "wall_time_s", "particle_steps_per_s",
              "parameters", "seed", "jaxdem_version", "coordination_number"):
        assert k in s
    assert s["particle_count"] == 150 and s["seed"] == 3 and s["parameters"]["fricr"] == pytest.approx(0.2)
    # The rest rule is translational (a spinning grain does not hold the run open).
    assert 0 <= s["translational_kinetic_energy_J"] <= s["kinetic_energy_J"]
    assert s["at_rest"] == (s["translational_kinetic_energy_J"] < s["scenario_parameters"]["rest_ke_per_grain"] * 150)
    t = read_trajectory(str(out / "trajectory.h5"))
    assert t["position"].shape[1:] == (150, 3) and t["position"].shape[0] >= 2
    assert (out / "side_view.png").stat().st_size > 1000
    # The terminal gets the scalar results only (profiles and windows stay in summary.json).
    printed = json.loads(r.stdout[: r.stdout.index("outputs in")])
    assert printed["column_height_mm"] == pytest.approx(s["column_height_mm"])
    assert all(v is None or isinstance(v, (int, float, bool)) for v in printed.values())


def test_cli_unknown_parameter_is_an_error(tmp_path):
    r = _cli("run", "column", "--set", "fricx=0.2", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "fricx" in r.stderr
    assert not (tmp_path / "x" / "summary.json").exists()


def test_cli_help_lists_parameters_with_units():
    r = _cli("run", "--help")
    assert r.returncode == 0
    for k in ("fricr", "fricd", "NDAMP", "[Pa]", "[m/s^2]", "tube_diameter"):
        assert k in r.stdout


def test_cli_calibrate_rejects_bad_init(tmp_path, capsys):
    from jaxdem.cli import main

    assert main(["calibrate", "slump", "--init", "fricr=abc", "--out", str(tmp_path)]) == 2
    assert "fricr" in capsys.readouterr().err
    assert main(["calibrate", "slump", "--init", "NDAMP=0.5", "--out", str(tmp_path)]) == 2
    assert main(["calibrate", "slump", "--settle-ms", "-5", "--out", str(tmp_path)]) == 2
    assert "--settle-ms" in capsys.readouterr().err
    assert main(["calibrate", "slump", "--settle-ms", "5", "--set", "settle_s=0.01", "--out", str(tmp_path)]) == 2
    assert "settle" in capsys.readouterr().err
    assert not os.listdir(tmp_path)  # refused before any work


def test_cli_calibrate_runs_end_to_end_and_replays_on_a_second_call(tmp_path):
    """`jaxdem calibrate slump` at a tiny size: one Gauss-Newton iteration on the base angle with
    the seed-noise weights, columns filled at the iterate; the same command
    again replays every member run from the cache."""
    import json

    from jaxdem.cli import main

    out = tmp_path / "fit"
    tiny = ["--set", "tube_diameter=3e-3", "--set", "fill_height=2e-3", "--set", "lift_speed=0.3",
            "--set", "prep_time=0.006", "--set", "relax_time=0.001", "--settle-ms", "4"]
    argv = ["calibrate", "slump", "--scale", "small", "--seeds", "0,1", "--max-iter", "1", "--quiet",
            "--set", "size_scale=2", "--set", "youngs_modulus=70e6", *tiny, "--out", str(out)]
    assert main(argv) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["angle"] == "base" and s["loss_weights"] != "experiment only"
    assert s["direction"] == "gauss_newton" and s["gradient_method"] == "crn_fd"
    assert s["scale"]["settle_after_clear_s"] == pytest.approx(0.004)
    assert len(s["loss_history"]) == 1 and set(s["fitted"]) == {"fricr", "fricd"}
    # Columns filled at the iterate (the default, --prepare iterate); with one iteration the
    # fitted point ("last") is the start, whose columns are not filled again.
    assert s["prepared_at"] == "iterate"
    assert [p["at"] for p in s["preparations"]] == [s["initial"]]
    assert 0.005 < s["fitted"]["fricr"] < 1.0 and 0.01 < s["fitted"]["fricd"] < 1.5
    files = sorted(p.name for p in (out / "evaluations").iterdir())
    # 2 seeds x (noise point + 4 finite-difference points + the fitted point)
    assert len(files) == 2 * 6
    assert main(argv) == 0
    assert sorted(p.name for p in (out / "evaluations").iterdir()) == files
    assert json.loads((out / "summary.json").read_text())["fitted"] == s["fitted"]
