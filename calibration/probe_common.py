"""Shared by the calibration probes (rolling_law_probe.py, friction_probe.py): one 4-seed point."""
from __future__ import annotations

import time

import numpy as np


def ensemble_point(model, fricr: float, fricd: float, target: dict, sigma: dict, **labels) -> dict:
    """Lift every member of `model` (a `slump.SlumpEnsemble`) at (fricr, fricd) and return the row:
    seed mean and standard error of H [mm] and angle [deg] (soft estimators, the calibration's
    outputs), the hard estimators' means, the members, the calibration loss and the wall time [s].
    `labels` (e.g. rolling_law="spring") are put first in the row."""
    t1 = time.time()
    y = model.evaluate(np.array([fricr, fricd]))
    hard = np.array([[h["pile_height_mm"], h["angle_of_repose_deg"]] for h in model.last_hard])
    n = len(y)
    return {**labels, "fricr": fricr, "fricd": fricd,
            "H_soft_mm": float(y[:, 0].mean()), "H_soft_se_mm": float(y[:, 0].std(ddof=1) / np.sqrt(n)),
            "angle_soft_deg": float(y[:, 1].mean()), "angle_soft_se_deg": float(y[:, 1].std(ddof=1) / np.sqrt(n)),
            "H_hard_mm": float(hard[:, 0].mean()), "angle_hard_deg": float(np.nanmean(hard[:, 1])),
            "members": y.tolist(), "members_hard": hard.tolist(),
            "loss": float(((y[:, 0].mean() - target["H_mm"]) / sigma["H_mm"]) ** 2
                          + ((y[:, 1].mean() - target["angle_deg"]) / sigma["angle_deg"]) ** 2),
            "wall_s": time.time() - t1}


def describe(row: dict) -> str:
    """One printed line of a row."""
    return (f"fricr {row['fricr']:.3f} fricd {row['fricd']:.3f}: H {row['H_soft_mm']:.2f} +- {row['H_soft_se_mm']:.2f} mm "
            f"(hard {row['H_hard_mm']:.2f}), angle {row['angle_soft_deg']:.1f} +- {row['angle_soft_se_deg']:.1f} deg "
            f"(hard {row['angle_hard_deg']:.1f}), loss {row['loss']:.1f}, {row['wall_s']:.0f} s")
