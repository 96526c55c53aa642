"""Output: incremental HDF5 trajectories with units (+ XDMF sidecar for ParaView), summaries, figures."""

from .h5 import SCHEMA_VERSION, TrajectoryWriter, read_trajectory, write_summary

__all__ = ["SCHEMA_VERSION", "TrajectoryWriter", "read_trajectory", "write_summary"]
