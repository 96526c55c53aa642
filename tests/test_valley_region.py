"""calibration/valley_region.py: the chi2 region along a valley, on a surface with a known answer."""
import importlib.util
import os

import numpy as np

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
