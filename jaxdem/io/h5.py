"""HDF5 trajectory writer/reader (output contract, docs/scenarios.md §2) and summary.json.

Each field is a dataset with a leading frame axis, extended and flushed after every frame, so a
crash keeps every frame written so far; the file is created complete under a temporary name and
renamed, and the XDMF sidecar is replaced atomically. Each dataset carries a `units` attribute; the file carries
the config and parameters as JSON attributes and a schema version. An XDMF sidecar lets ParaView
open the particles as a point cloud with radius and velocity.
"""

from __future__ import annotations

import json
import os
from typing import Any

import numpy as np

SCHEMA_VERSION = "jaxdem-trajectory/1"

FIELD_UNITS = {
    "time": "s",
    "position": "m",
    "velocity": "m/s",
    "angular_velocity": "rad/s",
    "radius": "m",
    "active": "1",
    "wall_force": "N",
    "kinetic_energy": "J",
}

__all__ = ["SCHEMA_VERSION", "FIELD_UNITS", "TrajectoryWriter", "read_trajectory", "write_summary"]


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return None if not np.isfinite(v) else v
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if hasattr(x, "__dataclass_fields__"):
        import dataclasses
        return _jsonable(dataclasses.asdict(x))
    return x


def write_summary(path: str, summary: dict) -> None:
    """Write `summary` as JSON (NaN -> null), atomically."""
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(_jsonable(summary), f, indent=2, sort_keys=True)
    os.replace(tmp, path)


class TrajectoryWriter:
    """Append frames of a `State` to an HDF5 file as the run goes.

    Args:
      path: Output .h5 path. config, params: stored as JSON attributes.
      kinetic_energy_fn: Optional function state -> kinetic energy [J], stored per frame.
      append_after: None (a new file), or a time [s]: reopen an existing trajectory to append to it
        (a resumed run), dropping its frames later than this time (written after the checkpoint
        the run resumes from).
    """

    def __init__(self, path: str, config: Any = None, params: Any = None, kinetic_energy_fn=None, extra_attrs=None,
                 append_after: float | None = None):
        import h5py

        self.path = path
        self._ke = kinetic_energy_fn
        if append_after is not None:
            self._f = h5py.File(path, "a")
            t = self._f["time"][...] if "time" in self._f else np.zeros(0)
            keep = int(np.sum(t <= append_after * (1 + 1e-9) + 1e-15))
            for ds in self._f.values():
                ds.resize(keep, axis=0)
            self.frames = keep
            self._f.flush()
            return
        # Written complete under a temporary name, then renamed: a file at `path` is always a
        # valid trajectory (schema and attributes included), even after a kill during its creation.
        from .. import __version__

        tmp = path + ".tmp"
        with h5py.File(tmp, "w") as f:
            f.attrs["schema"] = SCHEMA_VERSION
            f.attrs["jaxdem_version"] = __version__
            if config is not None:
                f.attrs["config"] = json.dumps(_jsonable(config))
            if params is not None:
                f.attrs["params"] = json.dumps(_jsonable(params.to_dict() if hasattr(params, "to_dict") else params))
            for k, v in (extra_attrs or {}).items():
                f.attrs[k] = json.dumps(_jsonable(v))
        os.replace(tmp, path)
        self._f = h5py.File(path, "a")
        self.frames = 0

    def _append(self, name: str, value: np.ndarray) -> None:
        value = np.asarray(value)
        if value.size == 0:
            return  # e.g. wall_force of a run without walls
        if name not in self._f:
            ds = self._f.create_dataset(name, shape=(0,) + value.shape, maxshape=(None,) + value.shape,
                                        dtype=value.dtype, chunks=(1,) + value.shape)
            ds.attrs["units"] = FIELD_UNITS.get(name, "")
        ds = self._f[name]
        ds.resize(ds.shape[0] + 1, axis=0)
        ds[-1] = value

    def append(self, state) -> None:
        """Write one frame of `state` and flush."""
        self._append("time", np.asarray(state.time))
        self._append("position", np.asarray(state.position))
        self._append("velocity", np.asarray(state.velocity))
        self._append("angular_velocity", np.asarray(state.angular_velocity))
        self._append("radius", np.asarray(state.radius))
        self._append("active", np.asarray(state.active).astype(np.uint8))
        self._append("wall_force", np.asarray(state.wall_force))
        if self._ke is not None:
            self._append("kinetic_energy", np.asarray(self._ke(state)))
        self.frames += 1
        self._f.flush()
        self._write_xdmf()

    def _write_xdmf(self) -> None:
        n = self._f["position"].shape[1]
        h5name = os.path.basename(self.path)
        steps = []
        for k in range(self.frames):
            t = float(self._f["time"][k])

            def item(name, dims, attr_type="Scalar"):
                shape = " ".join(str(d) for d in dims)
                return (f'<Attribute Name="{name}" AttributeType="{attr_type}" Center="Node"><DataItem ItemType="HyperSlab" '
                        f'Dimensions="{shape}"><DataItem Dimensions="3 {len(dims) + 1}" Format="XML">{k} ' + "0 " * len(dims) +
                        "1 " * (len(dims) + 1) + "1 " + " ".join(str(d) for d in dims) +
                        f'</DataItem><DataItem Dimensions="{self.frames} {shape}" Format="HDF">{h5name}:/{name}</DataItem>'
                        "</DataItem></Attribute>")

            geo = (f'<Geometry GeometryType="XYZ"><DataItem ItemType="HyperSlab" Dimensions="{n} 3">'
                   f'<DataItem Dimensions="3 3" Format="XML">{k} 0 0 1 1 1 1 {n} 3</DataItem>'
                   f'<DataItem Dimensions="{self.frames} {n} 3" Format="HDF">{h5name}:/position</DataItem></DataItem></Geometry>')
            steps.append(f'<Grid Name="frame{k}" GridType="Uniform"><Time Value="{t}"/>'
                         f'<Topology TopologyType="Polyvertex" NumberOfElements="{n}"/>{geo}'
                         + item("radius", (n,)) + item("velocity", (n, 3), "Vector") + "</Grid>")
        xml = ('<?xml version="1.0" ?>\n<Xdmf Version="3.0"><Domain><Grid Name="particles" GridType="Collection" '
               'CollectionType="Temporal">' + "".join(steps) + "</Grid></Domain></Xdmf>\n")
        path = os.path.splitext(self.path)[0] + ".xdmf"
        with open(path + ".tmp", "w") as f:  # temp + rename: a kill never leaves a half-written sidecar
            f.write(xml)
        os.replace(path + ".tmp", path)

    def close(self) -> None:
        if self._f:
            self._f.close()
            self._f = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_trajectory(path: str) -> dict:
    """Read a trajectory written by `TrajectoryWriter`.

    Returns a dict: field name -> numpy array (frame axis first), plus 'units' (field -> unit
    string), 'config' and 'params' (decoded JSON) and 'schema'.
    """
    import h5py

    out: dict = {"units": {}}
    with h5py.File(path, "r") as f:
        schema = f.attrs.get("schema", "")
        if schema != SCHEMA_VERSION:
            raise ValueError(f"{path}: unknown trajectory schema {schema!r} (expected {SCHEMA_VERSION})")
        out["schema"] = schema
        for k in ("config", "params"):
            if k in f.attrs:
                out[k] = json.loads(f.attrs[k])
        for name, ds in f.items():
            out[name] = ds[...]
            out["units"][name] = ds.attrs.get("units", "")
    return out
