"""calibration/valley_region.py: the chi2 region along a valley, on a surface with a known answer."""
import importlib.util
import os

import numpy as np
import pytest

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_spec = importlib.util.spec_from_file_location("valley_region", os.path.join(HERE, "calibration", "valley_region.py"))
vr = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(vr)


def _valley_points(noise, rng):
    # Both outputs depend on ln fricr + 0.8 ln fricd only: a straight valley in log space, plus a
    # weak second direction in the angle, so the true region is long in one direction.
    fr = np.exp(rng.uniform(np.log(0.3), np.log(0.95), 120))
    fd = np.exp(rng.uniform(np.log(0.015), np.log(0.6), 120))
    s = np.log(fr) + 0.8 * np.log(fd)
    H = 3.4 + 0.5 * s + 0.05 * s ** 2 + noise[0] * rng.standard_normal(120)
    ang = 21.0 + 6.0 * s + 0.2 * np.log(fd) + noise[1] * rng.standard_normal(120)
    return [("synthetic", a, b, h, g) for a, b, h, g in zip(fr, fd, H, ang)], (lambda a, b: np.log(a) + 0.8 * np.log(b))


def test_surface_recovers_noise_and_region_follows_the_valley():
    rng = np.random.default_rng(3)
    pts, s_of = _valley_points((0.03, 1.0), rng)
    coef, scatter, n = vr.fit_surface(pts)
    assert n == len(pts)
    # The residual scatter estimates the noise put in (to the sampling error of 114 dof).
    assert abs(scatter[0] - 0.03) < 0.006 and abs(scatter[1] - 1.0) < 0.2
    truth = (0.5, 0.06)
    s0 = s_of(*truth)
    meas = np.array([3.4 + 0.5 * s0 + 0.05 * s0 ** 2, 21.0 + 6.0 * s0 + 0.2 * np.log(0.06)])
    along = (0.8, float(np.exp((s0 - np.log(0.8)) / 0.8)))  # another point on the valley floor
    across = (0.5, 0.3)  # the same fricr, well off the valley
    r = vr.region(coef, scatter, meas, (0.03, 1.0), {"truth": truth, "along": along, "across": across})
    assert r["points"]["truth"]["inside_2sigma"] and r["points"]["along"]["inside_2sigma"]
    assert not r["points"]["across"]["inside_2sigma"]
    lo, hi = r["fricd_interval_by_fricr"]["0.5"]
    assert lo < 0.06 < hi and hi < 0.3


def test_evaluations_tool_groups_member_runs_by_point(tmp_path):
    """calibration/evaluations.py: member runs of one point become its mean and standard error;
    a point missing a member is left out."""
    import json

    spec = importlib.util.spec_from_file_location("evaluations", os.path.join(HERE, "calibration", "evaluations.py"))
    ev = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ev)
    d = tmp_path / "evaluations"
    d.mkdir()
    recs = [({"fricr": 0.1, "fricd": 0.3}, 0, [4.0, 14.0]), ({"fricr": 0.1, "fricd": 0.3}, 1, [5.0, 16.0]),
            ({"fricr": 0.2, "fricd": 0.3}, 0, [6.0, 20.0])]
    for n, (th, k, y) in enumerate(recs):
        hard = {"pile_height_mm": y[0], "angle_of_repose_deg": y[1], "base_angle_deg": y[1] + 1, "profile_exponent": 1.0}
        (d / f"{n}.json").write_text(json.dumps({"theta": th, "member": k, "fixed": {}, "outputs": y, "hard": hard}))
    rows = ev.points(ev.read(str(tmp_path)))
    assert len(rows) == 1 and rows[0]["members"] == 2
    assert rows[0]["outputs"][0]["mean"] == pytest.approx(4.5) and rows[0]["outputs"][0]["se"] == pytest.approx(0.5)
    assert rows[0]["hard"]["base_angle_deg"]["mean"] == pytest.approx(16.0)
    assert len(ev.points(ev.read(str(tmp_path)), members=1)) == 1
    # The same point from another preparation (other laws) is a point of its own.
    for k, y in ((0, [7.0, 27.0]), (1, [7.2, 26.0])):
        (d / f"other{k}.json").write_text(json.dumps({"theta": {"fricr": 0.1, "fricd": 0.3}, "member": k, "fixed": {},
                                                      "prepared": "abc", "observe": "angle=base", "outputs": y}))
    rows = ev.points(ev.read(str(tmp_path)), members=2)
    assert len(rows) == 2 and sorted(r["outputs"][0]["mean"] for r in rows) == pytest.approx([4.5, 7.1])
    assert ev.main([str(tmp_path), "--members", "2", "--out", str(tmp_path / "points.json")]) is None
    groups = json.loads((tmp_path / "points.json").read_text())["groups"]
    assert sorted(groups) == ["defaults", "defaults [abc]"]
    assert groups["defaults"]["fricd=0.3,fricr=0.1"]["outputs"][0]["mean"] == pytest.approx(4.5)
    assert groups["defaults [abc]"]["fricd=0.3,fricr=0.1"]["outputs"][0]["mean"] == pytest.approx(7.1)
    # Archive and restore: the same records under the same names, nothing overwritten.
    arc = tmp_path / "runs.json"
    ev.main([str(tmp_path), "--archive", str(arc)])
    assert ev.points(ev.read(str(arc)), members=2) == rows
    back = tmp_path / "again"
    ev.main([str(back), "--restore", str(arc)])
    assert sorted(p.name for p in (back / "evaluations").iterdir()) == sorted(p.name for p in d.iterdir())
    assert ev.restore(str(arc), str(back)) == 0
    with pytest.raises(ValueError, match="archive"):
        ev.read(str(d / "0.json"))
    png = tmp_path / "reachable.png"
    ev.main([str(arc), "--members", "2", "--plot", str(png), "--label", "defaults=surface-coupling wall"])
    assert png.stat().st_size > 1000
    # The cone that holds the fill at H = 7.0 mm has a base angle of 28.4 deg, n = 1.93 gives 21.3.
    assert ev.profile_base_angle(7.0, 1.0) == pytest.approx(28.37, abs=0.01)
    assert ev.profile_base_angle(7.0, 1.93) == pytest.approx(21.3, abs=0.05)
