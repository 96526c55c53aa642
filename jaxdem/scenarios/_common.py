"""Shared scenario plumbing: named parameters with units, overrides, output folder, figures."""

from __future__ import annotations

import dataclasses
import math
import os
import time
from typing import Any

import numpy as np

from ..params import PARAM_UNITS, make_params


@dataclasses.dataclass(frozen=True)
class ScenarioParam:
    """A scenario parameter: default per scale, unit and description."""

    small: Any
    full: Any
    unit: str
    help: str


def split_overrides(overrides: dict, table: dict[str, ScenarioParam]) -> tuple[dict, dict]:
    """Split `--set` overrides into (Params fields, scenario fields); unknown names raise ValueError."""
    phys, scen = {}, {}
    for k, v in overrides.items():
        if k in table:
            scen[k] = v
        elif k in PARAM_UNITS:
            phys[k] = v
        elif k == "contact_angle_deg":
            phys["contact_angle"] = math.radians(float(v))
        else:
            raise ValueError(f"Unknown parameter name {k!r}; scenario parameters: {sorted(table)}; "
                             f"physical parameters: {sorted(PARAM_UNITS)}")
    return phys, scen


def resolve(table: dict[str, ScenarioParam], scale: str, scen_overrides: dict) -> dict:
    """Scenario values for `scale` ('small' or 'full') with overrides, cast to the default's type."""
    if scale not in ("small", "full"):
        raise ValueError(f"Field 'scale' = {scale!r} must be 'small' or 'full'")
    out = {}
    for k, p in table.items():
        d = getattr(p, scale)
        v = scen_overrides.get(k, d)
        try:
            v = type(d)(v) if not isinstance(d, bool) else (str(v).lower() in ("1", "true", "yes") if isinstance(v, str) else bool(v))
        except (TypeError, ValueError):
            raise ValueError(f"Scenario parameter {k!r} = {v!r} [{p.unit}] is not a valid {type(d).__name__}") from None
        out[k] = v
    return out


def make_physics(phys_overrides: dict, dtype) -> Any:
    return make_params(dtype=dtype, **{k: float(v) if not isinstance(v, (tuple, list)) else v
                                       for k, v in phys_overrides.items()})


def check_resume_meta(saved: dict, meta: dict, table: dict[str, ScenarioParam], may_change: tuple[str, ...],
                      path: str = "checkpoint", what: str = "Run") -> None:
    """Refuse to resume a checkpoint whose physics or scenario differ from this call's
    (`ValueError` naming the field); only the scenario fields `may_change` (stopping rules) may.

    `saved` and `meta` are the checkpoint's and this call's descriptions: plain JSON dicts whose
    "scenario" entry holds the scenario values without `may_change`. A scenario parameter the
    checkpoint lacks was added to jaxdem after it was written: the run then behaved as that
    parameter's default does (new switches default to the old behaviour), so the missing key is
    read as its default for the checkpoint's scale; a call that sets it otherwise is refused."""
    import json

    scale = saved.get("scale", meta.get("scale", "small"))
    scen = dict(saved.get("scenario") or {})
    if scale in ("small", "full"):
        scen.update({k: getattr(p, scale) for k, p in table.items()
                     if k not in scen and k in (meta.get("scenario") or {})})
    saved = {**saved, "scenario": {k: v for k, v in scen.items() if k not in may_change}}
    # Likewise a Params field added after the checkpoint was written (e.g. rolling_lever): the
    # run had its default, in the checkpoint's dtype.
    if isinstance(saved.get("params"), dict) and isinstance(meta.get("params"), dict):
        missing = [k for k in meta["params"] if k not in saved["params"]]
        if missing:
            import jax.numpy as jnp

            dt = jnp.float32 if saved.get("dtype", meta.get("dtype")) == "float32" else jnp.float64
            d = make_params(dtype=dt).to_dict()
            saved = {**saved, "params": {**saved["params"], **{k: d.get(k) for k in missing}}}
    for k, v in meta.items():
        if json.dumps(saved.get(k), sort_keys=True) != json.dumps(v, sort_keys=True):
            diff = ""
            if isinstance(v, dict) and isinstance(saved.get(k), dict):
                keys = sorted(kk for kk in set(v) | set(saved[k]) if saved[k].get(kk) != v.get(kk))
                diff = f" (differs in {', '.join(repr(kk) for kk in keys)})"
            raise ValueError(f"{what} field 'resume': the checkpoint {path} has another '{k}' than this call{diff} "
                             f"({saved.get(k)!r} vs {v!r}); only {' and '.join(may_change)} may change")


def cache_path(prefix: str, key: dict) -> str:
    """File for a prepared specimen in $JAXDEM_CACHE (default ~/.cache/jaxdem), named by a hash of
    `key` (every input the preparation depends on, JSON-serialisable)."""
    import hashlib
    import json

    h = hashlib.sha1(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:16]
    root = os.environ.get("JAXDEM_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "jaxdem"))
    return os.path.join(root, f"{prefix}-{h}.npz")


def prepare_out(out: str) -> str:
    os.makedirs(out, exist_ok=True)
    return out


def side_view_png(path: str, position, radius, active=None, title: str = "", xlim=None, zlim=None) -> None:
    """Side view (x-z projection) of the grains, drawn to scale, as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import EllipseCollection

    x = np.asarray(position) * 1e3
    r = np.asarray(radius) * 1e3
    if active is not None:
        keep = np.asarray(active, bool)
        x, r = x[keep], r[keep]
    fig, ax = plt.subplots(figsize=(7, 4), dpi=120)
    order = np.argsort(x[:, 1])
    ec = EllipseCollection(2 * r[order], 2 * r[order], 0.0, units="xy", offsets=x[order][:, [0, 2]],
                           offset_transform=ax.transData, array=x[order, 1], cmap="viridis", linewidths=0)
    ax.add_collection(ec)
    ax.set_aspect("equal")
    ax.set_xlim(xlim if xlim else (x[:, 0].min() - 1, x[:, 0].max() + 1))
    ax.set_ylim(zlim if zlim else (0, x[:, 2].max() + 1))
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("z [mm]")
    ax.set_title(title)
    fig.colorbar(ec, ax=ax, label="y [mm] (depth)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


class Clock:
    def __init__(self):
        self.t0 = time.perf_counter()

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0
