"""Nothing lost, bad input refused first: an earlier run is never overwritten by accident, a
refused call changes nothing on disk, files are valid from their creation, the manifest tells a
running (or crashed) run from a finished one, and impossible sizes are refused before any work."""

import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from jaxdem import experiment as ex
from jaxdem.scenarios import column, drop

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY_COLUMN = dict(n_particles=60, max_time=0.001, progress=False)
TINY_DROP = dict(n_particles=60, prep_time=0.002, max_time=0.001, output_interval=0.0005, coordination=5.5,
                 bond_time=0.0)


def _snapshot(folder):
    out = {}
    for root, _, files in os.walk(folder):
        for f in files:
            p = os.path.join(root, f)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, folder)] = fh.read()
    return out


def test_an_earlier_run_is_refused_unless_resumed_or_overwritten(tmp_path):
    out = str(tmp_path / "c")
    s1 = column.run_column(out, **TINY_COLUMN)
    manifest = json.load(open(os.path.join(out, "manifest.json")))
    assert manifest["status"] == "finished" and manifest["scenario"] == "column"
    before = _snapshot(out)
    with pytest.raises(ValueError, match=r"holds an earlier run .*--resume .*--overwrite"):
        column.run_column(out, **{**TINY_COLUMN, "fricr": 0.3})
    with pytest.raises(ValueError, match="fricr"):  # a refused resume names the changed field ...
        column.run_column(out, resume=True, **{**TINY_COLUMN, "fricr": 0.3})
    assert _snapshot(out) == before  # ... and neither refusal touched a byte
    s2 = column.run_column(out, overwrite=True, **{**TINY_COLUMN, "fricr": 0.3})
    assert s2["parameters"]["fricr"] == pytest.approx(0.3) and s1["parameters"]["fricr"] != s2["parameters"]["fricr"]
    with pytest.raises(ValueError, match="exclude each other"):
        column.run_column(out, resume=True, overwrite=True, **TINY_COLUMN)


def test_a_running_run_is_marked_in_its_manifest(tmp_path, monkeypatch):
    from jaxdem import loop

    def crash(*a, **k):
        raise RuntimeError("simulated crash")

    monkeypatch.setattr(loop, "run_chunks", crash)
    with pytest.raises(RuntimeError):
        column.run_column(str(tmp_path / "c"), **TINY_COLUMN)
    m = json.load(open(tmp_path / "c" / "manifest.json"))
    assert m["status"] == "running" and m["pid"] == os.getpid()
    assert not os.path.exists(tmp_path / "c" / "summary.json")  # written only at the end


def test_trajectory_and_sidecar_are_valid_from_their_creation(tmp_path):
    import h5py

    from jaxdem.io import SCHEMA_VERSION, TrajectoryWriter, read_trajectory
    from jaxdem.state import make_state

    path = str(tmp_path / "t.h5")
    w = TrajectoryWriter(path, None, None, extra_attrs={"scenario": "x"})
    # Before the first frame, the file at `path` already has its schema (written, then renamed).
    with h5py.File(path, "r") as f:
        assert f.attrs["schema"] == SCHEMA_VERSION
    assert read_trajectory(path)["schema"] == SCHEMA_VERSION
    state, _ = make_state(np.array([[0.0, 0.0, 1e-3]]), np.array([1e-4]), box_lo=(-1e-2,) * 3, box_hi=(1e-2,) * 3)
    w.append(state)
    w.close()
    ET.parse(str(tmp_path / "t.xdmf"))
    assert sorted(os.listdir(tmp_path)) == ["t.h5", "t.xdmf"]  # no temporary file left


@pytest.mark.parametrize("out_kind", ["file", "under_file"])
def test_cli_refuses_a_bad_out_folder_at_once(tmp_path, out_kind):
    f = tmp_path / "afile"
    f.write_text("x")
    out = str(f) if out_kind == "file" else str(f / "sub")
    r = subprocess.run([sys.executable, "-m", "jaxdem.cli", "run", "column", "--out", out, "--quiet"], cwd=ROOT,
                       capture_output=True, text=True)
    assert r.returncode == 2 and "jaxdem: error:" in r.stderr and "Traceback" not in r.stderr
    assert ("is a file" in r.stderr) if out_kind == "file" else ("lies under the file" in r.stderr)


def test_impossible_sizes_are_refused_before_any_work(tmp_path):
    with pytest.raises(ValueError, match=r"n_particles.*GiB.*more than this machine"):
        column.run_column(str(tmp_path / "big"), n_particles=10**12, progress=False)
    assert not os.path.exists(tmp_path / "big")
    assert ex.estimate_memory(32000, "float32") < ex.machine_memory()


def test_a_refused_drop_resume_prepares_no_plug(tmp_path, monkeypatch):
    """A resume with another physics is refused before the dry plug is prepared or cached."""
    monkeypatch.setenv("JAXDEM_CACHE", str(tmp_path / "cache"))
    cases = [(0.05, 40.0, 25.0)]
    drop.sweep(str(tmp_path / "d"), cases=cases, progress=False, **TINY_DROP)
    cached = sorted(os.listdir(tmp_path / "cache"))
    before = _snapshot(str(tmp_path / "d"))
    with pytest.raises(ValueError, match=r"member 0: 'NDAMP': 0.7 in the checkpoint, 0.5 now\)"):
        drop.sweep(str(tmp_path / "d"), cases=cases, progress=False, resume=True, NDAMP=0.5, **TINY_DROP)
    assert sorted(os.listdir(tmp_path / "cache")) == cached and _snapshot(str(tmp_path / "d")) == before


def test_cli_warns_of_lost_grains_and_lists_the_cache(tmp_path, monkeypatch, capsys):
    from jaxdem.cli import _warn, main

    _warn({"lost_particles": 115, "particle_count": 150, "status": []})
    assert "115 of 150 grains left the domain" in capsys.readouterr().err
    monkeypatch.setenv("JAXDEM_CACHE", str(tmp_path / "cache"))
    os.makedirs(tmp_path / "cache")
    np.savez(tmp_path / "cache" / "drop-plug-0.npz", a=np.zeros(3))
    assert main(["cache"]) == 0 and "1 prepared specimen(s)" in capsys.readouterr().out
    assert main(["cache", "--clear"]) == 0 and not os.listdir(tmp_path / "cache")


@pytest.mark.slow  # two CLI runs per case: the default suite's time budget
@pytest.mark.parametrize("delay_s", [1.0, 6.0])
def test_kill_9_leaves_readable_files_and_a_running_manifest(tmp_path, delay_s):
    """kill -9 at a moment of the run (during start-up, building, the first frames): whatever
    exists afterwards is readable (trajectory, sidecar, manifest), no summary claims the run
    finished, and a resume or an overwrite continues from there."""
    import signal
    import time

    from jaxdem.io import read_trajectory

    out = tmp_path / "c"
    cmd = [sys.executable, "-m", "jaxdem.cli", "run", "column", "--quiet", "--set", "n_particles=100",
           "--set", "max_time=0.05", "--set", "output_interval=0.0005", "--out", str(out)]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(delay_s)
    p.send_signal(signal.SIGKILL)
    p.wait()
    if (out / "trajectory.h5").exists():
        t = read_trajectory(str(out / "trajectory.h5"))
        assert t["schema"] and ("time" not in t or len(t["time"]) == len(t["position"]))
    if (out / "trajectory.xdmf").exists():
        ET.parse(str(out / "trajectory.xdmf"))
    if (out / "manifest.json").exists():
        assert json.load(open(out / "manifest.json"))["status"] in ("running", "finished")
        finished = json.load(open(out / "manifest.json"))["status"] == "finished"
        assert (out / "summary.json").exists() == finished
    again = ["--resume"] if (out / "checkpoint.npz").exists() else (["--overwrite"] if out.exists() else [])
    r = subprocess.run(cmd + again, cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert json.load(open(out / "manifest.json"))["status"] == "finished"
